"""``Trace``: a finished episode's poses, ObsSurf curve and timings, and its JSON form."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from l2s_mj.errors import L2SError

TRACE_VERSION = 3


@dataclass
class Trace:
    """A finished episode: per step t = 0..T the pose, ObsSurf(M_t), candidate count, phase times,
    and the move that reached the pose (free-path length, NaN where no free path was known, and yaw
    turn; 0 at t = 0). ``path_collision_steps``: moves between two collision-free poses whose path
    touched a collision hull (a move from or to a pose in collision is that pose's collision, in
    ``collision_steps``). Version 3 added the moves; a
    version 2 trace reads with NaN lengths."""

    scene: str
    scene_fingerprint: str
    utility: str
    seed: int
    start_index: int
    noise: str
    config: dict
    poses: np.ndarray
    obs_surf: np.ndarray
    candidate_counts: np.ndarray
    phase_times: dict
    collision_steps: list
    lazy: dict
    surface_voxels: int
    travel_m: np.ndarray | None = None
    turn_deg: np.ndarray | None = None
    path_collision_steps: list = field(default_factory=list)
    wall_seconds: float = 0.0
    wrongly_occupied: dict | None = None  # map voxels occupied where the ground truth is free (World.wrongly_occupied)
    inference_dtype: str | None = None  # the precision the utility scored in (the learned one's; None: not a network)

    def __post_init__(self):
        steps = len(self.poses)
        self.travel_m = np.full(steps, np.nan) if self.travel_m is None else np.asarray(self.travel_m, np.float64)
        self.turn_deg = np.full(steps, np.nan) if self.turn_deg is None else np.asarray(self.turn_deg, np.float64)

    @property
    def path_length_m(self) -> float:
        """Total free-path length flown (NaN if any move had no known free path)."""
        return float(np.sum(self.travel_m))

    @property
    def efficiency(self) -> float:
        """sum_t ObsSurf(M_t), the paper's (unnormalised) exploration efficiency."""
        return float(np.sum(self.obs_surf))

    @property
    def coverage(self) -> np.ndarray:
        """C_t = ObsSurf(M_t) / |Surf|, the fraction of the ground-truth surface observed (0-1)."""
        return np.asarray(self.obs_surf, dtype=np.float64) / max(int(self.surface_voxels), 1)

    @property
    def plateau_steps(self) -> list:
        """Steps on which every active candidate had the same score (the planner's tie-break chose)."""
        return list(self.lazy.get("plateau_steps", []))

    @property
    def collisions(self) -> int:
        return len(self.collision_steps)

    @property
    def lazy_savings(self) -> int:
        return int(self.lazy.get("saved", 0))

    def to_json(self) -> str:
        return json.dumps({
            "version": TRACE_VERSION,
            "scene": self.scene,
            "scene_fingerprint": self.scene_fingerprint,
            "utility": self.utility,
            "seed": self.seed,
            "start_index": self.start_index,
            "noise": self.noise,
            "config": self.config,
            "steps": len(self.poses) - 1,
            "poses": np.asarray(self.poses).tolist(),
            "obs_surf": np.asarray(self.obs_surf).tolist(),
            "efficiency": self.efficiency,
            "candidate_counts": np.asarray(self.candidate_counts).tolist(),
            "phase_times": {k: list(map(float, v)) for k, v in self.phase_times.items()},
            "collisions": self.collisions,
            "collision_steps": list(self.collision_steps),
            "lazy": self.lazy,
            "surface_voxels": int(self.surface_voxels),
            "travel_m": [None if np.isnan(v) else float(v) for v in self.travel_m],
            "turn_deg": [None if np.isnan(v) else float(v) for v in self.turn_deg],
            "path_collision_steps": list(self.path_collision_steps),
            "wall_seconds": self.wall_seconds,
            "wrongly_occupied": self.wrongly_occupied,
            "inference_dtype": self.inference_dtype,
        }, indent=1)

    @classmethod
    def from_json(cls, text: str, source: str = "trace") -> "Trace":
        try:
            data = json.loads(text)
            poses = np.asarray(data["poses"], dtype=np.float64)
            obs_surf = np.asarray(data["obs_surf"], dtype=np.float64)
            trace = cls(
                scene=str(data["scene"]), scene_fingerprint=str(data["scene_fingerprint"]),
                utility=str(data["utility"]), seed=int(data["seed"]),
                start_index=int(data["start_index"]), noise=str(data["noise"]),
                config=dict(data["config"]), poses=poses, obs_surf=obs_surf,
                candidate_counts=np.asarray(data["candidate_counts"], dtype=np.int64),
                phase_times={k: list(v) for k, v in data["phase_times"].items()},
                collision_steps=list(data["collision_steps"]), lazy=dict(data["lazy"]),
                surface_voxels=int(data["surface_voxels"]), wall_seconds=float(data.get("wall_seconds", 0.0)),
                wrongly_occupied=data.get("wrongly_occupied"), inference_dtype=data.get("inference_dtype"),
                travel_m=_optional_floats(data.get("travel_m")), turn_deg=_optional_floats(data.get("turn_deg")),
                path_collision_steps=list(data.get("path_collision_steps", [])),
            )
            steps = int(data["steps"])
        except (ValueError, KeyError, TypeError, AttributeError) as error:
            raise L2SError(f"{source}: truncated or not an l2s trace ({type(error).__name__}: {error})") from None
        if poses.ndim != 2 or poses.shape != (steps + 1, 6) or obs_surf.shape != (steps + 1,) \
                or trace.travel_m.shape != (steps + 1,) or trace.turn_deg.shape != (steps + 1,):
            raise L2SError(f"{source}: truncated trace (expected {steps + 1} poses and ObsSurf values)")
        return trace

    @classmethod
    def load(cls, path) -> "Trace":
        try:
            text = Path(path).read_text()
        except OSError as error:
            raise L2SError(f"trace {path}: cannot read ({error.strerror})") from None
        return cls.from_json(text, source=f"trace {path}")


def _optional_floats(values) -> np.ndarray | None:
    """A JSON list with nulls for NaN (None when the trace predates the field)."""
    return None if values is None else np.array([np.nan if v is None else v for v in values], dtype=np.float64)
