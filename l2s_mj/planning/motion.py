"""Motion modes: which candidates a step may choose and how travel weighs them.

- ``teleport`` (the paper's): any candidate, travel ignored when choosing (still measured).
- ``local``: only the lattice neighbours of the current pose (the 9 moves) that a free path
  reaches; when none is left, the nearest reachable candidate (a recorded fallback step).
- ``cost_aware``: any reachable candidate, its score discounted by ``exp(-lambda * d)``, ``d``
  the travel cost in metres (``travel.Travel.cost_m``), as receding-horizon NBV planners do.

A mode gives each candidate a weight (1 where travel does not count, 0 where no free path
reaches it) and an upper bound on it that is cheap (straight-line distance), so the selector can
refine weights lazily: a path is searched only for a candidate whose bounded value leads. The
weighted value of a score ``s`` with weight ``w`` is ``s * w`` for ``s >= 0`` and ``s / w`` below
0, so a longer way is worse for any sign of score and ``lambda = 0`` is greedy exactly.
"""

from __future__ import annotations

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.planning.candidates import CandidateSet
from l2s_mj.planning.travel import PathFinder, Travel, lower_bound_cost_m

DEFAULT_TRAVEL_LAMBDA = 0.05  # per metre (a view 14 m away counts half): chosen on dev scenes, eval/travel_lambda_sweep.py


def weighted(scores, weights) -> np.ndarray:
    """Scores discounted by weights in (0, 1]; -inf where the weight is 0 (unreachable)."""
    scores = np.asarray(scores, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.where(scores >= 0, scores * weights, scores / weights)
    return np.where(weights > 0, value, -np.inf)


class Motion:
    """Teleport: every active candidate, weight 1 (the base of the other modes)."""

    name = "teleport"
    uses_travel = False
    settings_read: tuple[str, ...] = ()  # the episode settings it reads (they enter benchmark job keys)

    def __init__(self, paths: PathFinder):
        self.paths = paths
        self.origin = None
        self._travel: dict[int, Travel] = {}
        self.fallback_steps: list[int] = []

    def begin(self, origin_pose) -> None:
        """Start a selection from ``origin_pose`` on the current map (clears cached paths)."""
        self.origin = None if origin_pose is None else np.asarray(origin_pose, dtype=np.float64)
        self._travel = {}

    def travel(self, candidates: CandidateSet, entry: int) -> Travel:
        """The move from the origin to candidate ``entry`` (cached for this selection)."""
        travel = self._travel.get(int(entry))
        if travel is None:
            travel = self.paths.travel(self.origin, candidates.poses([entry])[0])
            self._travel[int(entry)] = travel
        return travel

    def allowed(self, candidates: CandidateSet, active: np.ndarray) -> np.ndarray:
        return active

    def weight_bounds(self, candidates: CandidateSet, entries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(upper bounds on the weights, whether each bound is the exact weight)."""
        return np.ones(len(entries)), np.ones(len(entries), dtype=bool)

    def weight(self, candidates: CandidateSet, entry: int) -> float:
        return 1.0

    def fallback(self, candidates: CandidateSet, active: np.ndarray, step: int) -> int | None:
        """The entry to move to when ``allowed`` leaves nothing reachable (None: teleport's choice)."""
        return None


class TravelWeightedMotion(Motion):
    """A mode whose weights need the free path: bounds from straight lines, exact from ``travel``."""

    uses_travel = True

    def weight_bounds(self, candidates, entries):
        if self.origin is None:  # the start: nothing to travel from
            return super().weight_bounds(candidates, entries)
        bounds = self._weight_bound(lower_bound_cost_m(self.origin, candidates.poses(entries)))
        known = np.zeros(len(entries), dtype=bool)
        if self._travel:  # the few candidates whose path was searched this selection (entries are sorted)
            searched = np.fromiter(self._travel, dtype=np.int64, count=len(self._travel))
            positions = np.minimum(np.searchsorted(entries, searched), len(entries) - 1)
            here = entries[positions] == searched
            known[positions[here]] = True
            bounds[positions[here]] = [self._weight_of(self._travel[int(e)]) for e in searched[here]]
        return bounds, known

    def weight(self, candidates, entry):
        return 1.0 if self.origin is None else self._weight_of(self.travel(candidates, entry))

    def _weight_of(self, travel: Travel) -> float:
        return float(self._weight_bound(np.array([travel.cost_m]))[0]) if travel.reachable else 0.0

    def _weight_bound(self, cost_m: np.ndarray) -> np.ndarray:
        return np.ones(len(cost_m))

    def fallback(self, candidates, active, step):
        """The active candidate with the cheapest free path (lazily, by straight-line bounds)."""
        if self.origin is None:
            return None
        order = active[np.argsort(lower_bound_cost_m(self.origin, candidates.poses(active)), kind="stable")]
        bounds = lower_bound_cost_m(self.origin, candidates.poses(order))
        best, best_cost = None, np.inf
        for entry, bound in zip(order, bounds):
            if bound >= best_cost:
                break
            travel = self.travel(candidates, entry)
            if travel.reachable and travel.cost_m < best_cost:
                best, best_cost = int(entry), travel.cost_m
        if best is not None:
            self.fallback_steps.append(int(step))
        return best


class LocalMotion(TravelWeightedMotion):
    name = "local"

    def allowed(self, candidates, active):
        if self.origin is None:
            return active
        neighbours = candidates.lattice.neighbours(candidates.lattice.keys(self.origin))[0]
        entries = candidates.lookup(neighbours)
        entries = entries[(entries >= 0)]
        return active[np.isin(active, entries)]


class CostAwareMotion(TravelWeightedMotion):
    name = "cost_aware"
    settings_read = ("travel_lambda",)

    def __init__(self, paths: PathFinder, travel_lambda: float = DEFAULT_TRAVEL_LAMBDA):
        super().__init__(paths)
        if not (np.isfinite(travel_lambda) and travel_lambda >= 0):
            raise L2SError(f"motion cost_aware: travel_lambda must be a number >= 0, got {travel_lambda}")
        self.travel_lambda = float(travel_lambda)

    def _weight_bound(self, cost_m):
        return np.exp(-self.travel_lambda * np.asarray(cost_m, dtype=np.float64))


MOTION_MODES = {"teleport": Motion, "local": LocalMotion, "cost_aware": CostAwareMotion}


def make_motion(name: str, paths: PathFinder, travel_lambda: float = DEFAULT_TRAVEL_LAMBDA) -> Motion:
    """The motion mode ``name`` over ``paths``; an unknown name -> L2SError listing the known ones."""
    if name not in MOTION_MODES:
        raise L2SError(f"motion mode {name!r}: unknown (choose from {', '.join(MOTION_MODES)})")
    if name == "cost_aware":
        return CostAwareMotion(paths, travel_lambda)
    if not (np.isfinite(travel_lambda) and travel_lambda >= 0):
        raise L2SError(f"motion {name}: travel_lambda must be a number >= 0, got {travel_lambda}")
    return MOTION_MODES[name](paths)
