"""Pose lattice keys, the candidate set and lazy vs exact greedy selection (no scene needed)."""

import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.planning import CandidateSet, GreedySelector, PoseLattice, within_bounds

RIGHT, LEFT, DOWN, UP, FORWARD, BACKWARD, YAW_LEFT, YAW_RIGHT, TURN = range(9)


def walk(lattice, key, moves):
    key = np.asarray(key)[None]
    for move in moves:
        key = lattice.neighbours(key)[:, move]
    return key[0]


def test_two_paths_to_a_pose_give_one_key():
    lattice = PoseLattice()
    start = lattice.keys([1.234, -5.6, 10.0, 35.0, 0.0, 0.0])[0]
    a = walk(lattice, start, [FORWARD, YAW_LEFT, RIGHT, YAW_RIGHT, FORWARD])
    b = walk(lattice, start, [FORWARD, FORWARD, YAW_LEFT, RIGHT, YAW_RIGHT])
    c = walk(lattice, start, [TURN, BACKWARD, BACKWARD, TURN, YAW_LEFT, RIGHT, YAW_RIGHT])
    assert tuple(a) == tuple(b) == tuple(c)


def test_long_random_walk_and_its_reverse_return_exactly():
    lattice = PoseLattice()
    start = lattice.keys([0.0, 0.0, 20.0, 0.0, 0.0, 0.0])[0]
    inverse = {RIGHT: LEFT, LEFT: RIGHT, DOWN: UP, UP: DOWN, FORWARD: BACKWARD, BACKWARD: FORWARD,
               YAW_LEFT: YAW_RIGHT, YAW_RIGHT: YAW_LEFT, TURN: TURN}
    moves = list(np.random.default_rng(3).integers(0, 9, size=500))
    end = walk(lattice, start, moves)
    back = walk(lattice, end, [inverse[m] for m in reversed(moves)])
    assert tuple(back) == tuple(start)


