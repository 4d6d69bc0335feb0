"""The occupancy + uncertainty voxel map of the paper's world model (section 4.1)."""

from __future__ import annotations

import sys
import weakref
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import Rays
from l2s_mj.mapping import kernels
from l2s_mj.mapping.grid import Grid
from l2s_mj.mapping.sensor_model import SensorModel
from l2s_mj.mapping.traversal import max_voxels_per_ray

UNKNOWN, FREE, OCCUPIED = kernels.UNKNOWN, kernels.FREE, kernels.OCCUPIED
MAX_COUNT = np.iinfo(np.uint16).max
# 4 GiB: the tallest catalogue scene (sanfrancisco, 510 x 510 x 525 voxels) needs 1.7 GiB.
DEFAULT_MEMORY_BUDGET = 4 << 30
LEVEL_REDUCTIONS = ("mean", "max")
FOOTPRINTS_KEPT = 1024  # candidate views whose observed surface voxels are kept (a lazy greedy episode's)
_RELEASED: dict = {}  # (grid shape, n_levels) -> the arrays of the last map freed in this process


@dataclass
class IntegrationResult:
    """What one image did: the voxels it observed (sorted flat indices) and which got a hit."""

    flat: np.ndarray
    hit: np.ndarray
    valid_rays: int
    visits: int


def _bytes_per_voxel(n_levels: int) -> float:
    # logodds f32, count u16, state i8, scratch mark u8, occlusion f32; levels: 2 x f32 + u8 flag per cell.
    return 4 + 2 + 1 + 1 + 4 + sum(9.0 / 8**level for level in range(1, n_levels + 1))


def map_nbytes(grid: Grid, n_levels: int = 3) -> int:
    """Bytes a ``VoxelMap`` over ``grid`` holds."""
    return int(grid.size * _bytes_per_voxel(n_levels))


def _check_rays(rays) -> Rays:
    if not isinstance(rays, Rays):
        raise L2SError(f"rays: expected l2s_mj.geometry.Rays, got {type(rays).__name__}")
    if rays.directions.ndim != 2 or rays.directions.shape[1] != 3:
        raise L2SError(f"rays: directions must have shape [N, 3], got {rays.directions.shape}")
    n = rays.directions.shape[0]
    if rays.ranges.shape != (n,) or rays.no_return.shape != (n,):
        raise L2SError(
            f"rays: ranges {rays.ranges.shape} and no_return {rays.no_return.shape} must have shape ({n},)"
        )
    return rays


def mark_voxels(grid: Grid, max_range: float, mark: np.ndarray, rays: Rays, extent: float = 0.0, behind=None):
    """Mark in ``mark`` (uint8, ``kernels.mark_words(grid.size)``, zero outside the marks) the voxels
    ``rays`` traverse (1) and end in (2); with ``behind`` buffers, list the voxels within ``extent``
    m behind each hit.
    Returns (valid rays, voxel visits, the marks' bounding box [6])."""
    rays = _check_rays(rays)
    origin = rays.origin
    if not np.all(np.isfinite(origin)) or not grid.contains(origin):
        raise L2SError(
            f"rays: origin {np.round(origin, 3).tolist()} lies outside the map grid "
            f"{np.round(grid.origin_array, 3).tolist()} .. {np.round(grid.bounds_max, 3).tolist()}"
        )
    if behind is None:
        behind = (np.empty((len(rays), 0), np.int64), np.empty((len(rays), 0), np.float32), np.empty(len(rays), np.int64))
    end_flat = np.empty(len(rays), np.int64)
    valid, visits, *box = kernels.mark_rays(
        origin, np.ascontiguousarray(rays.directions), np.ascontiguousarray(rays.ranges),
        np.ascontiguousarray(rays.no_return), float(max_range), grid.origin_array, grid.resolution,
        grid.shape_array, mark, end_flat, extent, *behind,
    )
    return int(valid), int(visits), np.array(box, np.int64)


