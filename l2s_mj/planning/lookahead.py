"""Multi-step lookahead (the paper's first item of future work): beam search over the candidate graph.

At each step the greedy choice is made as usual (plateaus and motion fallbacks keep their rules).
Then the ``beam`` best candidates by weighted score are each visited in simulation: a measurement
is simulated at the candidate (``PlannerContext.simulate``), integrated into the map inside
``VoxelMap.trial`` (restored exactly afterwards), the candidate set is copied, visited and
expanded, and the best follow-up is found on that map, recursively to ``depth`` steps. A
candidate's value is the sum of the weighted scores along its best branch (undiscounted, as the
efficiency sums ObsSurf over the steps); the first step of the best branch is taken, the earliest
beam among equal values, so depth 1 is greedy exactly.

Follow-ups are chosen lazily: the cached scores of the real candidate set are upper bounds on
their scores after one more measurement (the bound lazy greedy already relies on), so a branch
re-scores only its leaders and its new neighbours. ``budget`` caps the utility evaluations that
branches may spend per step; each branch needs at least its new neighbours (up to 9) and its
leader, so a budget below ``10 x`` the number of branches cannot be met and is refused. When a
step's budget runs out, the beams not yet searched are left out of that step's choice (counted
in ``budget_steps``).

Simulated measurements: the oracle's are the ground truth (rendered); a map-only utility's are
rays cast into the current map (``map_rays``) under one convention for unknown space: it is
transparent. A ray passes through free and unknown voxels and stops at the first occupied one,
which it reports as a surface; no occupied voxel within range is no return. So a simulated view
clears the unknown space it looks into, and a follow-up view of the same space scores less: the
overlap that greedy selection cannot see. (Treating unknown space as a surface instead was
measured too, on washington1 and paris with the learned utility: the lookahead then gained
nothing over greedy.)
"""

from __future__ import annotations

import copy

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Rays, camera_rotation
from l2s_mj.mapping.kernels import OCCUPIED
from l2s_mj.planning.candidates import CandidateSet
from l2s_mj.planning.greedy import GreedySelector
from l2s_mj.planning.motion import weighted
from l2s_mj.planning.registry import PlannerContext

NEW_NEIGHBOURS_PER_BRANCH = 9
MAX_DEPTH = 4
MAX_BEAM = 16


def branch_count(depth: int, beam: int) -> int:
    """Simulated branches one step searches: beam + beam^2 + ... + beam^(depth - 1)."""
    return sum(beam ** level for level in range(1, depth))


def check_lookahead(depth, beam, budget) -> None:
    """Depth 1..4, beam 1..16, and a budget that covers every branch's minimum (one L2SError line)."""
    if not (isinstance(depth, int) and 1 <= depth <= MAX_DEPTH):
        raise L2SError(f"planner lookahead: depth must be an integer 1..{MAX_DEPTH}, got {depth!r}")
    if not (isinstance(beam, int) and 1 <= beam <= MAX_BEAM):
        raise L2SError(f"planner lookahead: beam must be an integer 1..{MAX_BEAM}, got {beam!r}")
    needed = branch_count(depth, beam) * (NEW_NEIGHBOURS_PER_BRANCH + 1)
    if not isinstance(budget, int) or budget < needed:
        raise L2SError(f"planner lookahead: a budget of {budget!r} utility evaluations per step cannot be met by "
                       f"depth {depth} with beam {beam} (needs at least {needed})")


