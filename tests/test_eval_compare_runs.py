"""eval/compare_runs.py: episodes matched across two runs, equal or different."""

from eval_scripts import load_eval_script


def test_episodes_are_matched_by_identity_and_compared_by_curve_and_path():
    def episode(utility, start, curve, variant=None):
        return {"scene": "s", "utility": utility, "noise": "none", "start_index": start, "obs_surf": curve,
                "travel_m": [1.0], **({"variant": variant} if variant else {})}

    first = {"episodes": [episode("oracle", 0, [1, 2]), episode("learned", 0, [1, 2]), episode("learned", 1, [1])]}
    second = {"episodes": [episode("oracle", 0, [1, 2]), episode("learned", 0, [1, 3]),
                           episode("learned", 0, [1, 2], variant="greedy/local")]}
    report = load_eval_script("compare_runs").compare(first, second)
    assert (report["matched"], report["only_first"], report["only_second"]) == (2, 1, 1)
    assert report["by_utility"] == {"learned": {"greedy/teleport": {"equal": 0, "different": 1}},
                                    "oracle": {"greedy/teleport": {"equal": 1, "different": 0}}}
