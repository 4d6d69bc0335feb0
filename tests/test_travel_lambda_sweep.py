"""eval/travel_lambda_sweep.py: its selection rule on known numbers, a tiny sweep end to end through
the benchmark's episode job, and refused input (an evaluation scene, a negative lambda)."""

import json

import pytest
from eval_scripts import load_eval_script

from l2s_mj.errors import L2SError

sweep = load_eval_script("travel_lambda_sweep")


def point(auc, per_100m):
    return {"coverage_auc_ratio": auc, "auc_per_100m_ratio": per_100m}


def sweep_means(pooled, scenes):
    """{lambda: {"pooled": point, "scenes": {scene: point}}} from {lambda: point} and {lambda: [point per scene]}."""
    return {lam: {"pooled": pooled[lam], "scenes": {f"scene{i}": cell for i, cell in enumerate(scenes[lam])}}
            for lam in pooled}


def test_the_rule_takes_the_most_efficient_lambda_that_keeps_coverage_on_every_scene():
    good = [point(0.95, 2.5), point(0.9, 2.2)]
    means = sweep_means(
        {0.0: point(1.0, 1.0), 0.05: point(0.95, 2.4), 0.1: point(0.93, 3.0), 0.2: point(0.89, 3.5)},
        {0.0: [point(1.0, 1.0)] * 2, 0.05: good, 0.1: [point(1.2, 3.2), point(0.8, 2.8)], 0.2: good})
    assert sweep.choose_lambda(means) == 0.05  # 0.1: pooled coverage kept, one scene's lost; 0.2: pooled lost
    assert sweep.meets_target(means) == [0.05, 0.2]
    assert sweep.pareto_front(means) == [0.0, 0.05, 0.1, 0.2]


def test_the_rule_breaks_ties_to_the_smaller_lambda_and_skips_missing_numbers():
    cells = [point(0.95, 2.0)]
    means = sweep_means({0.8: point(0.95, 2.0), 0.05: point(0.97, 2.0), 0.4: point(None, 3.0), 0.2: point(0.99, 2.5)},
                        {0.8: cells, 0.05: cells, 0.4: cells, 0.2: [point(0.99, None)]})
    assert sweep.choose_lambda(means) == 0.05
    assert sweep.pareto_front(means) == [0.05]  # 0.8 is dominated by 0.05; the incomplete lambdas are left out


def test_no_lambda_is_chosen_when_every_one_loses_too_much_coverage():
    means = sweep_means({0.1: point(0.88, 3.0), 0.2: point(0.5, 4.0)}, {0.1: [point(0.88, 3.0)], 0.2: [point(0.5, 4.0)]})
    assert sweep.choose_lambda(means) is None and sweep.meets_target(means) == [0.1]


def test_a_tiny_sweep_compares_every_lambda_with_one_teleport_run(tmp_path, capsys):
    argv = ["--scenes", "default", "--episodes", "1", "--steps", "3", "--width", "40", "--height", "30",
            "--lambdas", "0", "0.5", "--workers", "1", "--out", str(tmp_path / "sweep")]
    assert sweep.main(argv) == 0
    output = json.loads(capsys.readouterr().out)
    assert output["episodes_run"] == 3  # one teleport run shared by both lambdas
    assert set(output["lambdas"]) == {"0", "0.5"}
    zero = output["lambdas"]["0"]["per_scene"]["default"]["learned"]
    assert zero["coverage_auc_ratio"]["episodes"] == 1
    assert zero["path_m_per_step"] == pytest.approx(zero["teleport_path_m_per_step"])  # lambda 0: greedy's moves
    assert output["chosen_lambda"] in (0.0, 0.5, None)
    assert output["command"].startswith("python eval/travel_lambda_sweep.py --scenes default")
    assert sweep.main(argv) == 0 and json.loads(capsys.readouterr().out)["episodes_run"] == 0  # resumed


@pytest.mark.parametrize("argv, message", [
    (["--scenes", "washington1"], "is an evaluation scene"),
    (["--scenes", "default", "--lambdas", "0", "-1"], "distinct numbers >= 0"),
    (["--scenes", "default", "--utilities", "oracle"], "must include learned"),
])
def test_bad_sweeps_are_refused_before_any_episode(tmp_path, argv, message):
    with pytest.raises(L2SError, match=message):
        sweep.main(argv + ["--out", str(tmp_path / "sweep")])
    assert not (tmp_path / "sweep").exists()
