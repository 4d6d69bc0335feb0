"""The voxel grid: world origin of voxel (0, 0, 0)'s min corner, shape (nx, ny, nz), resolution.

Voxel (i, j, k) covers the half-open box ``origin + [i, i+1) x [j, j+1) x [k, k+1) * resolution``,
so every point belongs to exactly one voxel. Arrays over the grid are C-ordered [nx, ny, nz];
the flat index of (i, j, k) is ``(i * ny + j) * nz + k``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from l2s_mj.errors import L2SError


@dataclass(frozen=True)
class Grid:
    """Uniform voxel grid geometry."""

    origin: tuple[float, float, float]
    shape: tuple[int, int, int]
    resolution: float

    def __post_init__(self):
        origin = np.asarray(self.origin, dtype=np.float64).reshape(-1)
        shape = np.asarray(self.shape).reshape(-1)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise L2SError(f"grid: origin must be 3 finite numbers, got {self.origin}")
        if shape.shape != (3,) or not np.all(shape == np.round(shape)) or np.any(shape < 1):
            raise L2SError(f"grid: shape must be 3 positive integers, got {self.shape}")
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise L2SError(f"grid: resolution must be a positive number, got {self.resolution}")
        object.__setattr__(self, "origin", tuple(float(v) for v in origin))
        object.__setattr__(self, "shape", tuple(int(v) for v in shape))
        object.__setattr__(self, "resolution", float(self.resolution))

    def box_ranges(self, centers: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
        """Inclusive voxel index ranges [K, 3] (lo, hi) of the voxels overlapping the open cubes of
        edge ``size`` centred at ``centers`` [K, 3] (indices may fall outside the grid)."""
        half = 0.5 * size
        lo = np.floor((centers - half - self.origin_array) / self.resolution).astype(np.int64)
        hi = np.ceil((centers + half - self.origin_array) / self.resolution).astype(np.int64) - 1
        return lo, hi

    @classmethod
    def from_bounds(cls, bounds_min, bounds_max, resolution: float) -> "Grid":
        """Smallest grid with voxel faces on multiples of ``resolution`` covering the bounds (a scene's map
        takes the scene's grid and voxel size, ``Scene.voxel_size``, built at ``scenes.build.VOXEL_SIZE``)."""
        lo = np.asarray(bounds_min, dtype=np.float64).reshape(3)
        hi = np.asarray(bounds_max, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            raise L2SError(f"grid: bounds must be finite with max > min, got {lo} .. {hi}")
        start = np.floor(lo / resolution + 1e-9)
        stop = np.ceil(hi / resolution - 1e-9)
        return cls(tuple(start * resolution), tuple((stop - start).astype(int)), resolution)

    @classmethod
    def from_scene(cls, scene) -> "Grid":
        """The grid of an ``l2s_mj.scenes.Scene`` (grid_origin, grid_shape, voxel_size)."""
        return cls(tuple(scene.grid_origin), tuple(scene.grid_shape), float(scene.voxel_size))

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def origin_array(self) -> np.ndarray:
        return np.array(self.origin, dtype=np.float64)

    @property
    def shape_array(self) -> np.ndarray:
        return np.array(self.shape, dtype=np.int64)

    @property
    def bounds_max(self) -> np.ndarray:
        return self.origin_array + self.resolution * np.array(self.shape, dtype=np.float64)

    def voxel_index(self, points) -> np.ndarray:
        """Integer voxel coordinates [..., 3] of world points (may lie outside the grid)."""
        points = np.asarray(points, dtype=np.float64)
        return np.floor((points - self.origin_array) / self.resolution).astype(np.int64)

    def contains(self, points) -> np.ndarray:
        """Whether each world point [..., 3] lies inside the grid."""
        index = self.voxel_index(points)
        return np.all((index >= 0) & (index < self.shape_array), axis=-1)

    def flat_index(self, ijk) -> np.ndarray:
        """Flat indices of integer voxel coordinates [..., 3] (must lie inside the grid)."""
        ijk = np.asarray(ijk, dtype=np.int64)
        return np.ravel_multi_index(np.moveaxis(ijk, -1, 0), self.shape)

    def unravel(self, flat) -> np.ndarray:
        """Integer voxel coordinates [..., 3] of flat indices."""
        return np.stack(np.unravel_index(np.asarray(flat, dtype=np.int64), self.shape), axis=-1)

    def centers(self, flat) -> np.ndarray:
        """World coordinates [..., 3] of the centres of flat-indexed voxels."""
        return self.origin_array + (self.unravel(flat) + 0.5) * self.resolution