def map_rays(voxel_map, camera: CameraSpec, pose, stride: int) -> Rays:
    """The measurement the map predicts at ``pose``: the camera's strided pixel rays, each ending at
    its first occupied voxel (a surface) or without return within the sensor's range."""
    pose = np.asarray(pose, dtype=np.float64)
    grid = voxel_map.grid
    directions = camera.pixel_directions(stride).reshape(-1, 3) @ camera_rotation(*pose[3:6]).T
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    spacing = 0.5 * grid.resolution
    distances = np.arange(spacing, float(voxel_map.sensor_model.max_range) + spacing, spacing)
    points = pose[:3] + directions[:, None, :] * distances[None, :, None]
    index = grid.voxel_index(points)
    inside = np.all((index >= 0) & (index < grid.shape_array), axis=-1)
    states = voxel_map.states()
    clipped = np.clip(index, 0, grid.shape_array - 1)
    blocked = inside & (states[clipped[..., 0], clipped[..., 1], clipped[..., 2]] == OCCUPIED)
    stops = ~inside | blocked
    first = np.argmax(stops, axis=1)
    stopped = stops[np.arange(len(first)), first]
    surface = stopped & blocked[np.arange(len(first)), first]
    return Rays(pose[:3], directions, np.where(surface, distances[first], 0.0), ~surface)


class LookaheadSelector(GreedySelector):
    """Greedy choice refined by a ``depth``-step beam search (``context`` gives map, simulation, settings)."""

    def __init__(self, score, lazy=True, rescore_batch=1, tie_break=None, score_floor=None, motion=None,
                 context: PlannerContext | None = None):
        super().__init__(score, lazy=lazy, rescore_batch=rescore_batch, tie_break=tie_break,
                         score_floor=score_floor, motion=motion)
        context = context or PlannerContext()
        check_lookahead(context.depth, context.beam, context.budget)
        if context.depth > 1 and None in (context.map_source, context.simulate, context.collides):
            raise L2SError("planner lookahead: needs the map, a measurement simulator and the free-space test")
        self.context = context
        self.budget_steps: list[int] = []
        self._spent = 0

    def select(self, candidates: CandidateSet, step: int, origin=None) -> int:
        plateaus, fallbacks = len(self.stats.plateau_steps), len(self.motion.fallback_steps)
        unreachable = len(self.stats.unreachable_steps)
        greedy = super().select(candidates, step, origin)
        special = (len(self.stats.plateau_steps) > plateaus or len(self.motion.fallback_steps) > fallbacks
                   or len(self.stats.unreachable_steps) > unreachable)
        if self.context.depth == 1 or special or origin is None:
            return greedy
        pool = self.motion.allowed(candidates, candidates.active())
        beams, _ = self.ranked(candidates, pool, step, self.context.beam)
        self._spent = 0
        values = []
        for entry in beams:
            if self._spent >= self.context.budget:
                self.budget_steps.append(int(step))
                break
            head = self._value(candidates, self.motion, entry)
            values.append(head + self._future(candidates, self.motion, entry, step, self.context.depth - 1))
        return int(beams[int(np.argmax(values))]) if values else greedy

    def _value(self, candidates: CandidateSet, motion, entry: int) -> float:
        return float(weighted([candidates.score[entry]], [motion.weight(candidates, entry)])[0])

    def _future(self, candidates: CandidateSet, motion, entry: int, step: int, levels: int) -> float:
        """The best weighted score sum of ``levels`` more steps after visiting ``entry`` (simulated)."""
        pose = candidates.poses([entry])[0]
        voxel_map = self.context.map_source()
        with voxel_map.trial(self.context.simulate(pose)):
            branch = candidates.copy()
            branch.visit(entry)
            branch.expand(entry, self.context.collides)
            active = branch.active()
            if len(active) == 0:
                return 0.0
            follow = self._branch_selector(motion)
            follow.motion.begin(pose)
            pool = follow.motion.allowed(branch, active)
            leaders, _ = follow.ranked(branch, pool, step + 1, self.context.beam if levels > 1 else 1)
            self._spent += follow.stats.scored
            if len(leaders) == 0:
                return 0.0
            best = -np.inf
            for leader in leaders:
                value = self._value(branch, follow.motion, leader)
                if levels > 1 and self._spent < self.context.budget:
                    value += self._future(branch, follow.motion, leader, step + 1, levels - 1)
                best = max(best, value)
            return float(best)

    def _branch_selector(self, motion) -> GreedySelector:
        branch_motion = copy.copy(motion)
        branch_motion.fallback_steps = []
        return GreedySelector(self._score, lazy=self.lazy, rescore_batch=self.rescore_batch,
                              score_floor=self.score_floor, motion=branch_motion)
