"""Aggregation of episode results into the paper's tables (synthetic results, no episodes run)."""

import numpy as np
import pytest

from l2s_mj.benchmark import aggregate
from l2s_mj.benchmark.config import parse_config
from l2s_mj.errors import L2SError


def _result(utility, start, efficiency, noise="none", replay=None, scene="s"):
    result = {"scene": scene, "utility": utility, "noise": noise, "start_index": start, "efficiency": efficiency,
              "obs_surf": [0.0, efficiency / 2, efficiency], "collisions": 0, "lazy_savings": 0,
              "phase_times": {"render": 0.01, "integrate": 0.02, "score": 0.03, "select": 0.001}}
    if replay is not None:
        result["replay_efficiency"] = replay
    return result


def test_efficiency_is_normalised_by_the_oracle_mean():
    results = [_result("oracle", 0, 100.0), _result("oracle", 1, 300.0),
               _result("frontier", 0, 50.0), _result("frontier", 1, 150.0)]
    table = aggregate.efficiency_table(results)
    assert table["s"]["oracle"]["normalised"] == pytest.approx(1.0)
    assert table["s"]["frontier"]["mean"] == pytest.approx(100.0)
    assert table["s"]["frontier"]["normalised"] == pytest.approx(0.5)
    assert table["s"]["frontier"]["normalised_std"] == pytest.approx(50.0 / 200.0)


def test_noise_ratio_compares_replay_with_the_clean_run_from_the_same_start():
    results = [_result("oracle", 0, 10.0), _result("learned", 0, 80.0), _result("learned", 1, 40.0),
               _result("learned", 0, 70.0, noise="high", replay=72.0),
               _result("learned", 1, 30.0, noise="high", replay=44.0)]
    table = aggregate.noise_table(results)
    assert table["high"]["learned"]["ratio_mean"] == pytest.approx((72 / 80 + 44 / 40) / 2)
    assert table["high"]["learned"]["episodes"] == 2


def test_timing_sums_the_phases():
    table = aggregate.timing_table([_result("frontier", 0, 1.0)])
    assert table["frontier"]["step"] == pytest.approx(0.061)


def test_obs_surf_curves_average_over_episodes():
    curves = aggregate.obs_surf_curves([_result("oracle", 0, 2.0), _result("oracle", 1, 4.0)])
    assert curves["s"]["oracle"]["mean"] == pytest.approx([0.0, 1.5, 3.0])


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"name": "x", "scenes": ["default"], "utilities": ["oracle"], "episods": 2}, "unknown key 'episods'"),
        ({"name": "x", "scenes": ["nowhere"], "utilities": ["oracle"]}, "unknown scene 'nowhere'"),
        ({"name": "x", "scenes": ["default"], "utilities": ["oracle", "magic"]}, "unknown utility 'magic'"),
        ({"name": "x", "scenes": ["default"], "utilities": ["frontier"]}, "must include 'oracle'"),
        ({"name": "x", "scenes": ["default"], "utilities": ["oracle"], "noise_levels": ["loud"]}, "unknown noise"),
        ({"name": "x", "scenes": ["default"], "utilities": ["oracle"], "spearman_episodes": -1}, "spearman_episodes"),
        ({"name": "x", "scenes": ["default"], "utilities": ["oracle"], "episodes": 2, "noise_episodes": 3},
         "noise_episodes"),
    ],
)
def test_bad_configs_name_the_problem(raw, message):
    with pytest.raises(L2SError, match=message):
        parse_config(raw)


def test_noise_cases_run_from_the_first_noise_episodes_starts():
    from l2s_mj.benchmark.jobs import plan_jobs

    config = parse_config({"name": "x", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 3,
                           "noise_levels": ["medium", "stereo"], "noise_utilities": ["frontier"], "noise_episodes": 2})
    jobs = plan_jobs(config)
    assert sum(job.noise == "none" for job in jobs) == 6
    assert sorted({job.start_index for job in jobs if job.noise != "none"}) == [0, 1]
    assert sum(job.noise != "none" for job in jobs) == 4


def test_a_new_learned_checkpoint_invalidates_only_learned_episodes(tmp_path):
    from l2s_mj.benchmark.jobs import EpisodeJob

    first, second, copy = tmp_path / "a.pt", tmp_path / "b.pt", tmp_path / "c.pt"
    first.write_bytes(b"weights one")
    second.write_bytes(b"weights two")
    copy.write_bytes(b"weights one")
    raw = {"name": "x", "scenes": ["default"], "utilities": ["oracle", "learned"]}
    config_a, config_b, config_c = (parse_config(dict(raw, episode={"checkpoint": str(path)}))
                                   for path in (first, second, copy))
    learned, oracle = EpisodeJob("default", "learned", 0), EpisodeJob("default", "oracle", 0)
    assert learned.key(config_a) != learned.key(config_b)
    assert learned.key(config_a) == learned.key(config_c)
    assert oracle.key(config_a) == oracle.key(config_b)


