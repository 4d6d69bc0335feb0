"""The benchmark end to end on a tiny config: outputs, resume, and Ray == process pool."""

import json

import pytest

from l2s_mj.benchmark import run_benchmark
from l2s_mj.benchmark.config import parse_config
from l2s_mj.benchmark.jobs import EpisodeJob, plan_jobs
from l2s_mj.errors import L2SError
from l2s_mj.utilities import learned
from l2s_mj.utilities.learned import BFLOAT16, FLOAT32, resolve_inference_dtype

TINY = {"name": "tiny", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 2,
        "episode": {"steps": 3, "camera": {"width": 80, "height": 60}}, "noise_levels": ["medium"], "noise_utilities": ["frontier"], "rerun": True}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    config = parse_config(dict(TINY))
    out = tmp_path_factory.mktemp("bench") / "tiny"
    results = run_benchmark(config, out, workers=2, show_progress=False)
    return config, out, results


def test_tiny_config_writes_every_output(tiny_run):
    config, out, results = tiny_run
    for name in ("results.json", "report.md", "efficiency.png", "obs_surf_default.png"):
        assert (out / name).is_file(), name
    for job in plan_jobs(config):
        folder = job.folder(out)
        assert (folder / "trace.json").is_file() and (folder / "run.rrd").is_file(), folder
    stored = json.loads((out / "results.json").read_text())
    assert stored["efficiency"]["default"]["oracle"]["normalised"] == pytest.approx(1.0)
    assert stored["episodes_total"] == len(plan_jobs(config)) == 6
    assert "Table 2" in (out / "report.md").read_text()
    assert stored["noise"]["medium"]["frontier"]["episodes"] == 2


def test_resume_skips_finished_episodes(tiny_run):
    config, out, first = tiny_run
    again = run_benchmark(config, out, workers=1, show_progress=False)
    assert again["episodes_run"] == 0
    assert again["efficiency"] == first["efficiency"]
    header = (out / "report.md").read_text().splitlines()[2]
    assert "for 0 of 6 episodes; the episodes' own times add up to" in header  # not the resumed run's 0 s


def test_changing_the_config_reruns_only_what_it_changes(tiny_run, tmp_path):
    config, out, first = tiny_run
    raw = dict(TINY, utilities=["oracle", "frontier", "random"])
    extended = run_benchmark(parse_config(raw), out, workers=1, show_progress=False)
    assert extended["episodes_run"] == 2
    assert extended["efficiency"]["default"]["frontier"] == first["efficiency"]["default"]["frontier"]


def test_results_folder_of_another_config_is_refused(tiny_run):
    _, out, _ = tiny_run
    with pytest.raises(L2SError, match="holds results of config 'tiny'"):
        run_benchmark(parse_config(dict(TINY, name="other")), out, show_progress=False)


def test_learned_run_generates_heldout_sets_for_table_1(tmp_path, monkeypatch):
    raw = dict(TINY, utilities=["oracle", "learned"], episodes=1, noise_levels=[], noise_utilities=[], rerun=False,
               spearman_episodes=2)
    out = tmp_path / "learned"
    results = run_benchmark(parse_config(raw), out, workers=2, show_progress=False)
    (row,) = results["spearman"]
    assert row["name"] == "default" and row["samples"] > 0 and -1.0 <= row["spearman"] <= 1.0
    assert len(list((out / "heldout").glob("default-*/shards/*.h5"))) == 2
    assert "Held-out sets: 2 oracle-driven episodes" in (out / "report.md").read_text()
    dtype = resolve_inference_dtype("auto")  # the run records the precision it resolved on this machine
    assert results["config"]["episode"]["inference_dtype"] == dtype and f"learned utility in {dtype};" in (out / "report.md").read_text()
    by_utility = {episode["utility"]: episode for episode in results["episodes"]}
    assert by_utility["learned"]["inference_dtype"] == dtype and by_utility["oracle"]["inference_dtype"] is None
    trace = json.loads((EpisodeJob("default", "learned", 0).folder(out) / "trace.json").read_text())
    assert trace["inference_dtype"] == dtype and trace["config"]["inference_dtype"] == dtype
    again = run_benchmark(parse_config(raw), out, workers=2, show_progress=False)
    assert again["episodes_run"] == 0 and again["spearman"] == results["spearman"]
    other = FLOAT32 if dtype == BFLOAT16 else BFLOAT16
    monkeypatch.setattr(learned, "cpu_supports_bfloat16", lambda: True)  # a folder of one precision refuses the other
    with pytest.raises(L2SError, match=f"inference_dtype '{dtype}' -> '{other}'"):
        run_benchmark(parse_config(dict(raw, episode=dict(raw["episode"], inference_dtype=other))), out,
                      show_progress=False)


def test_local_ray_gives_the_same_numbers(tiny_run, tmp_path):
    config, _, pooled = tiny_run
    raw = dict(TINY, noise_levels=[], noise_utilities=[], rerun=False)
    via_ray = run_benchmark(parse_config(raw), tmp_path / "ray", ray_address="local", show_progress=False)
    for utility in ("oracle", "frontier"):
        assert via_ray["efficiency"]["default"][utility]["mean"] == pytest.approx(
            pooled["efficiency"]["default"][utility]["mean"], rel=1e-12)


def test_a_rebuilt_scene_invalidates_its_episodes(tmp_path):
    import shutil

    from l2s_mj.benchmark.jobs import EpisodeJob
    from l2s_mj.scenes import scene_directory

    folder = tmp_path / "copy"
    shutil.copytree(scene_directory("default"), folder)
    config = parse_config(dict(TINY, scenes=[str(folder)]))
    job = EpisodeJob(str(folder), "oracle", 0)
    before = job.key(config)
    assert job.key(config) == before
    xml = folder / "scene.xml"
    xml.write_text(xml.read_text().replace("</mujoco>", "<!-- rebuilt -->\n</mujoco>"))
    assert job.key(config) != before


def test_pose_heights_reads_every_trace(tiny_run):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("pose_heights", Path(__file__).parents[1] / "eval" / "pose_heights.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    config, out, _ = tiny_run
    heights = module.pose_heights(out, ["oracle", "frontier"])
    assert set(heights["default"]) == {"oracle", "frontier"}
    assert all(len(values) == config.episodes and all(z > 0 for z in values) for values in heights["default"].values())
    assert module.main([str(out / "missing")]) == 2
