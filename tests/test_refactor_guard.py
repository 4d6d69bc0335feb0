"""A refactor changes no number: a tiny benchmark over every utility, noise kind and Table 1 gives
exactly the committed ``eval/results/refactor_guard.json`` (rewrite it with
``python eval/refactor_guard.py --write`` only for a change that is meant to move numbers).

Table 1's loss and MSE are float32 torch sums whose order follows torch's thread count, which an
earlier test in the same process may have set; they are compared to 1e-6, everything else exactly."""

import json

import pytest
from eval_scripts import load_eval_script


def test_tiny_benchmark_numbers_equal_the_committed_ones():
    guard = load_eval_script("refactor_guard")
    committed = json.loads(guard.COMMITTED.read_text())
    fresh = json.loads(json.dumps(guard.guard_numbers(), sort_keys=True))
    assert fresh["config"] == committed["config"]
    assert sorted(fresh["episodes"]) == sorted(committed["episodes"])
    for key, episode in committed["episodes"].items():
        assert fresh["episodes"][key] == episode, key
    for fresh_row, committed_row in zip(fresh["spearman"], committed["spearman"], strict=True):
        for key, value in committed_row.items():
            assert fresh_row[key] == (pytest.approx(value, rel=1e-6) if key in ("loss", "mse") else value), key
    for key in guard.CELL_KEYS:
        assert fresh[key] == committed[key], key
