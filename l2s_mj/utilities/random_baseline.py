"""Random utility: a seeded baseline that knows nothing about the map.

score(p) = a uniform number in [0, 1), a hash (splitmix64) of the seed and the pose rounded to
1e-6 m / 1e-6 deg. Scores are a fixed function of (seed, pose): the same seed gives the same
numbers whatever the order, batching or number of calls (so lazy and exact greedy agree), and
the planner's choice among candidates is a seeded random order.
"""

from __future__ import annotations

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.utilities.base import Utility

QUANTUM = 1e-6
_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        x = (x + np.uint64(0x9E3779B97F4A7C15)) & _MASK
        x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _MASK
        x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _MASK
        return x ^ (x >> np.uint64(31))


class RandomUtility(Utility):
    """Uniform pseudo-random score per (seed, pose)."""


    def __init__(self, seed: int = 0):
        try:
            self.seed = int(seed)
        except (TypeError, ValueError):
            raise L2SError(f"utility random: seed must be an integer, got {seed!r}") from None

    def _score(self, voxel_map, poses: np.ndarray) -> np.ndarray:
        keys = np.round(poses / QUANTUM).astype(np.int64).view(np.uint64)
        state = _splitmix64(np.full(len(poses), np.uint64(self.seed & 0xFFFFFFFFFFFFFFFF)))
        for column in range(keys.shape[1]):
            state = _splitmix64(state ^ keys[:, column])
        return (state >> np.uint64(11)).astype(np.float64) * 2.0**-53
