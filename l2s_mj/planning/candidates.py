"""The candidate viewpoint set of the paper's greedy planner (section 4.4).

It starts with the start pose and grows by the collision-free neighbours of each visited
pose; a pose observed ``max_visits`` times (2 in the paper) is dropped for good; a pose outside
the scene's explorable bounds is never a candidate. Each entry caches its last utility score and
the step it was computed at, which lazy greedy selection reads as an upper bound.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.planning.lattice import PoseLattice, within_bounds

Collides = Callable[[np.ndarray], np.ndarray]


class CandidateSet:
    """Candidate poses in insertion order, keyed exactly by ``PoseLattice`` keys.

    ``index`` values (stable, in insertion order) address entries; ``active()`` lists the
    indices that are still candidates.
    """

    def __init__(self, lattice: PoseLattice, bounds_min, bounds_max, max_visits: int = 2):
        if max_visits < 1:
            raise L2SError(f"candidate set: max_visits must be >= 1, got {max_visits}")
        self.lattice = lattice
        self.bounds_min = np.asarray(bounds_min, dtype=np.float64)
        self.bounds_max = np.asarray(bounds_max, dtype=np.float64)
        self.max_visits = int(max_visits)
        self._index: dict[tuple, int] = {}
        self._keys = np.zeros((0, 4), dtype=np.int64)
        self._poses = np.zeros((0, 6), dtype=np.float64)
        self.visits = np.zeros(0, dtype=np.int64)
        self.is_active = np.zeros(0, dtype=bool)
        self.score = np.zeros(0, dtype=np.float64)
        self.scored_at = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.is_active.sum())

    def active(self) -> np.ndarray:
        """Indices of the current candidates, in insertion order."""
        return np.flatnonzero(self.is_active)

    def poses(self, indices=None) -> np.ndarray:
        return self._poses if indices is None else self._poses[indices]

    def keys(self, indices=None) -> np.ndarray:
        return self._keys if indices is None else self._keys[indices]

    def lookup(self, keys) -> np.ndarray:
        """Entry index of each key ``[K, 4]`` (-1 where the key is not in the set)."""
        keys = np.atleast_2d(np.asarray(keys, dtype=np.int64))
        return np.array([self._index.get(tuple(int(v) for v in key), -1) for key in keys], dtype=np.int64)

    def copy(self) -> "CandidateSet":
        """An independent copy (a lookahead planner visits and expands it without touching this one)."""
        other = CandidateSet(self.lattice, self.bounds_min, self.bounds_max, self.max_visits)
        other._index = dict(self._index)
        for name in ("_keys", "_poses", "visits", "is_active", "score", "scored_at"):
            setattr(other, name, getattr(self, name).copy())
        return other

    def add(self, keys) -> np.ndarray:
        """Add keys that are new and within bounds; returns the indices of the entries added."""
        keys = np.atleast_2d(np.asarray(keys, dtype=np.int64))
        poses = self.lattice.poses(keys)
        inside = within_bounds(poses, self.bounds_min, self.bounds_max)
        added = []
        for key, pose, ok in zip(keys, poses, inside):
            key_tuple = tuple(int(v) for v in key)
            if not ok or key_tuple in self._index:
                continue
            self._index[key_tuple] = len(self._keys) + len(added)
            added.append((key, pose))
        if not added:
            return np.zeros(0, dtype=np.int64)
        first = len(self._keys)
        count = len(added)
        self._keys = np.concatenate([self._keys, np.stack([k for k, _ in added])])
        self._poses = np.concatenate([self._poses, np.stack([p for _, p in added])])
        self.visits = np.concatenate([self.visits, np.zeros(count, dtype=np.int64)])
        self.is_active = np.concatenate([self.is_active, np.ones(count, dtype=bool)])
        self.score = np.concatenate([self.score, np.full(count, np.inf)])
        self.scored_at = np.concatenate([self.scored_at, np.full(count, -1, dtype=np.int64)])
        return np.arange(first, first + count)

    def free_neighbours(self, key, collides: Collides) -> np.ndarray:
        """Keys ``[K, 4]`` of the in-bounds neighbours of ``key`` that ``collides`` accepts."""
        neighbours = self.lattice.neighbours(key)[0]
        poses = self.lattice.poses(neighbours)
        inside = within_bounds(poses, self.bounds_min, self.bounds_max)
        neighbours, poses = neighbours[inside], poses[inside]
        if len(neighbours) == 0:
            return neighbours
        blocked = np.asarray(collides(poses[:, :3]), dtype=bool)
        return neighbours[~blocked]

    def visit(self, index: int) -> None:
        """Record an observation from entry ``index``; drop it once observed ``max_visits`` times."""
        self.visits[index] += 1
        if self.visits[index] >= self.max_visits:
            self.is_active[index] = False

    def expand(self, index: int, collides: Collides) -> np.ndarray:
        """Add the collision-free neighbours of entry ``index``; returns those neighbours' keys."""
        free = self.free_neighbours(self._keys[index], collides)
        if len(free):
            self.add(free)
        return free
