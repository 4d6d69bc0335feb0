"""``unknown_ahead``: how much unknown space a candidate camera would look into.

For each candidate pose, a coarse fan of the camera's pixel rays (8 rays across the image) is
sampled every half voxel out to ``max_range`` metres; a ray stops at its first occupied voxel,
and the score is the number of samples that fall in unknown voxels, times the sample spacing:
metres of unknown space along the rays. Pure numpy, no kernels: a readable template, not a fast
utility.
"""

from __future__ import annotations

import numpy as np

from l2s_mj.geometry import CameraSpec, camera_rotations
from l2s_mj.mapping import OCCUPIED, UNKNOWN
from l2s_mj.utilities import Utility

DEFAULT_RANGE_M = 12.0
RAYS_ACROSS = 8


class UnknownAheadUtility(Utility):
    """Metres of unknown space along a fan of the candidate camera's rays, up to the first obstacle."""

    name = "unknown_ahead"
    rescore_batch = 8  # a batch costs about as much as one pose, so let the lazy planner re-score 8 at once

    def __init__(self, camera_spec: CameraSpec | None = None, max_range: float = DEFAULT_RANGE_M):
        self.camera_spec = camera_spec if camera_spec is not None else CameraSpec()
        self.max_range = float(max_range)
        self.stride = max(1, self.camera_spec.width // RAYS_ACROSS)

    def _score(self, voxel_map, poses: np.ndarray) -> np.ndarray:
        grid = voxel_map.grid
        spacing = 0.5 * grid.resolution
        directions = self.camera_spec.pixel_directions(self.stride).reshape(-1, 3)
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)  # camera frame RDF, unit length
        rotations = camera_rotations(poses[:, 3], poses[:, 4], poses[:, 5])  # world-from-camera [K, 3, 3]
        world_directions = np.einsum("kij,rj->kri", rotations, directions)  # [K, R, 3]
        distances = np.arange(1, int(self.max_range / spacing) + 1) * spacing  # [S]
        points = poses[:, None, None, :3] + world_directions[:, :, None, :] * distances[None, None, :, None]
        index = grid.voxel_index(points)  # [K, R, S, 3]
        inside = np.all((index >= 0) & (index < grid.shape_array), axis=-1)
        states = np.full(inside.shape, OCCUPIED, dtype=np.int8)  # outside the grid stops a ray
        states[inside] = voxel_map.states()[tuple(index[inside].T)]
        before_obstacle = np.cumsum(states == OCCUPIED, axis=-1) == 0
        unknown = (states == UNKNOWN) & before_obstacle
        return unknown.sum(axis=(1, 2)) * spacing
