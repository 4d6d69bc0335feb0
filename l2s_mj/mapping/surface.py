"""ObsSurf and the oracle's score (the paper's section 4.2)."""

from __future__ import annotations

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.mapping import kernels
from l2s_mj.mapping.grid import Grid
from l2s_mj.mapping.sensor_model import SensorModel
from l2s_mj.mapping.voxel_map import VoxelMap, box_volume, mark_voxels


def _checked_indices(grid: Grid, surface_flat) -> np.ndarray:
    surface_flat = np.asarray(surface_flat)
    if surface_flat.ndim != 1 or not np.issubdtype(surface_flat.dtype, np.integer):
        raise L2SError(f"obs_surf: surface indices must be a 1-D integer array, got {surface_flat.dtype} {surface_flat.shape}")
    if len(surface_flat) and (surface_flat.min() < 0 or surface_flat.max() >= grid.size):
        raise L2SError(f"obs_surf: surface indices must lie in [0, {grid.size})")
    return surface_flat


class SurfaceCounter:
    """How many ground-truth surface voxels a bundle of rays observes, without a map: a scratch of
    marks over the grid and the surface mask, 2 bytes a voxel (a ``VoxelMap`` holds about 13)."""

    def __init__(self, grid: Grid, surface_flat, sensor_model: SensorModel | None = None):
        self.grid = grid
        self.max_range = (sensor_model if sensor_model is not None else SensorModel()).max_range
        self._mark = kernels.mark_words(grid.size)
        self._surface = np.zeros(grid.size, np.bool_)
        self._surface[_checked_indices(grid, surface_flat)] = True

    def count(self, rays) -> int:
        """The surface voxels ``rays`` observe (``VoxelMap.observed_voxels`` among the surface)."""
        _, _, box = mark_voxels(self.grid, self.max_range, self._mark, rays)
        out = np.empty(box_volume(box), np.int64)
        return int(kernels.collect_surface_marks(self._mark, self._mark.view(np.uint64), box, self.grid.shape_array,
                                                 self._surface, out))


def surface_mask(voxel_map: VoxelMap, surface_flat) -> np.ndarray:
    """bool [grid.size]: True at the ground-truth surface voxels (flat indices; read-only). The map
    keeps one mask per index array, so the oracle's planner and datagen share it and its gains."""
    surface_flat = np.asarray(surface_flat)

    def make() -> np.ndarray:
        mask = np.zeros(voxel_map.grid.size, np.bool_)
        mask[_checked_indices(voxel_map.grid, surface_flat)] = True
        mask.flags.writeable = False
        return mask

    return voxel_map.surface_mask(surface_flat, make)


def obs_surf(voxel_map: VoxelMap, surface_flat) -> float:
    """ObsSurf(M) = sum over surface voxels of (1 - u(v)), in float64 (NumPy's pairwise sum of the
    terms in index order)."""
    surface_flat = np.asarray(surface_flat)
    if surface_flat.ndim != 1 or not np.issubdtype(surface_flat.dtype, np.integer):
        _checked_indices(voxel_map.grid, surface_flat)  # raises the one-line error
    terms = np.empty(len(surface_flat), np.float64)
    if not kernels.observed_terms(surface_flat, voxel_map.obs_count.reshape(-1), voxel_map.observed_table, terms):
        _checked_indices(voxel_map.grid, surface_flat)  # raises the one-line error
    return float(np.sum(terms))


class ObsSurfTracker:
    """``obs_surf(voxel_map, surface_flat)`` of one map, followed through the integrations made by
    ``integrate``: the surface voxels' observation counts are kept in surface order and updated
    from each integration's observed voxels, so a reading gathers only the surface's own counts
    (the same terms, summed the same way: the same value). A change of the counts made otherwise
    (``VoxelMap.count_version``) makes the next reading gather them from the map again."""

    def __init__(self, voxel_map: VoxelMap, surface_flat):
        self.map = voxel_map
        self.surface_flat = _checked_indices(voxel_map.grid, surface_flat)
        self._ascending = bool(np.all(self.surface_flat[1:] > self.surface_flat[:-1]))
        self._counts = None
        self._version = None

    def integrate(self, rays):
        """``map.integrate(rays)``, its observed voxels' counts carried into the surface's."""
        followed = self._counts is not None and self._version == self.map.count_version
        result = self.map.integrate(rays)
        if followed:
            kernels.update_surface_counts(result.flat, self.surface_flat, self.map.obs_count.reshape(-1), self._counts)
            self._version = self.map.count_version
        return result

    def value(self) -> float:
        """ObsSurf of the map now."""
        if not self._ascending:
            return obs_surf(self.map, self.surface_flat)
        if self._counts is None or self._version != self.map.count_version:
            self._counts = self.map.obs_count.reshape(-1)[self.surface_flat]
            self._version = self.map.count_version
        terms = np.empty(len(self._counts), np.float64)
        kernels.count_terms(self._counts, self.map.observed_table, terms)
        return float(np.sum(terms))


def _check_mask(voxel_map: VoxelMap, mask) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.dtype != np.bool_ or mask.size != voxel_map.grid.size:
        raise L2SError(
            f"oracle: surface mask must be a bool array of {voxel_map.grid.size} voxels, got "
            f"{mask.dtype} {mask.shape} (use mapping.surface_mask)"
        )
    return mask if mask.ndim == 1 and mask.flags.c_contiguous else np.ascontiguousarray(mask.reshape(-1))


def oracle_gain(voxel_map: VoxelMap, surface_mask_flat, rays) -> float:
    """s(M, p) = ObsSurf(M after integrating ``rays``) - ObsSurf(M); the map is not changed."""
    return voxel_map.observation_gain(rays, _check_mask(voxel_map, surface_mask_flat))


def oracle_gains(voxel_map: VoxelMap, surface_mask_flat, rays_list) -> np.ndarray:
    """Oracle scores [K] of several candidate measurements, each against the current map."""
    mask = _check_mask(voxel_map, surface_mask_flat)
    return np.array([voxel_map.observation_gain(rays, mask) for rays in rays_list], np.float64)
