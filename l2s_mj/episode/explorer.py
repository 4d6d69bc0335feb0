"""``Explorer``, an episode as a stepper, and ``run_episode``, the greedy driver of one."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from l2s_mj.episode.config import EpisodeConfig
from l2s_mj.episode.trace import Trace
from l2s_mj.episode.world import World
from l2s_mj.episode_log import RunRecorder, record_run
from l2s_mj.errors import L2SError
from l2s_mj.planning import (
    CandidateSet,
    PathFinder,
    PlannerContext,
    PoseLattice,
    Travel,
    make_motion,
    make_planner,
    map_rays,
)
from l2s_mj.starts import scene_fingerprint, start_pose
from l2s_mj.utilities import make_utility
from l2s_mj.utilities.plugins import utility_class

PHASES = ("render", "integrate", "score", "select")
TIE_BREAK_UTILITY = "unobserved_voxel"


@dataclass
class StepState:
    """What an observer sees after step ``t``'s measurement was integrated (``map`` is read-only)."""

    t: int
    map: Any
    pose: np.ndarray
    neighbours: np.ndarray
    obs_surf: float
    scene: Any
    episode_seed: int
    start_index: int
    context: dict
    frame: Any = None
    candidates: np.ndarray | None = None
    scores: np.ndarray | None = None
    chosen: int = 0
    collided: bool = False
    stereo_pair: tuple | None = None
    path: np.ndarray | None = None  # the free path [P, 3] that reached ``pose`` (empty: none known)


class Observer(Protocol):
    def on_step(self, state: StepState) -> None: ...


