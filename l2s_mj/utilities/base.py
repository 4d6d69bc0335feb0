"""The utility interface and the shared set-up of the ray-cast utilities."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec
from l2s_mj.utilities.raycast import (
    FREE_BELOW,
    OCCUPIED_ABOVE,
    CandidateRays,
    KernelArgs,
    MapArrays,
    candidate_rays,
    check_poses,
    default_stride,
    kernel_args,
    map_arrays,
    max_steps,
)
from l2s_mj.utilities.registry import utility_name


def _number(utility: str, key: str, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise L2SError(f"utility {utility}: {key} must be a number, got {value!r}") from None


class Utility(ABC):
    """Scores candidate poses against the current map: ``score(map, poses [K, 6]) -> float64 [K]``."""

    rescore_batch = 1  # poses the lazy planner re-scores at a time (more where a batch costs about one)
    score_floor: float | None = None  # a score the utility never goes below (None: not known)
    uses_ground_truth = False  # scores from ground-truth measurements (a lookahead simulates them so too)

    @property
    def name(self) -> str:
        """The utility's registry key (``UTILITIES``); a class outside the registry: its class path."""
        return utility_name(type(self))

    def score(self, voxel_map, poses) -> np.ndarray:
        poses = check_poses(poses)
        if len(poses) == 0:
            return np.zeros(0, dtype=np.float64)
        scores = np.asarray(self._score(voxel_map, poses), dtype=np.float64).reshape(-1)
        if len(scores) != len(poses):
            raise L2SError(f"utility {self.name}: returned {len(scores)} scores for {len(poses)} poses")
        return scores

    @abstractmethod
    def _score(self, voxel_map, poses: np.ndarray) -> np.ndarray:
        """Scores of the validated, non-empty poses [K, 6]."""


class RayUtility(Utility):
    """A utility reduced over the shared map ray caster (see ``raycast``).

    camera_spec: the candidate camera (default: the paper's 640 x 480, 90 deg). stride: pixel
    stride of the ray grid (default: about 80 rays across, 8 at 640 x 480). max_range: ray
    length in m (default: the map's sensor model). free_below / occupied_above: the IG-metric
    voxel thresholds (REFERENCE.md: 0.2 / 0.8).
    """

    def __init__(self, camera_spec: CameraSpec | None = None, stride: int | None = None, max_range: float | None = None,
                 free_below: float = FREE_BELOW, occupied_above: float = OCCUPIED_ABOVE):
        self.camera_spec = camera_spec if camera_spec is not None else CameraSpec()
        if not isinstance(self.camera_spec, CameraSpec):
            raise L2SError(f"utility {self.name}: camera_spec must be a CameraSpec, got {type(camera_spec).__name__}")
        self.stride = default_stride(self.camera_spec) if stride is None else _number(self.name, "stride", stride)
        if self.stride < 1 or self.stride != int(self.stride):
            raise L2SError(f"utility {self.name}: stride must be an integer >= 1, got {stride}")
        self.stride = int(self.stride)
        self.max_range = None if max_range is None else _number(self.name, "max_range", max_range)
        if self.max_range is not None and not (np.isfinite(self.max_range) and self.max_range > 0):
            raise L2SError(f"utility {self.name}: max_range must be a positive number of metres, got {max_range}")
        self.free_below = _number(self.name, "free_below", free_below)
        self.occupied_above = _number(self.name, "occupied_above", occupied_above)
        if not 0.0 < self.free_below <= 0.5 <= self.occupied_above < 1.0:
            raise L2SError(
                f"utility {self.name}: thresholds need 0 < free_below <= 0.5 <= occupied_above < 1, "
                f"got {free_below}, {occupied_above}"
            )

    def _score(self, voxel_map, poses: np.ndarray) -> np.ndarray:
        arrays = map_arrays(voxel_map)
        max_range = arrays.max_range if self.max_range is None else self.max_range
        rays = candidate_rays(poses, self.camera_spec, self.stride)
        return self._reduce(voxel_map, arrays, rays, max_range)

    def _kernel_inputs(self, arrays: MapArrays, rays: CandidateRays, max_range: float) -> tuple[KernelArgs, int]:
        """The named ``KernelArgs`` and the scratch length for a utility kernel."""
        args = kernel_args(arrays, rays, max_range, self.free_below, self.occupied_above)
        return args, max_steps(arrays, max_range)

    @abstractmethod
    def _reduce(self, voxel_map, arrays: MapArrays, rays: CandidateRays, max_range: float) -> np.ndarray:
        """Per-pose scores from the candidate rays."""
