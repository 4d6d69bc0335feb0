"""Greedy next-best-view selection, exact or lazy (Minoux 1978; Krause & Golovin 2014).

Lazy evaluation treats each candidate's cached score as an upper bound on its current score
(true for a submodular utility such as the oracle: a view never gains from a fuller map). The
best candidate by cached score is re-scored until the best one is fresh, i.e. scored on the
current map; new candidates are scored in one batch first. ``rescore_batch`` > 1 re-scores the
best stale candidates that many at a time (for a utility whose batch costs about one pose, as a
ConvNet's on a CPU); tighter bounds never change the choice while the bound holds. Ties go to
the earliest candidate, in both modes, so lazy and exact greedy choose the same pose whenever
the bound holds.

Plateaus: when two or more candidates are active and every one of them has the same score
(typically 0: no candidate's view adds anything the utility can see), the utility gives no
preference and the earliest candidate would win, so an episode can wander in place. On such a
step the planner applies one tie-break, the same for every utility: the candidate with the
highest ``tie_break`` score wins (the episode passes the UnobservedVoxel gain, which turns and
moves the camera towards unknown space), earliest first among equals. In lazy mode the stale
candidates are re-scored before a plateau is declared, unless the common score is the
utility's ``score_floor`` (a utility that never scores below it, such as a gain of 0, cannot
be below a bound equal to it), so lazy and exact selection see the same plateaus.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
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
    plateau_steps: list = field(default_factory=list)

    @property
    def saved(self) -> int:
        return self.exhaustive - self.scored

    def as_dict(self) -> dict:
        return {"scored": self.scored, "exhaustive": self.exhaustive, "saved": self.saved,
                "plateau_steps": list(self.plateau_steps)}


class GreedySelector:
    """Pick ``argmax_p u(M_t, p)`` over a ``CandidateSet``; ``lazy`` re-scores only as needed;
    ``tie_break`` decides plateaus (None: the earliest candidate)."""

    def __init__(self, score: ScoreFn, lazy: bool = True, rescore_batch: int = 1,
                 tie_break: ScoreFn | None = None, score_floor: float | None = None):
        if int(rescore_batch) != rescore_batch or rescore_batch < 1:
            raise L2SError(f"planner: rescore_batch must be a positive integer, got {rescore_batch}")
        self._score = score
        self.lazy = bool(lazy)
        self.rescore_batch = int(rescore_batch)
        self.tie_break = tie_break
        self.score_floor = score_floor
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
        best = self._best(candidates, active, step)
        while self.tie_break is not None and len(active) > 1:
            level = candidates.score[best]
            if np.any(candidates.score[active] != level):
                return best
            stale = active[candidates.scored_at[active] != step]
            if len(stale) == 0 or level == self.score_floor:
                return self._break_tie(candidates, active, step)
            self._evaluate(candidates, stale, step)
            best = self._best(candidates, active, step)
        return best

    def _break_tie(self, candidates: CandidateSet, active: np.ndarray, step: int) -> int:
        self.stats.plateau_steps.append(int(step))
        start = time.perf_counter()
        values = np.asarray(self.tie_break(candidates.poses(active)), dtype=np.float64).reshape(-1)
        self.stats.score_seconds += time.perf_counter() - start
        if len(values) != len(active):
            raise L2SError(f"planner tie-break returned {len(values)} scores for {len(active)} poses")
        return int(active[np.argmax(np.where(np.isnan(values), -np.inf, values))])

    def _best(self, candidates: CandidateSet, active: np.ndarray, step: int) -> int:
        """The argmax of the utility (lazy: the best by cached score once it is fresh)."""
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