def _fresh_arrays(grid: Grid, n_levels: int) -> dict:
    shape = grid.shape
    level_shapes = [tuple(-(-n // (1 << level)) for n in shape) for level in range(1, n_levels + 1)]
    return {"logodds": np.zeros(shape, np.float32), "obs_count": np.zeros(shape, np.uint16),
            "states": np.zeros(shape, np.int8), "occlusion_distance": np.full(shape, np.inf, np.float32),
            "mark": kernels.mark_words(grid.size),
            "occupancy": tuple(np.full(s, 0.5, np.float32) for s in level_shapes),
            "uncertainty": tuple(np.ones(s, np.float32) for s in level_shapes),
            "flags": tuple(np.zeros(s, np.uint8) for s in level_shapes)}


def _map_arrays(grid: Grid, n_levels: int) -> dict:
    """A new map's arrays: the released ones of the same grid shape and levels refilled with a
    new map's values (a memset: fresh arrays fault their pages in while the episode runs, and
    under transparent huge pages may stall in compaction), else fresh ones (after letting go of
    released arrays of another shape, so a process never holds more than one idle map)."""
    kept = _RELEASED.pop((grid.shape, n_levels), None)
    _RELEASED.clear()
    if kept is None:
        return _fresh_arrays(grid, n_levels)
    for name, value in (("logodds", 0), ("obs_count", 0), ("states", 0), ("occlusion_distance", np.inf), ("mark", 0)):
        kept[name].fill(value)
    for name, value in (("occupancy", 0.5), ("uncertainty", 1.0), ("flags", 0)):
        for array in kept[name]:
            array.fill(value)
    return kept


def _keep_released(key: tuple, arrays: dict) -> None:
    """Keep a freed map's arrays for the next map (``_map_arrays``), unless something outside the
    map still refers to one of them (a view, a kept attribute)."""
    every = [arrays[name] for name in ("logodds", "obs_count", "states", "occlusion_distance", "mark")]
    every += [array for name in ("occupancy", "uncertainty", "flags") for array in arrays[name]]
    for array in every:
        # Held by the dying map, ``arrays``, ``every``, this loop and getrefcount's argument: 5.
        if sys.getrefcount(array) > 5:
            return
    _RELEASED.clear()
    _RELEASED[key] = arrays


def box_volume(box) -> int:
    """Voxels in a bounding box [lo_x, lo_y, lo_z, hi_x, hi_y, hi_z] (inclusive)."""
    return int(np.prod(box[3:] - box[:3] + 1))


class VoxelMap:
    """Per voxel: log-odds occupancy, observation count n (u = exp(-eta n)), state, occlusion distance.

    Stable attributes (read by other rooms; arrays of shape ``grid.shape`` unless said):
    ``grid``, ``sensor_model``, ``logodds`` float32, ``obs_count`` uint16, ``occlusion_distance``
    float32 (+inf where none was recorded), ``occlusion_extent`` (m), ``n_levels``, ``observed_table``
    float64 [MAX_COUNT + 1] (1 - u(n), ObsSurf's term of a voxel observed n times).

    ``observation_gain`` keeps, for the latest ``FOOTPRINTS_KEPT`` (rays, surface mask) pairs, the
    surface voxels those rays observe (its footprint: it depends on the rays and the grid, not on
    the map's contents), so the oracle's planner and datagen's labels, asking for the same
    candidate again on the same or a later map, run its rays once and then only read the
    footprint's observation counts. A scored ``Rays`` object is taken as unchanged from then on.

    ``count_version`` changes whenever the observation counts may have (``integrate``, the end of a
    ``trial``, ``refresh``), so a reader that follows the counts from integrations can tell when
    it missed a change.

    A freed map's arrays are kept (one map's per process) and refilled for the next map of the same
    grid shape, unless something outside the map still refers to one of them: episodes run back to
    back in a worker then touch no new memory (a fresh map's pages fault in while the episode runs).
    """

    def __init__(self, grid: Grid, sensor_model: SensorModel | None = None, *, n_levels: int = 3,
                 level_reduction: str = "mean", occlusion_extent: float | None = None,
                 memory_budget: int = DEFAULT_MEMORY_BUDGET):
        if not isinstance(grid, Grid):
            raise L2SError(f"voxel map: expected a Grid, got {type(grid).__name__}")
        self.grid = grid
        self.sensor_model = sensor_model if sensor_model is not None else SensorModel()
        if not isinstance(self.sensor_model, SensorModel):
            raise L2SError(f"voxel map: expected a SensorModel, got {type(sensor_model).__name__}")
        if n_levels not in (1, 2, 3, 4):
            raise L2SError(f"voxel map: n_levels must be 1..4, got {n_levels}")
        if level_reduction not in LEVEL_REDUCTIONS:
            raise L2SError(f"voxel map: level_reduction must be one of {LEVEL_REDUCTIONS}, got {level_reduction!r}")
        extent = 2.0 * grid.resolution if occlusion_extent is None else float(occlusion_extent)
        if not (np.isfinite(extent) and extent > 0):
            raise L2SError(f"voxel map: occlusion_extent must be positive, got {occlusion_extent}")
        needed = map_nbytes(grid, n_levels)
        if needed > memory_budget:
            raise L2SError(
                f"voxel map: grid {grid.shape} at {grid.resolution} m needs {needed / 2**20:.0f} MiB,"
                f" over the memory budget of {memory_budget / 2**20:.0f} MiB"
            )
        self.n_levels = n_levels
        self.level_reduction = level_reduction
        self.occlusion_extent = extent
        self.memory_budget = memory_budget
        arrays = _map_arrays(grid, n_levels)
        self.logodds = arrays["logodds"]
        self.obs_count = arrays["obs_count"]
        self._states = arrays["states"]
        self.occlusion_distance = arrays["occlusion_distance"]
        self._mark = arrays["mark"]
        self._behind_scratch = {}
        self._footprints = {}
        self._surface_mask = None
        self.count_version = 0
        self._u_table = self.sensor_model.uncertainty_table(MAX_COUNT)
        self.observed_table = 1.0 - self._u_table  # 1 - u(n) for n = 0..MAX_COUNT, ObsSurf's terms
        self._levels = list(zip(arrays["occupancy"], arrays["uncertainty"]))
        self._level_flags = list(arrays["flags"])
        self._stale_cells = []  # level-1 cells (flat index arrays, flagged) whose levels await a refresh
        weakref.finalize(self, _keep_released, (grid.shape, n_levels), arrays).atexit = False

    # ---------------------------------------------------------------- integration
    @property
    def nbytes(self) -> int:
        arrays = [self.logodds, self.obs_count, self._states, self.occlusion_distance, self._mark]
        arrays += [a for pair in self._levels for a in pair] + self._level_flags
        return int(sum(a.nbytes for a in arrays))

    def _mark_rays(self, rays: Rays, record_behind: bool = False):
        """Mark the image's voxels in the scratch array; returns (behind buffers, valid, visits, box)."""
        behind = self._behind_buffers(len(rays), record_behind)
        valid, visits, box = mark_voxels(self.grid, self.sensor_model.max_range, self._mark, rays,
                                         self.occlusion_extent if record_behind else 0.0, behind)
        return behind, valid, visits, box

    def integrate(self, rays: Rays) -> IntegrationResult:
        """Insert one image's rays: each touched voxel updated once (hit wins) and observed once."""
        behind, valid, visits, box = self._mark_rays(rays, record_behind=True)
        capacity = box_volume(box)
        out_flat = np.empty(capacity, np.int64)
        out_hit = np.empty(capacity, np.bool_)
        out_cells = np.empty(capacity, np.int64)
        model = self.sensor_model
        k, n_cells = kernels.apply_marks(
            self._mark, self._mark.view(np.uint64), box, self.grid.shape_array, self.logodds.reshape(-1),
            self.obs_count.reshape(-1), self._states.reshape(-1), model.log_hit, model.log_miss,
            model.log_min, model.log_max, model.log_free_below, model.log_occupied_above,
            MAX_COUNT, self._level_flags[0], out_flat, out_hit, out_cells,
        )
        kernels.record_occlusion(*behind, self._states.reshape(-1), self.occlusion_distance.reshape(-1))
        self._stale_cells.append(out_cells[:n_cells].copy())
        self.count_version += 1
        return IntegrationResult(out_flat[:k].copy(), out_hit[:k].copy(), valid, visits)

    def _behind_buffers(self, n: int, record: bool):
        """Scratch rows for the voxels behind each hit (width 0 when not recording)."""
        width = max_voxels_per_ray(self.occlusion_extent, self.grid.resolution) if record else 0
        scratch = self._behind_scratch.get(width)
        if scratch is None or scratch[0].shape[0] < n:
            scratch = (np.empty((n, width), np.int64), np.empty((n, width), np.float32), np.empty(n, np.int64))
            self._behind_scratch[width] = scratch
        return tuple(a[:n] for a in scratch)

    def observed_voxels(self, rays: Rays) -> IntegrationResult:
        """The voxels ``integrate(rays)`` would observe (and hit), without changing the map."""
        _, valid, visits, box = self._mark_rays(rays)
        capacity = box_volume(box)
        out_flat = np.empty(capacity, np.int64)
        out_hit = np.empty(capacity, np.bool_)
        k = kernels.collect_marks(self._mark, self._mark.view(np.uint64), box, self.grid.shape_array, out_flat, out_hit)
        return IntegrationResult(out_flat[:k].copy(), out_hit[:k].copy(), valid, visits)

    def observation_gain(self, rays: Rays, surface_mask_flat: np.ndarray) -> float:
        """sum over surface voxels the rays would observe of u(n) - u(n + 1); the map is unchanged.

        The rays' footprint (the surface voxels they observe) is kept for these very objects
        (``rays``, ``surface_mask_flat``); the gain is read off the current observation counts.
        """
        footprint = self._footprint(rays, surface_mask_flat)
        return float(kernels.footprint_gain(footprint, self.obs_count.reshape(-1), self._u_table, MAX_COUNT))

    def _footprint(self, rays: Rays, surface_mask_flat: np.ndarray) -> np.ndarray:
        """Ascending flat indices of the surface voxels ``rays`` observe (kept per rays and mask)."""
        key = (id(rays), id(surface_mask_flat))
        kept = self._footprints.get(key)
        if kept is not None and kept[0] is rays and kept[1] is surface_mask_flat:
            return kept[2]
        _, _, _, box = self._mark_rays(rays)
        out = np.empty(box_volume(box), np.int64)
        k = kernels.collect_surface_marks(self._mark, self._mark.view(np.uint64), box, self.grid.shape_array,
                                          surface_mask_flat, out)
        footprint = out[:k].copy()
        if len(self._footprints) >= FOOTPRINTS_KEPT:
            del self._footprints[next(iter(self._footprints))]
        self._footprints[key] = (rays, surface_mask_flat, footprint)
        return footprint

    def surface_mask(self, surface_flat: np.ndarray, make) -> np.ndarray:
        """The surface mask ``make()`` builds for the index array ``surface_flat``; the latest is
        kept, so that all users of this map and that array object share one mask (and its footprints)."""
        if self._surface_mask is None or self._surface_mask[0] is not surface_flat:
            self._surface_mask = (surface_flat, make())
        return self._surface_mask[1]

    # ---------------------------------------------------------------- queries
    def occupancy(self, flat: np.ndarray | None = None) -> np.ndarray:
        """Occupancy probability p = sigmoid(log-odds), float32 [nx, ny, nz] (never observed: 0.5),
        or [len(flat)] at the voxels of flat indices ``flat``."""
        logodds = self.logodds if flat is None else self.logodds.reshape(-1)[flat]
        return (1.0 / (1.0 + np.exp(-logodds))).astype(np.float32)

    def occupied_beyond_half(self) -> np.ndarray:
        """[N, 3] indices (C order) of the voxels with p > 0.5; only positive log-odds can have it,
        so the sigmoid runs on those alone (identical to ``np.argwhere(occupancy() > 0.5)``)."""
        positive = kernels.positive_voxels(self.logodds.reshape(-1))
        return np.stack(np.unravel_index(positive[self.occupancy(positive) > 0.5], self.grid.shape), axis=1)

    def uncertainty(self) -> np.ndarray:
        """u = exp(-eta n), float32 [nx, ny, nz] (never observed: 1)."""
        return self._u_table[self.obs_count].astype(np.float32)

    def states(self) -> np.ndarray:
        """int8 [nx, ny, nz]: 0 unknown, 1 free (p < free_below), 2 occupied (p > occupied_above); read-only view."""
        view = self._states.view()
        view.flags.writeable = False
        return view

    def level(self, level: int) -> tuple[np.ndarray, np.ndarray]:
        """Coarse level ``level`` (cells of 2^level voxels): (occupancy, uncertainty), read-only float32."""
        if not 1 <= level <= self.n_levels:
            raise L2SError(f"voxel map: level must be 1..{self.n_levels}, got {level}")
        self._refresh_stale()
        views = []
        for array in self._levels[level - 1]:
            view = array.view()
            view.flags.writeable = False
            views.append(view)
        return views[0], views[1]

    def collides(self, positions, size: float = 1.0) -> np.ndarray:
        """bool [K]: the box of edge ``size`` centred at each position touches a non-free voxel or leaves the grid."""
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim == 1:
            positions = positions.reshape(1, -1)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise L2SError(f"collides: positions must have shape [K, 3], got {positions.shape}")
        if not np.all(np.isfinite(positions)):
            raise L2SError("collides: positions must be finite")
        if not (np.isfinite(size) and size > 0):
            raise L2SError(f"collides: size must be positive, got {size}")
        lo, hi = self.grid.box_ranges(positions, size)
        return kernels.boxes_collide(lo, hi, self._states, FREE)

    def clear_box(self, center, size: float) -> int:
        """Set the voxels overlapping the cube to free (log-odds at the lower clamp); returns how many.

        Clearing is prior knowledge, not a measurement: observation counts (hence uncertainty,
        ObsSurf and the oracle) are unchanged, as the paper starts with u = 1 everywhere.
        """
        center = np.asarray(center, dtype=np.float64).reshape(-1)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise L2SError(f"clear_box: center must be 3 finite numbers, got {center.tolist()}")
        if not (np.isfinite(size) and size > 0):
            raise L2SError(f"clear_box: size must be positive, got {size}")
        lo, hi = self.grid.box_ranges(center.reshape(1, 3), size)
        lo = np.maximum(lo[0], 0)
        hi = np.minimum(hi[0], self.grid.shape_array - 1)
        if np.any(hi < lo):
            return 0
        region = tuple(slice(a, b + 1) for a, b in zip(lo, hi))
        self.logodds[region] = self.sensor_model.log_min
        self._states[region] = FREE if self.sensor_model.log_min < self.sensor_model.log_free_below else UNKNOWN
        self._refresh_region(lo, hi)
        return int(np.prod(hi - lo + 1))

    def _refresh_region(self, lo, hi) -> None:
        """Mark the coarse levels over the voxel index box [lo, hi] (inclusive, inside the grid) stale."""
        cells = np.meshgrid(*[np.arange(a >> 1, (b >> 1) + 1) for a, b in zip(lo, hi)], indexing="ij")
        cells = np.ravel_multi_index(tuple(cells), self._levels[0][0].shape).reshape(-1)
        flags = self._level_flags[0].reshape(-1)
        cells = cells[flags[cells] == 0]
        flags[cells] = 1
        self._stale_cells.append(cells)

    def _refresh_stale(self) -> None:
        """Recompute the level-1 cells changed since the last refresh, and their ancestors.

        Integration only lists (and flags) the cells it changes; the levels are recomputed when
        read (``level``), from the voxels as they are then, so a map whose levels nobody reads
        never pays for them and the values are those an eager refresh after every change gives.
        """
        if self._stale_cells:
            cells = np.concatenate(self._stale_cells)
            self._stale_cells = []
            self._refresh_levels(cells)

    @contextmanager
    def trial(self, rays: Rays):
        """Integrate ``rays`` for the duration of a ``with`` block, then restore the map exactly.

        A planner that looks ahead scores views on the map a simulated measurement would leave;
        only the voxels the rays can reach (their bounding box, widened by the occlusion extent)
        are saved and written back, and the coarse levels over them recomputed.
        """
        rays = _check_rays(rays)
        lo, hi = self._reach_box(rays)
        region = tuple(slice(a, b + 1) for a, b in zip(lo, hi))
        arrays = (self.logodds, self.obs_count, self._states, self.occlusion_distance)
        saved = [array[region].copy() for array in arrays]
        try:
            yield self.integrate(rays)
        finally:
            for array, values in zip(arrays, saved):
                array[region] = values
                self._refresh_region(lo, hi)
            self.count_version += 1

    def _reach_box(self, rays: Rays) -> tuple[np.ndarray, np.ndarray]:
        """Inclusive voxel index box (clipped to the grid) holding every voxel ``integrate(rays)`` may touch."""
        max_range = float(self.sensor_model.max_range)
        finite = np.isfinite(rays.ranges) & ~rays.no_return
        reach = np.where(finite, np.minimum(rays.ranges, max_range), max_range).astype(np.float64)
        ends = rays.origin + rays.directions.astype(np.float64) * reach[:, None]
        margin = self.occlusion_extent + 2.0 * self.grid.resolution
        low = np.minimum(ends.min(axis=0, initial=np.inf), rays.origin) - margin
        high = np.maximum(ends.max(axis=0, initial=-np.inf), rays.origin) + margin
        lo = np.maximum(self.grid.voxel_index(low), 0)
        hi = np.minimum(self.grid.voxel_index(high), self.grid.shape_array - 1)
        return lo, hi

    def refresh(self) -> None:
        """Recompute states and coarse levels from ``logodds``/``obs_count`` after editing them directly."""
        model = self.sensor_model
        self._states[:] = UNKNOWN
        self._states[self.logodds < model.log_free_below] = FREE
        self._states[self.logodds > model.log_occupied_above] = OCCUPIED
        self._stale_cells = []
        self._refresh_levels(np.arange(self._levels[0][0].size, dtype=np.int64))
        self.count_version += 1

    def _refresh_levels(self, cells: np.ndarray) -> None:
        """Recompute the listed level-1 cells (flat indices) and their ancestors."""
        use_max = self.level_reduction == "max"
        shape = self.grid.shape_array
        occ, unc = self._levels[0]
        kernels.refresh_level_one(cells, self.logodds.reshape(-1), self.obs_count.reshape(-1), shape,
                                  self._u_table, use_max, occ, unc, self._level_flags[0])
        for level in range(2, self.n_levels + 1):
            child_occ, child_unc = self._levels[level - 2]
            occ, unc = self._levels[level - 1]
            parents = np.empty(len(cells), np.int64)
            n = kernels.parent_cells(cells, np.array(child_occ.shape, np.int64), self._level_flags[level - 1], parents)
            cells = parents[:n]
            kernels.refresh_coarser(cells, level, shape, use_max, child_occ, child_unc, occ, unc,
                                    self._level_flags[level - 1])