def test_the_resolved_inference_dtype_keys_learned_episodes_only(monkeypatch):
    from l2s_mj.benchmark.jobs import EpisodeJob
    from l2s_mj.utilities import learned

    raw = {"name": "x", "scenes": ["default"], "utilities": ["oracle", "learned"]}
    learned_job, oracle = EpisodeJob("default", "learned", 0), EpisodeJob("default", "oracle", 0)
    monkeypatch.setattr(learned, "cpu_supports_bfloat16", lambda: True)
    auto, float32, bfloat16 = (parse_config(dict(raw, episode=pin)) for pin in
                               ({}, {"inference_dtype": "float32"}, {"inference_dtype": "bfloat16"}))
    assert learned_job.key(auto) == learned_job.key(bfloat16) != learned_job.key(float32)
    assert oracle.key(auto) == oracle.key(float32) == oracle.key(bfloat16)
    float32_key = learned_job.key(float32)
    monkeypatch.setattr(learned, "cpu_supports_bfloat16", lambda: False)
    assert learned_job.key(parse_config(dict(raw))) == float32_key
    with pytest.raises(L2SError, match="no native bfloat16"):
        learned_job.key(bfloat16)


def _covering(utility, start, curve, surface=100, plateaus=()):
    return {"scene": "s", "utility": utility, "noise": "none", "start_index": start, "efficiency": float(sum(curve)),
            "obs_surf": list(curve), "surface_voxels": surface, "plateau_steps": list(plateaus), "collisions": 0,
            "phase_times": {"render": 0.0, "integrate": 0.0, "score": 0.0, "select": 0.0}}


def test_coverage_metrics_on_hand_made_curves():
    results = [_covering("oracle", 0, [10, 40, 80, 100]), _covering("frontier", 0, [10, 20, 50, 60], plateaus=[1, 2])]
    table = aggregate.coverage_table(results)
    frontier = table["s"]["frontier"]
    assert frontier["auc"]["mean"] == pytest.approx((0.1 + 0.2 + 0.5 + 0.6) / 4)
    assert frontier["final"]["mean"] == pytest.approx(0.6)
    assert frontier["steps_to_50pct_oracle"] == {"mean": 2.0, "reached": 1, "episodes": 1}
    assert frontier["steps_to_80pct_oracle"] == {"mean": None, "reached": 0, "episodes": 1}
    assert frontier["plateau_fraction"]["mean"] == pytest.approx(0.5)
    assert table["s"]["oracle"]["steps_to_80pct_oracle"]["mean"] == 2.0


def test_oracle_check_lists_starts_where_another_utility_covers_more():
    results = [_covering("oracle", 0, [10, 40, 80]), _covering("oracle", 1, [0, 0, 0]),
               _covering("learned", 0, [10, 20, 30]), _covering("learned", 1, [5, 10, 20], plateaus=[2])]
    check = aggregate.oracle_check(results)["s"]
    assert check["starts"] == 2 and check["oracle_zero_efficiency"] == 1
    assert check["oracle_auc_best_share"] == pytest.approx(0.5)
    assert [(e["start_index"], e["utility"]) for e in check["exceptions"]] == [(1, "learned")]


def test_bootstrap_interval_on_known_data():
    from l2s_mj.benchmark.statistics import bootstrap_ci, mean_cell, paired_difference, starts_needed

    rng = np.random.default_rng(1)
    sample = rng.normal(5.0, 2.0, size=400)
    low, high = bootstrap_ci(sample)
    half = 1.96 * 2.0 / np.sqrt(400)
    assert low < 5.0 < high and (high - low) / 2 == pytest.approx(half, rel=0.15)
    assert bootstrap_ci(sample) == (low, high), "same data, same interval"
    assert bootstrap_ci([1.0]) is None
    assert mean_cell([2.0, 2.0, 2.0])["ci95"] == (2.0, 2.0)
    clear = paired_difference(sample + 1.0, sample)
    assert clear["resolved"] and clear["mean"] == pytest.approx(1.0)
    noisy = paired_difference(rng.normal(0.05, 1.0, 10), rng.normal(0.0, 1.0, 10))
    assert not noisy["resolved"] and noisy["starts_needed"] > 10
    from scipy import stats

    needed = starts_needed([0.1, 0.3])
    sd = np.std([0.1, 0.3], ddof=1)
    assert stats.t.ppf(0.975, needed - 1) * sd / np.sqrt(needed) < 0.2 <= stats.t.ppf(0.975, needed - 2) * sd / np.sqrt(needed - 1)
    few = [0.9, 0.2, 0.7, 0.95]
    low, high = bootstrap_ci(few)
    assert min(few) <= low < np.mean(few) < high <= max(few), "a BCa interval of a mean stays within the data"
    from l2s_mj.benchmark.statistics import ratio_of_sums

    utility, oracle = np.array([50.0, 60.0, 80.0, 30.0]), np.array([100.0, 100.0, 120.0, 90.0])
    low, high = bootstrap_ci(utility, oracle, statistic=ratio_of_sums)
    assert low < utility.sum() / oracle.sum() < high and 0.25 < low and high < 0.75
    assert bootstrap_ci(oracle, oracle, statistic=ratio_of_sums) == (1.0, 1.0), "the oracle against itself"


def test_paired_differences_against_the_best_baseline():
    results = []
    for start in range(6):
        results += [_covering("oracle", start, [10, 50, 100]), _covering("frontier", start, [10, 30, 40 + start]),
                    _covering("proximity_count", start, [10, 20, 30]), _covering("learned", start, [10, 45, 90])]
    efficiency = aggregate.efficiency_table(results)
    assert aggregate.best_baseline(efficiency["s"]) == "frontier"
    paired = aggregate.paired_table(results, efficiency)["s"]
    learned = paired["differences"]["learned"]["per_start_normalised"]
    assert paired["best_baseline"] == "frontier" and learned["resolved"] and learned["mean"] > 0
    assert learned["episodes"] == 6
