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

Motion modes (``motion``): the selector chooses among the candidates the mode allows, by score
times the mode's travel weight (``motion.weighted``). Weights are refined lazily like scores: a
candidate's straight-line bound stands until it leads, then its free path is searched; one with
no free path leaves the choice. Teleport's weights are all 1, so it is the paper's selection.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.planning.candidates import CandidateSet
from l2s_mj.planning.motion import Motion, weighted

ScoreFn = Callable[[np.ndarray], np.ndarray]


@dataclass
class SelectionStats:
    """Counts over an episode: scores computed, scores exact greedy computes, time spent scoring."""

    scored: int = 0
    exhaustive: int = 0
    score_seconds: float = 0.0
    plateau_steps: list = field(default_factory=list)
    unreachable_steps: list = field(default_factory=list)

    @property
    def saved(self) -> int:
        return self.exhaustive - self.scored

    def as_dict(self) -> dict:
        return {"scored": self.scored, "exhaustive": self.exhaustive, "saved": self.saved,
                "plateau_steps": list(self.plateau_steps),
                "unreachable_steps": list(self.unreachable_steps)}


class GreedySelector:
    """Pick ``argmax_p u(M_t, p)`` over a ``CandidateSet``; ``lazy`` re-scores only as needed;
    ``tie_break`` decides plateaus (None: the earliest candidate); ``motion`` restricts and weighs
    the candidates by travel (None: teleport); ``context`` (a ``registry.PlannerContext``) is for
    planners that look ahead and unused here."""

    def __init__(self, score: ScoreFn, lazy: bool = True, rescore_batch: int = 1,
                 tie_break: ScoreFn | None = None, score_floor: float | None = None, motion: Motion | None = None,
                 context=None):
        if int(rescore_batch) != rescore_batch or rescore_batch < 1:
            raise L2SError(f"planner: rescore_batch must be a positive integer, got {rescore_batch}")
        self._score = score
        self.lazy = bool(lazy)
        self.rescore_batch = int(rescore_batch)
        self.tie_break = tie_break
        self.score_floor = score_floor
        self.motion = motion if motion is not None else Motion(None)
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

    def select(self, candidates: CandidateSet, step: int, origin=None) -> int:
        """Entry index of the chosen candidate at ``step`` (each step must be a new number), moving
        from ``origin`` (the current pose [6]; None at the start, where there is no travel)."""
        active = candidates.active()
        if len(active) == 0:
            raise L2SError(f"planner: no candidate pose left at step {step}")
        self.motion.begin(origin)
        pool = self.motion.allowed(candidates, active)
        self.stats.exhaustive += len(pool)
        best, pool = self._best(candidates, pool, step)
        if best is None:
            fallback = self.motion.fallback(candidates, active, step)
            if fallback is not None:
                return fallback
            self.stats.unreachable_steps.append(int(step))
            self.motion.begin(None)
            best, pool = self._best(candidates, active, step)
        while self.tie_break is not None and len(pool) > 1:
            level = candidates.score[best]
            if np.any(candidates.score[pool] != level):
                return best
            stale = pool[candidates.scored_at[pool] != step]
            if len(stale) == 0 or level == self.score_floor:
                return self._break_tie(candidates, pool, step)
            self._evaluate(candidates, stale, step)
            best, pool = self._best(candidates, pool, step)
        return best

    def _break_tie(self, candidates: CandidateSet, pool: np.ndarray, step: int) -> int:
        self.stats.plateau_steps.append(int(step))
        start = time.perf_counter()
        values = np.asarray(self.tie_break(candidates.poses(pool)), dtype=np.float64).reshape(-1)
        self.stats.score_seconds += time.perf_counter() - start
        if len(values) != len(pool):
            raise L2SError(f"planner tie-break returned {len(values)} scores for {len(pool)} poses")
        values = np.where(np.isnan(values), -np.inf, values)
        while True:
            weights, known = self.motion.weight_bounds(candidates, pool)
            lead = int(np.argmax(weighted(values, weights)))
            if known[lead]:
                return int(pool[lead])
            self.motion.weight(candidates, pool[lead])

    def _best(self, candidates: CandidateSet, pool: np.ndarray, step: int) -> tuple[int | None, np.ndarray]:
        """The argmax of the weighted utility over ``pool``, and the pool without the candidates
        found unreachable (best None when none is left)."""
        ranked, pool = self.ranked(candidates, pool, step, 1)
        return (int(ranked[0]) if len(ranked) else None), pool

    def ranked(self, candidates: CandidateSet, pool: np.ndarray, step: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``count`` best of ``pool`` by weighted score, each fresh and with its exact weight,
        best first (lazy: only the leaders are refined), and the pool without the unreachable."""
        if not self.lazy:
            self._evaluate(candidates, pool, step)
        else:
            unscored = pool[candidates.scored_at[pool] < 0]
            if len(unscored):
                self._evaluate(candidates, unscored, step)
        while len(pool):
            weights, known = self.motion.weight_bounds(candidates, pool)
            values = weighted(candidates.score[pool], weights)
            leaders = [int(np.argmax(values))] if count == 1 else np.argsort(-values, kind="stable")[:count]
            pending = [i for i in leaders if not known[i] or candidates.scored_at[pool[i]] != step]
            if not pending:
                return pool[leaders], pool
            lead = pending[0]
            if not known[lead]:
                if self.motion.weight(candidates, pool[lead]) == 0.0:
                    pool = np.delete(pool, lead)
                continue
            if self.rescore_batch == 1:
                self._evaluate(candidates, pool[[lead]], step)
                continue
            stale = np.flatnonzero(candidates.scored_at[pool] != step)
            stale = stale[np.argsort(-values[stale], kind="stable")]
            self._evaluate(candidates, pool[stale[:self.rescore_batch]], step)
        return pool, pool
