"""eval/oracle_bound_lookahead.py: which starts it reruns, and bad input."""

import json

from eval_scripts import load_eval_script


def test_exception_starts_keep_one_row_per_start_with_the_best_other_utility():
    results = {"oracle_check": {
        "a": {"starts": 6, "exceptions": [
            {"start_index": 3, "utility": "frontier", "auc": 0.07, "oracle_auc": 0.06},
            {"start_index": 3, "utility": "learned", "auc": 0.09, "oracle_auc": 0.06},
            {"start_index": 1, "utility": "frontier", "auc": 0.02, "oracle_auc": 0.01}]},
        "b": {"starts": 6, "exceptions": []}}}
    rows = load_eval_script("oracle_bound_lookahead").exception_starts(results)
    assert [(r["scene"], r["start_index"], r["best_other"], r["best_other_auc"]) for r in rows] == [
        ("a", 1, "frontier", 0.02), ("a", 3, "learned", 0.09)]
    assert rows[1]["greedy_oracle_auc"] == 0.06


def test_a_file_that_is_not_benchmark_results_exits_2_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "results.json"
    bad.write_text(json.dumps({"config": {}}))
    out = tmp_path / "out.json"
    assert load_eval_script("oracle_bound_lookahead").main(["--results", str(bad), "--out", str(out)]) == 2
    assert not out.exists()
    assert "not a benchmark results.json" in capsys.readouterr().err
