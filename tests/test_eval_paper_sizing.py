"""eval/paper_sizing.py: one kind's run times its set-up, steps, finish and replay within one episode."""

import math

from eval_scripts import EVAL, load_eval_script

from l2s_mj.scenes import load_scene


def test_one_run_splits_an_episode_into_set_up_steps_finish_and_replay(monkeypatch):
    monkeypatch.syspath_prepend(str(EVAL))
    sizing = load_eval_script("paper_sizing")
    settings = {"scene": str(load_scene("default").dir.resolve()), "utility": "random", "noise": "low",
                "steps": 3, "width": 64, "height": 48}
    row = sizing.run_kind(sizing.ROOT, settings)
    parts = ("setup_cpu_seconds", "finish_cpu_seconds", "step_cpu_seconds", "replay_cpu_seconds", "floor_ms")
    assert all(row[name] > 0 for name in parts)
    whole = row["setup_cpu_seconds"] + row["finish_cpu_seconds"] + 3 * row["step_cpu_seconds"] + row["replay_cpu_seconds"]
    assert math.isclose(row["cpu_seconds"], whole, rel_tol=1e-9)
    assert row["efficiency"] > 0