class Explorer:
    """An episode as a stepper: ``reset()``, then ``step(index)`` for t = 0..steps.

    ``candidates()`` lists the current candidate poses; ``step(i)`` moves to the i-th, measures,
    integrates and grows the candidate set; ``select()`` is the greedy (lazy unless configured
    otherwise) choice of the utility. ``run_episode`` and the dm_control task drive this object.
    """

    def __init__(self, config: EpisodeConfig, model=None, observer: Observer | None = None):
        utility_class(config.utility)
        self.config = config
        self.world = World(config, model=model)
        try:
            self.scene = self.world.scene
            self.lattice = PoseLattice()
            self.start_pose = start_pose(self.scene, config.starts, config.start_index, config.seed,
                                         config.collision_box_m)
            self.context = self._utility_context()
            self.utility = make_utility(config.utility, **self.context)
            self.tie_break = make_utility(TIE_BREAK_UTILITY, **self.context)
        except BaseException:
            self.world.close()
            raise
        self.observer = observer
        self.recorder = None
        self.t = 0

    def _utility_context(self) -> dict:
        return {
            "camera_spec": self.config.camera,
            "surface_flat": self.world.surface_flat,
            "ray_source": self.world.ground_truth_rays,
            "stride": self.config.utility_stride,
            "device": self.config.device,
            "inference_dtype": self.config.inference_dtype,
            "seed": self.config.seed,
        } | ({"checkpoint": self.config.checkpoint} if self.config.checkpoint else {})

    @property
    def map(self):
        return self.world.map

    @property
    def done(self) -> bool:
        return self.t > self.config.steps

    def reset(self) -> None:
        """A fresh map with the (6 m)^3 box around the start cleared, and the start as only candidate."""
        self.world.reset_map(self.start_pose)
        self.candidate_set = CandidateSet(self.lattice, self.scene.bounds_min, self.scene.bounds_max,
                                          self.config.max_visits)
        self.candidate_set.add(self.lattice.keys(self.start_pose))
        self.paths = PathFinder(lambda: self.world.map, box_m=self.config.collision_box_m)
        motion = make_motion(self.config.motion, self.paths, self.config.travel_lambda)
        context = PlannerContext(map_source=lambda: self.world.map, simulate=self._simulate,
                                 collides=self.world.map_collides, depth=self.config.lookahead_depth,
                                 beam=self.config.lookahead_beam, budget=self.config.lookahead_budget)
        self.selector = make_planner(self.config.planner, self._score, lazy=self.config.lazy,
                                     rescore_batch=self.utility.rescore_batch, tie_break=self._tie_break_score,
                                     score_floor=self.utility.score_floor, motion=motion, context=context)
        self.t = 0
        self.poses: list[np.ndarray] = []
        self.obs_surf: list[float] = []
        self.candidate_counts: list[int] = []
        self.phase_times = {phase: [] for phase in PHASES}
        self.collision_steps: list[int] = []
        self.travel_m: list[float] = []
        self.turn_deg: list[float] = []
        self.path_collision_steps: list[int] = []
        self._pending = {"score": 0.0, "select": 0.0}
        self.wall_start = time.perf_counter()

    def _score(self, poses: np.ndarray) -> np.ndarray:
        return self.utility.score(self.world.map, poses)

    def _tie_break_score(self, poses: np.ndarray) -> np.ndarray:
        return self.tie_break.score(self.world.map, poses)

    def _simulate(self, pose) -> object:
        """The measurement a lookahead expects at ``pose``: ground truth for a utility scored on it
        (the oracle), else rays cast into the current map (``planning.map_rays``)."""
        if self.utility.uses_ground_truth:
            return self.world.ground_truth_rays(pose)
        return map_rays(self.world.map, self.config.camera, pose, self.config.utility_stride)

    def _travel(self, entry: int, pose: np.ndarray) -> Travel:
        """The move from the last pose to ``pose`` through free space of the current map (reusing the
        path the planner searched for this choice)."""
        if not self.poses:
            return Travel(np.asarray(pose[:3], dtype=np.float64)[None, :], 0.0, 0.0)
        motion = self.selector.motion
        if motion.origin is not None and np.array_equal(motion.origin, self.poses[-1]):
            return motion.travel(self.candidate_set, entry)
        return self.paths.travel(self.poses[-1], pose)

    def candidates(self) -> np.ndarray:
        """Poses [K, 6] of the current candidates (insertion order; ``step`` takes an index into it)."""
        return self.candidate_set.poses(self.candidate_set.active())

    def candidate_scores(self) -> np.ndarray:
        """Cached utility scores of ``candidates()`` (NaN where never scored)."""
        active = self.candidate_set.active()
        scores = self.candidate_set.score[active].copy()
        scores[self.candidate_set.scored_at[active] < 0] = np.nan
        return scores

    def select(self) -> int:
        """Greedy choice among ``candidates()`` (an index into it)."""
        self._check_running()
        start = time.perf_counter()
        scored_before = self.selector.stats.score_seconds
        entry = self.selector.select(self.candidate_set, self.t, origin=self.poses[-1] if self.poses else None)
        scoring = self.selector.stats.score_seconds - scored_before
        self._pending["score"] += scoring
        self._pending["select"] += time.perf_counter() - start - scoring
        return int(np.searchsorted(self.candidate_set.active(), entry))

    def _check_running(self) -> None:
        if self.t > self.config.steps:
            raise L2SError(f"episode: already finished its {self.config.steps} steps")

    def step(self, index: int) -> StepState:
        """Move to candidate ``index``, measure, integrate, record; returns the step's state."""
        self._check_running()
        active = self.candidate_set.active()
        if not 0 <= int(index) < len(active):
            raise L2SError(f"episode step {self.t}: candidate index {index} out of range (0..{len(active) - 1})")
        if self.recorder is not None:
            self.recorder.before_step(self)
        candidate_poses = self.candidate_set.poses(active)
        scores = self.candidate_scores()
        entry = int(active[int(index)])
        pose = self.candidate_set.poses([entry])[0]
        self.world.set_step(self.t)
        collided = self.world.rig.contacts(pose) > 0
        travel_start = time.perf_counter()
        travel = self._travel(entry, pose)
        between_free_poses = not collided and (self.t - 1) not in self.collision_steps
        if travel.reachable and len(travel.points) > 1 and between_free_poses \
                and self.world.path_collides(travel.points, float(pose[3])):
            self.path_collision_steps.append(self.t)
        self._pending["select"] += time.perf_counter() - travel_start
        self.travel_m.append(travel.length_m if travel.reachable else float("nan"))
        self.turn_deg.append(travel.turn_deg)
        frame, rays, render_s = self.world.measure(pose, self.t)
        integrate_s = self.world.integrate(rays)
        self.candidate_set.visit(entry)
        neighbour_keys = self.candidate_set.expand(entry, self.world.map_collides)
        obs_surf = self.world.obs_surf()
        self.poses.append(pose)
        self.obs_surf.append(obs_surf)
        self.candidate_counts.append(len(active))
        for phase, seconds in (("render", render_s), ("integrate", integrate_s),
                               ("score", self._pending["score"]), ("select", self._pending["select"])):
            self.phase_times[phase].append(seconds)
        self._pending = {"score": 0.0, "select": 0.0}
        if collided:
            self.collision_steps.append(self.t)
        state = StepState(
            t=self.t, map=self.world.map, pose=pose, neighbours=self.lattice.poses(neighbour_keys)
            if len(neighbour_keys) else np.zeros((0, 6)), obs_surf=obs_surf, scene=self.scene,
            episode_seed=self.config.seed, start_index=self.config.start_index, context=self.context,
            frame=frame, candidates=candidate_poses, scores=scores, chosen=int(index), collided=collided,
            stereo_pair=self.world.stereo_pair, path=travel.points)
        if self.observer is not None:
            self.observer.on_step(state)
        if self.recorder is not None:
            self.recorder.log_step(state)
        self.t += 1
        return state

    def trace(self) -> Trace:
        return Trace(
            scene=self.scene.name, scene_fingerprint=scene_fingerprint(self.scene),
            utility=self.config.utility, seed=self.config.seed, start_index=self.config.start_index,
            noise=self.config.noise, config=self.config.to_dict(),
            poses=np.asarray(self.poses).reshape(-1, 6), obs_surf=np.asarray(self.obs_surf),
            candidate_counts=np.asarray(self.candidate_counts, dtype=np.int64),
            phase_times={k: list(v) for k, v in self.phase_times.items()},
            collision_steps=list(self.collision_steps), lazy=self._planner_stats(),
            travel_m=np.asarray(self.travel_m, dtype=np.float64), turn_deg=np.asarray(self.turn_deg, dtype=np.float64),
            path_collision_steps=list(self.path_collision_steps),
            surface_voxels=len(self.world.surface_flat), wall_seconds=time.perf_counter() - self.wall_start,
            wrongly_occupied=self.world.wrongly_occupied(),
            inference_dtype=getattr(self.utility, "inference_dtype", None),
        )

    def _planner_stats(self) -> dict:
        """The selector's counts, with the motion mode's fallback steps and a lookahead's budget steps."""
        stats = self.selector.stats.as_dict()
        stats["fallback_steps"] = list(self.selector.motion.fallback_steps)
        stats["budget_steps"] = list(getattr(self.selector, "budget_steps", []))
        return stats

    def close(self) -> None:
        """Release the renderer, and the references back to this explorer (the selector holds
        ``self._score``, the path finder a closure over the map), so the map is freed at once
        rather than at the next full garbage collection (a 290 m city's map is about 2 GB), and
        the next episode's map reuses its arrays."""
        if self.recorder is not None:
            self.recorder.abort()
            self.recorder = None
        self.selector = None
        self.paths = None
        self.world.close()


