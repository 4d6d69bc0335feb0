"""Greedy next-best-view selection, exact or lazy (Minoux 1978; Krause & Golovin 2014).

Lazy evaluation treats each candidate's cached score as an upper bound on its current score
(true for a submodular utility such as the oracle: a view never gains from a fuller map). The
best candidate by cached score is re-scored until the best one is fresh, i.e. scored on the
current map; new candidates are scored in one batch first. ``rescore_batch`` > 1 re-scores the
best stale candidates that many at a time (for a utility whose batch costs about one pose, as a
ConvNet's on a CPU); tighter bounds never change the choice while the bound holds. Ties go to
the earliest candidate, in both modes, so lazy and exact greedy choose the same pose whenever
the bound holds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.planning.candidates import CandidateSet

ScoreFn = Callable[[np.ndarray], np.ndarray]


@dataclass
class SelectionStats:
    """Counts over an episode: scores computed, scores exact greedy computes, time spent scoring."""

    scored: int = 0
    exhaustive: int = 0
    score_seconds: float = 0.0

    @property
    def saved(self) -> int:
        return self.exhaustive - self.scored

    def as_dict(self) -> dict:
        return {"scored": self.scored, "exhaustive": self.exhaustive, "saved": self.saved}


class GreedySelector:
    """Pick ``argmax_p u(M_t, p)`` over a ``CandidateSet``; ``lazy`` re-scores only as needed."""

    def __init__(self, score: ScoreFn, lazy: bool = True, rescore_batch: int = 1):
        if int(rescore_batch) != rescore_batch or rescore_batch < 1:
            raise L2SError(f"planner: rescore_batch must be a positive integer, got {rescore_batch}")
        self._score = score
        self.lazy = bool(lazy)
        self.rescore_batch = int(rescore_batch)
        self.stats = SelectionStats()

    def _evaluate(self, candidates: CandidateSet, indices: np.ndarray, step: int) -> None:
        start = time.perf_counter()
        values = np.asarray(self._score(candidates.poses(indices)), dtype=np.float64).reshape(-1)
        self.stats.score_seconds += time.perf_counter() - start
        if len(values) != len(indices):
            raise L2SError(f"utility returned {len(values)} scores for {len(indices)} poses")
        candidates.score[indices] = np.where(np.isnan(values), -np.inf, values)
        candidates.scored_at[indices] = step
        self.stats.scored += len(indices)

    def select(self, candidates: CandidateSet, step: int) -> int:
        """Entry index of the chosen candidate at ``step`` (each step must be a new number)."""
        active = candidates.active()
        if len(active) == 0:
            raise L2SError(f"planner: no candidate pose left at step {step}")
        self.stats.exhaustive += len(active)
        if not self.lazy:
            self._evaluate(candidates, active, step)
            return int(active[np.argmax(candidates.score[active])])
        unscored = active[candidates.scored_at[active] < 0]
        if len(unscored):
            self._evaluate(candidates, unscored, step)
        while True:
            best = int(active[np.argmax(candidates.score[active])])
            if candidates.scored_at[best] == step:
                return best
            if self.rescore_batch == 1:
                self._evaluate(candidates, np.array([best]), step)
                continue
            stale = active[candidates.scored_at[active] != step]
            ranked = stale[np.argsort(-candidates.score[stale], kind="stable")]
            self._evaluate(candidates, ranked[:self.rescore_batch], step)