def test_neighbours_follow_the_camera_axes_and_yaw_stays_on_5_degrees():
    lattice = PoseLattice()
    key = lattice.keys([10.0, 20.0, 30.0, 90.0, 0.0, 0.0])
    poses = lattice.poses(lattice.neighbours(key)[0])
    assert poses.shape == (9, 6)
    np.testing.assert_allclose(poses[FORWARD, :3], [10.0, 22.5, 30.0], atol=1e-9)
    np.testing.assert_allclose(poses[RIGHT, :3], [12.5, 20.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(poses[DOWN, :3], [10.0, 20.0, 27.5], atol=1e-9)
    np.testing.assert_allclose(poses[YAW_LEFT:, 3], [115.0, 65.0, 270.0])
    steps = np.random.default_rng(0).integers(0, 9, size=200)
    key = lattice.keys([0, 0, 0, 0, 0, 0])
    for move in steps:
        key = lattice.neighbours(key)[:, move]
        assert lattice.poses(key)[0, 3] % 5 == 0


def test_snap_and_bad_poses():
    lattice = PoseLattice(tolerance=0.01)
    np.testing.assert_allclose(lattice.snap([1.004, 2.0, 3.0, 362.0, 7.0, 1.0])[0],
                               [1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    with pytest.raises(L2SError):
        lattice.keys([np.nan, 0, 0, 0, 0, 0])
    with pytest.raises(L2SError):
        PoseLattice(yaw_turn_deg=7)


def test_candidate_set_bounds_visits_and_collisions():
    lattice = PoseLattice()
    candidates = CandidateSet(lattice, [-3.0, -3.0, -3.0], [3.0, 3.0, 3.0])
    start = lattice.keys([0, 0, 0, 0, 0, 0])
    assert list(candidates.add(start)) == [0]
    assert len(candidates.add(start)) == 0
    assert len(candidates.add(lattice.keys([5.0, 0, 0, 0, 0, 0]))) == 0
    free = candidates.expand(0, lambda positions: positions[:, 2] < -1.0)
    assert len(free) == 8 and len(candidates) == 9
    assert within_bounds(lattice.poses(free), [-3] * 3, [3] * 3).all()
    candidates.visit(0)
    assert candidates.is_active[0]
    candidates.visit(0)
    assert not candidates.is_active[0]
    assert len(candidates.add(start)) == 0 and len(candidates) == 8


def coverage_problem(seed=0, poses=40, items=300):
    """A weighted coverage function: submodular, so lazy greedy must equal exact greedy."""
    rng = np.random.default_rng(seed)
    sees = rng.random((poses, items)) < 0.08
    weights = rng.random(items)
    return sees, weights


def run_greedy(lazy, steps=15, rescore_batch=1):
    sees, weights = coverage_problem()
    lattice = PoseLattice()
    candidates = CandidateSet(lattice, [-1e3] * 3, [1e3] * 3, max_visits=2)
    candidates.add(lattice.keys(np.c_[np.arange(len(sees)) * 3.0, np.zeros((len(sees), 5))]))
    covered = np.zeros(sees.shape[1], dtype=bool)

    def score(poses):
        rows = np.rint(poses[:, 0] / 3.0).astype(int)
        return (sees[rows] & ~covered).astype(float) @ weights

    selector = GreedySelector(score, lazy=lazy, rescore_batch=rescore_batch)
    chosen = []
    for step in range(steps):
        index = selector.select(candidates, step)
        chosen.append(index)
        covered |= sees[index]
        candidates.visit(index)
    return chosen, selector.stats


def test_lazy_greedy_equals_exact_on_a_submodular_function_and_saves_scores():
    lazy_choice, lazy_stats = run_greedy(True)
    exact_choice, exact_stats = run_greedy(False)
    assert lazy_choice == exact_choice
    assert exact_stats.saved == 0
    assert lazy_stats.exhaustive == exact_stats.exhaustive
    assert 0 < lazy_stats.saved < lazy_stats.exhaustive


def test_batched_lazy_rescoring_keeps_the_exact_choice():
    batched_choice, batched_stats = run_greedy(True, rescore_batch=4)
    lazy_choice, lazy_stats = run_greedy(True)
    assert batched_choice == lazy_choice == run_greedy(False)[0]
    assert lazy_stats.scored <= batched_stats.scored < batched_stats.exhaustive
    with pytest.raises(L2SError, match="rescore_batch"):
        GreedySelector(lambda poses: np.zeros(len(poses)), rescore_batch=0)


def test_no_candidates_left_is_an_error():
    lattice = PoseLattice()
    candidates = CandidateSet(lattice, [-1] * 3, [1] * 3, max_visits=1)
    candidates.add(lattice.keys([0, 0, 0, 0, 0, 0]))
    selector = GreedySelector(lambda poses: np.zeros(len(poses)))
    candidates.visit(selector.select(candidates, 0))
    with pytest.raises(L2SError, match="no candidate"):
        selector.select(candidates, 1)


def plateau_candidates(count=6):
    lattice = PoseLattice()
    candidates = CandidateSet(lattice, [-1e3] * 3, [1e3] * 3, max_visits=2)
    candidates.add(lattice.keys(np.c_[np.arange(count) * 3.0, np.zeros((count, 5))]))
    return candidates


def tie_break(poses):
    """Prefers the candidate at x = 9 (an unknown-space gain stand-in)."""
    return -np.abs(poses[:, 0] - 9.0)


@pytest.mark.parametrize("level", [0.0, 0.7])
def test_a_plateau_goes_to_the_tie_break_for_every_utility_and_lazy_equals_exact(level):
    chosen = []
    for lazy in (True, False):
        for floor in (0.0, None):
            candidates = plateau_candidates()
            selector = GreedySelector(lambda poses: np.full(len(poses), level), lazy=lazy, tie_break=tie_break,
                                      score_floor=floor)
            chosen.append([selector.select(candidates, step) for step in range(3)])
            assert selector.stats.plateau_steps == [0, 1, 2]
    assert all(choice == [3, 3, 3] for choice in chosen)


def test_a_single_best_candidate_is_no_plateau():
    candidates = plateau_candidates()
    selector = GreedySelector(lambda poses: (poses[:, 0] == 6.0).astype(float), tie_break=tie_break, score_floor=0.0)
    assert selector.select(candidates, 0) == 2
    assert selector.stats.plateau_steps == []


def test_lazy_rescores_stale_bounds_above_the_floor_before_declaring_a_plateau():
    candidates = plateau_candidates()
    values = {"now": np.full(6, 1.0)}
    selector = GreedySelector(lambda poses: values["now"][np.rint(poses[:, 0] / 3.0).astype(int)],
                              tie_break=tie_break, score_floor=0.0)
    selector.select(candidates, 0)
    values["now"] = np.array([1.0, 0.5, 0.5, 0.5, 0.5, 0.5])
    assert selector.select(candidates, 1) == 0
    assert selector.stats.plateau_steps == [0]


def test_without_a_tie_break_the_earliest_candidate_wins():
    candidates = plateau_candidates()
    selector = GreedySelector(lambda poses: np.zeros(len(poses)))
    assert selector.select(candidates, 0) == 0
