"""Aggregates across scenes (interquartile mean, stratified bootstrap, probability of improvement,
performance profile) against hand-computed cases, and the --add comparison table."""

import numpy as np
import pytest
from scipy import stats

from l2s_mj.benchmark import aggregate
from l2s_mj.benchmark.statistics import (
    interquartile_mean,
    performance_profile,
    pooled_iqm,
    probability_of_improvement,
    stratified_bootstrap_ci,
)


def test_the_interquartile_mean_drops_a_quarter_at_each_end():
    assert interquartile_mean([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert interquartile_mean([10, 0, 1, 2, 100]) == pytest.approx(13 / 3)  # n = 5: one value off each end
    assert interquartile_mean([1, 2, 3]) == pytest.approx(2.0)  # n < 4: nothing dropped
    values = np.random.default_rng(3).normal(size=37)
    assert interquartile_mean(values) == pytest.approx(stats.trim_mean(values, 0.25))
    assert np.allclose(interquartile_mean(np.array([[4, 1, 3, 2], [0, 0, 8, 8]]), axis=-1), [2.5, 4.0])


def test_the_stratified_bootstrap_keeps_every_scenes_share():
    # two scenes of two starts: every resample pools two 0s and two 1s only if it stays within its scene
    strata = [[0.0, 0.0], [1.0, 1.0]]
    assert pooled_iqm(strata) == pytest.approx(0.5)
    assert stratified_bootstrap_ci(pooled_iqm, strata) == (0.5, 0.5)
    assert stratified_bootstrap_ci(pooled_iqm, [[0.3], [0.7]]) is None  # nothing to resample
    low, high = stratified_bootstrap_ci(pooled_iqm, [[0.0, 1.0, 2.0, 3.0], [10.0, 11.0, 12.0, 13.0]])
    assert low < pooled_iqm([[0.0, 1.0, 2.0, 3.0], [10.0, 11.0, 12.0, 13.0]]) < high


def test_the_probability_of_improvement_counts_pairs_per_scene_then_averages():
    # scene 1: x = [1, 3] vs y = [2, 2]: 2 of 4 pairs above -> 0.5; scene 2: x = [5] vs y = [5, 4]: tie 0.5 + 1 -> 0.75
    assert probability_of_improvement([[1, 3], [5]], [[2, 2], [5, 4]]) == pytest.approx((0.5 + 0.75) / 2)
    assert probability_of_improvement([[2, 2]], [[2, 2]]) == pytest.approx(0.5)
    low, high = stratified_bootstrap_ci(probability_of_improvement, [[1, 3, 4]], [[2, 2, 0]])
    assert 0.0 <= low <= probability_of_improvement([[1, 3, 4]], [[2, 2, 0]]) <= high <= 1.0


def test_the_performance_profile_weighs_scenes_alike():
    # scene 1 has four starts, scene 2 one: above 0.5 are 1 of 4 and 1 of 1 -> (0.25 + 1) / 2
    profile = performance_profile([[0.1, 0.2, 0.3, 0.9], [0.6]], [0.0, 0.5, 0.95])
    assert np.allclose(profile, [1.0, 0.625, 0.0])


def _episode(scene, utility, start, curve):
    return {"scene": scene, "utility": utility, "start_index": start, "noise": "none", "efficiency": float(sum(curve)),
            "obs_surf": curve, "surface_voxels": 10}


def test_across_scenes_normalises_each_start_by_the_oracle_and_compares_with_the_best_baseline():
    episodes = []
    for scene in ("a", "b"):
        for start in range(2):
            episodes += [_episode(scene, "oracle", start, [2.0, 4.0]),  # AUC 0.3
                         _episode(scene, "frontier", start, [1.0, 2.0]),  # half the oracle's
                         _episode(scene, "average_entropy", start, [0.5, 1.0 + start]),  # 0.25, 0.417
                         _episode(scene, "learned", start, [2.0, 4.0 - start])]  # 1.0, 0.833
    across = aggregate.across_scenes(episodes)
    assert across["best_baseline"] == "frontier"
    cells = across["utilities"]
    assert cells["frontier"]["iqm"] == pytest.approx(0.5) and cells["frontier"]["iqm_ci95"] == (0.5, 0.5)
    assert cells["learned"]["iqm"] == pytest.approx((1.0 + 5 / 6) / 2)
    assert cells["learned"]["improvement_over_best"]["probability"] == pytest.approx(1.0)
    assert cells["average_entropy"]["improvement_over_best"]["probability"] == pytest.approx(0.0)
    assert "improvement_over_best" not in cells["frontier"] and cells["oracle"]["starts"] == 4
    shares = across["profile"]["share_above"]
    assert shares["frontier"][0] == 1.0 and shares["frontier"][-1] == 0.0


def test_against_each_pairs_the_added_utility_with_every_other_one_per_scene_and_pooled():
    episodes = []
    for scene in ("a", "b"):
        for start in range(3):
            episodes += [_episode(scene, "oracle", start, [2.0, 4.0]), _episode(scene, "frontier", start, [1.0, 2.0]),
                         _episode(scene, "mine", start, [1.0 + start, 2.0])]
    table = aggregate.against_each(episodes, "mine")
    assert set(table["scenes"]) == {"a", "b"} and set(table["pooled"]) == {"frontier", "oracle"}
    pooled = table["pooled"]["frontier"]["per_start_normalised"]
    assert pooled["episodes"] == 6 and pooled["mean"] == pytest.approx(np.mean([0, 1, 2]) / 6)
    assert table["pooled"]["oracle"]["coverage_auc"]["resolved"]