def run_episode(config: EpisodeConfig, observer: Observer | None = None, progress: bool = False,
                recording=None, recording_prefix: str = "", recording_colour=None) -> Trace:
    """Greedy exploration for t = 0..steps; writes ``config.rerun_path`` when set, else logs into
    ``recording`` (an ``episode_log.Recording`` shared by several runs) under ``recording_prefix``,
    its time series drawn in ``recording_colour``."""
    explorer = Explorer(config, observer=observer)
    try:
        explorer.reset()
        if config.rerun_path:
            explorer.recorder = record_run(config.rerun_path, explorer, every=config.rerun_every,
                                           mesh=config.rerun_mesh, log_oracle=config.rerun_oracle)
        elif recording is not None:
            explorer.recorder = RunRecorder(recording, explorer, prefix=recording_prefix, mesh=config.rerun_mesh,
                                            series_colour=recording_colour)
        bar = None
        if progress:
            bar = tqdm(total=config.steps + 1, desc=f"{config.utility} on {explorer.scene.name}", unit="step")
        while not explorer.done:
            state = explorer.step(explorer.select())
            if bar is not None:
                bar.update(1)
                bar.set_postfix(obs_surf=f"{state.obs_surf:.1f}", candidates=len(state.candidates))
        if bar is not None:
            bar.close()
        trace = explorer.trace()
        if explorer.recorder is not None:
            explorer.recorder.close()
            explorer.recorder = None
        return trace
    finally:
        explorer.close()
