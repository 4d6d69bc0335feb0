"""The learned scorer's multi-scale input x(M, p) (the paper's section 4.3.1).

For each pose and scale l, a grid of 16 (forward) x 16 (left) x 8 (up) sample points with spacing
2^l r is centred at the camera (optionally pushed forward along the viewing axis by a fraction
of the grid's extent, the authors' code uses 3/8), rotated with the pose's yaw, pitch and roll,
and sampled by trilinear interpolation of coarse level l (cell centres at
``origin + (i + 0.5) 2^l r``). The grid frame is the camera's FLU frame: x forward (camera +z),
y left (camera -x), z up (camera -y); with pitch = roll = 0 this is the world frame turned by the
yaw. Output ``[K, 2 L, D, H, W]`` float32 with D = 8 along up, H = 16 along left and W = 16
along forward; element [k, c, d, h, w] samples
``position + F (w - 7.5) s + L (h - 7.5) s + U (d - 3.5) s`` (plus the forward shift);
channels (occupancy l1, uncertainty l1, occupancy l2, ...). Interpolation corners outside the
grid read ``outside_occupancy`` / ``outside_uncertainty`` (known free by default); voxels never
observed read occupancy 0.5 and uncertainty 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.mapping import kernels
from l2s_mj.mapping.voxel_map import VoxelMap


@dataclass(frozen=True)
class MultiScaleConfig:
    """Scales, grid size (forward, left, up), forward shift fraction and the outside values."""

    levels: tuple[int, ...] = (1, 2, 3)
    size: tuple[int, int, int] = (16, 16, 8)
    forward_shift: float = 0.0
    outside_occupancy: float = 0.12
    outside_uncertainty: float = 0.0

    def __post_init__(self):
        if len(self.levels) == 0 or any(int(level) < 1 for level in self.levels):
            raise L2SError(f"multiscale: levels must be positive integers, got {self.levels}")
        if len(self.size) != 3 or any(int(n) < 1 for n in self.size):
            raise L2SError(f"multiscale: size must be 3 positive integers, got {self.size}")
        if not np.isfinite(self.forward_shift):
            raise L2SError(f"multiscale: forward_shift must be finite, got {self.forward_shift}")
        for name in ("outside_occupancy", "outside_uncertainty"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise L2SError(f"multiscale: {name} must be in [0, 1], got {getattr(self, name)}")

    @property
    def channels(self) -> int:
        return 2 * len(self.levels)

    @property
    def input_shape(self) -> tuple[int, int, int, int]:
        """One pose's input (channels, up, left, forward): the network's (C, D, H, W)."""
        forward, left, up = (int(n) for n in self.size)
        return (self.channels, up, left, forward)


def grid_axes(poses: np.ndarray) -> np.ndarray:
    """[K, 3, 3] world-from-grid rotations: columns forward, left, up (``camera_rotation``, batched)."""
    yaw, pitch, roll = np.radians(poses[:, 3:6]).T
    forward = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], axis=1)
    right0 = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], axis=1)
    down0 = np.cross(forward, right0)
    right = np.cos(roll)[:, None] * right0 + np.sin(roll)[:, None] * down0
    down = np.cross(forward, right)
    return np.stack([forward, -right, -down], axis=2)


def sample_offsets(config: MultiScaleConfig, cell: float) -> np.ndarray:
    """[D * H * W, 3] grid-frame offsets (forward, left, up) in output order (d, h, w)."""
    nw, nh, nd = config.size
    d, h, w = np.meshgrid(np.arange(nd), np.arange(nh), np.arange(nw), indexing="ij")
    offsets = np.stack([(w - (nw - 1) / 2.0) * cell, (h - (nh - 1) / 2.0) * cell,
                        (d - (nd - 1) / 2.0) * cell], axis=-1).reshape(-1, 3)
    offsets[:, 0] += config.forward_shift * nw * cell
    return offsets


def _check_poses(voxel_map: VoxelMap, poses) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim == 1:
        poses = poses.reshape(1, -1)
    if poses.ndim != 2 or poses.shape[1] not in (3, 4, 6):
        raise L2SError(f"multiscale: poses must have shape [K, 6] (x, y, z, yaw, pitch, roll), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise L2SError("multiscale: poses must be finite")
    poses = np.concatenate([poses, np.zeros((len(poses), 6 - poses.shape[1]))], axis=1)
    outside = ~voxel_map.grid.contains(poses[:, :3])
    if np.any(outside):
        raise L2SError(f"multiscale: pose {poses[np.argmax(outside), :3].round(3).tolist()} lies outside the map grid")
    return poses


def multiscale_input(voxel_map: VoxelMap, poses, config: MultiScaleConfig | None = None):
    """x(M, p) for K poses [K, 6] -> torch.float32 [K, 2 L, D, H, W] (layout in the module doc)."""
    import torch  # torch loads in ~0.6 s: only where a network runs

    config = config or MultiScaleConfig()
    if max(config.levels) > voxel_map.n_levels:
        raise L2SError(f"multiscale: level {max(config.levels)} exceeds the map's {voxel_map.n_levels} levels")
    poses = _check_poses(voxel_map, poses)
    axes = np.ascontiguousarray(grid_axes(poses))
    centers = np.ascontiguousarray(poses[:, :3])
    nw, nh, nd = config.size
    out = np.empty((len(poses), config.channels, nd * nh * nw), np.float32)
    for index, level in enumerate(config.levels):
        occ, unc = voxel_map.level(level)
        cell = voxel_map.grid.resolution * (1 << level)
        kernels.sample_level(occ, unc, voxel_map.grid.origin_array, cell, centers, axes,
                             sample_offsets(config, cell), float(config.outside_occupancy),
                             float(config.outside_uncertainty), out, 2 * index)
    return torch.from_numpy(out.reshape(len(poses), config.channels, nd, nh, nw))
