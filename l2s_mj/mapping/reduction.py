"""Ray bundles from depth images and the optional ray reductions (striding, yaw/pitch binning)."""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit, prange

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose, Rays

# Default ray reduction of the paper protocol (integration and the oracle alike): the authors'
# 1 deg yaw/pitch binning (~6,300 rays per 640x480 image). Full resolution (None) integrates one
# image within the 100 ms target on a quiet 2-core machine (eval/bench_map.py: 38-51 ms), but an
# episode step also scores candidates: the oracle's 9 candidates take 0.5 s of gains at full
# resolution against 0.015 s binned, and the whole-step budgets of the exploration benchmark
# (eval/bench_step.py) cannot be met with 307,200 rays per candidate. Binning keeps 95.4 % of
# the full-resolution voxel states.
DEFAULT_RAY_BIN_DEG = 1.0
# The ray kept per bin. The authors kept the minimum range; under the paper's depth noise (sigma up
# to 1 m on 0.4 m voxels) the minimum of a bin's ~7 noisy pixels sits about 1.35 sigma in front of
# the surface, and the learned utility lost efficiency on such maps (eval/bench_bin_statistic.py:
# washington1, high noise, 6 starts: 0.70 of noise-free with the minimum, 0.92 with the median,
# eval/results/bench_bin_statistic.json). The median is unbiased,
# and on noise-free depth it differs from the minimum only in bins across a depth edge.
RAY_BIN_STATISTICS = ("median", "min")
DEFAULT_RAY_BIN_STATISTIC = "median"


def rays_from_depth(depth, pose: Pose, spec: CameraSpec, no_return=None) -> Rays:
    """Rays of a planar depth image [H, W] (metres along the camera z axis) seen from ``pose``.

    Non-finite or non-positive depths become dropped rays (NaN range); ``no_return`` [H, W] bool
    marks pixels that saw nothing (free-space rays up to the map's maximum range).
    """
    depth = np.asarray(depth)
    if depth.shape != (spec.height, spec.width):
        raise L2SError(f"depth: expected shape ({spec.height}, {spec.width}), got {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise L2SError(f"depth: expected a float array in metres, got dtype {depth.dtype}")
    if no_return is None:
        no_return = np.zeros(depth.shape, bool)
    no_return = np.asarray(no_return)
    if no_return.shape != depth.shape or no_return.dtype != np.bool_:
        raise L2SError(f"depth: no_return must be a bool array of shape {depth.shape}, got {no_return.dtype} {no_return.shape}")
    camera = spec.pixel_directions().reshape(-1, 3)
    scale = np.linalg.norm(camera, axis=1)
    directions = (camera / scale[:, None]) @ pose.rotation().T
    planar = depth.reshape(-1).astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(planar) & (planar > 0)
    ranges = np.where(valid, planar * scale, np.nan)
    return Rays(pose.position, directions, ranges, no_return.reshape(-1))


def subset_rays(rays: Rays, index) -> Rays:
    return Rays(rays.origin, rays.directions[index], rays.ranges[index], rays.no_return[index])


def stride_rays(rays: Rays, image_shape, stride: int) -> Rays:
    """Keep every ``stride``-th pixel of a row-major [H, W] image's rays (CameraSpec.pixel_grid order)."""
    height, width = (int(v) for v in image_shape)
    if height * width != len(rays):
        raise L2SError(f"stride_rays: {len(rays)} rays do not form a {height}x{width} image")
    if int(stride) != stride or stride < 1:
        raise L2SError(f"stride_rays: stride must be a positive integer, got {stride}")
    rows = np.arange(stride // 2, height, stride)
    cols = np.arange(stride // 2, width, stride)
    return subset_rays(rays, (rows[:, None] * width + cols[None, :]).reshape(-1))


@njit(parallel=True, cache=True)
def _bin_keys(directions, ranges, no_return, bin_deg, n_yaw, n_pitch):
    """Per ray: its yaw/pitch bin (-1 if dropped) and its key (range; +inf for no return)."""
    n = directions.shape[0]
    bins = np.full(n, -1, np.int64)
    keys = np.full(n, np.inf)
    for i in prange(n):
        dx = np.float64(directions[i, 0])
        dy = np.float64(directions[i, 1])
        dz = np.float64(directions[i, 2])
        norm = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not (norm > 0.0 and math.isfinite(norm)):
            continue
        if not no_return[i]:
            r = np.float64(ranges[i])
            if not (math.isfinite(r) and r > 0.0):
                continue
            keys[i] = r
        yaw = math.degrees(math.atan2(dy, dx)) + 180.0
        pitch = math.degrees(math.asin(max(-1.0, min(1.0, dz / norm)))) + 90.0
        bins[i] = min(int(pitch / bin_deg), n_pitch - 1) * n_yaw + min(int(yaw / bin_deg), n_yaw - 1)
    return bins, keys


@njit(cache=True)
def _select_packed(values, rank):
    """The element of rank ``rank`` of ``values`` (distinct; reordered in place): quickselect with
    a median-of-three pivot and a branch-free partition (each value swapped into the boundary slot,
    the boundary advanced when it is below the pivot), an insertion sort below a dozen values."""
    lo, hi = 0, values.shape[0] - 1
    while hi - lo >= 12:
        mid = (lo + hi) // 2
        if values[mid] < values[lo]:
            values[lo], values[mid] = values[mid], values[lo]
        if values[hi] < values[lo]:
            values[lo], values[hi] = values[hi], values[lo]
        if values[hi] < values[mid]:
            values[mid], values[hi] = values[hi], values[mid]
        values[mid], values[hi] = values[hi], values[mid]
        pivot = values[hi]
        store = lo
        for i in range(lo, hi):
            value = values[i]
            values[i] = values[store]
            values[store] = value
            store += value < pivot
        values[store], values[hi] = values[hi], values[store]
        if rank == store:
            return values[store]
        if rank < store:
            hi = store - 1
        else:
            lo = store + 1
    for i in range(lo + 1, hi + 1):
        value = values[i]
        slot = i
        while slot > lo and value < values[slot - 1]:
            values[slot] = values[slot - 1]
            slot -= 1
        values[slot] = value
    return values[rank]


@njit(cache=True)
def _bin_select_packed(bins, keys, packed, n_bins, median):
    """Indices (sorted) of the ray each occupied bin keeps: the one of rank (count - 1) // 2
    (``median``: the lower middle) or 0 (the minimum) by (key, index). ``packed`` holds the rays'
    order keys (distinct, ordered by (key, index), the ray's index in the low 32 bits). A counting
    sort by bin puts each bin's finite keys at the front of its slot and its no-return rays (key
    +inf, last by index) at the back in index order, so a quickselect runs among the finite keys
    only, and a rank among the no-returns is read off."""
    n = bins.shape[0]
    starts = np.zeros(n_bins + 1, np.int64)
    for i in range(n):
        starts[bins[i] + 1] += 1  # the rays of bin -1 count into starts[0], reset below
    starts[0] = 0
    for b in range(n_bins):
        starts[b + 1] += starts[b]
    order = np.empty(starts[n_bins], np.uint64)
    front = starts[:n_bins].copy()
    back = starts[1:].copy()
    for i in range(n):
        b = bins[i]
        if b >= 0:
            if keys[i] < np.inf:
                order[front[b]] = packed[i]
                front[b] += 1
            else:
                back[b] -= 1
                order[back[b]] = packed[i]
    kept = np.zeros(n, np.bool_)
    for b in range(n_bins):
        first, end = starts[b], starts[b + 1]
        if first == end:
            continue
        finite = front[b] - first
        rank = (end - first - 1) // 2 if median else 0
        if rank < finite:
            value = _select_packed(order[first:first + finite], rank)
        else:
            value = order[end - 1 - (rank - finite)]
        kept[value & np.uint64(0xFFFFFFFF)] = True
    return np.nonzero(kept)[0]


def _order_keys(keys: np.ndarray) -> np.ndarray:
    """uint64 order keys of rays with sort keys ``keys``: (rank by (key, index)) << 32 | index."""
    index = np.arange(len(keys), dtype=np.uint64)
    rank = np.empty(len(keys), np.uint64)
    rank[np.argsort(keys, kind="stable")] = index
    return (rank << np.uint64(32)) | index


def _bin_select(bins, keys, packed, n_bins: int, statistic: str):
    """Sorted indices of the ray each occupied bin keeps under ``statistic`` (sort keys ``keys``,
    order keys ``packed``)."""
    if len(bins) >= 1 << 32:
        raise L2SError(f"ray binning: {len(bins)} rays, over the 2^32 a bin's order keys can index")
    return _bin_select_packed(bins, keys, packed, n_bins, resolve_ray_bin_statistic(statistic) == "median")


def resolve_ray_bin_statistic(statistic: str | None) -> str:
    """``statistic``, or the default for None; an unknown one is an error."""
    if statistic is None:
        return DEFAULT_RAY_BIN_STATISTIC
    if statistic not in RAY_BIN_STATISTICS:
        raise L2SError(f"ray bin statistic {statistic!r}: unknown (choose from {', '.join(RAY_BIN_STATISTICS)})")
    return statistic



def reduce_rays(rays: Rays, bin_deg: float | None, statistic: str = DEFAULT_RAY_BIN_STATISTIC) -> Rays:
    """One ray per world yaw/pitch bin of ``bin_deg`` degrees: the one with the median range
    (``statistic="median"``; no return counts as the farthest) or the minimum range ("min").

    The kept ray is a real pixel (its own direction and range), so every hit stays on a measured
    surface point; dropped rays are ignored. ``bin_deg=None`` keeps every ray (full resolution).
    """
    resolve_ray_bin_statistic(statistic)
    if bin_deg is None:
        return rays
    if not (np.isfinite(bin_deg) and 0 < bin_deg <= 90):
        raise L2SError(f"reduce_rays: bin_deg must be in (0, 90], got {bin_deg}")
    n_yaw = int(math.ceil(360.0 / bin_deg))
    n_pitch = int(math.ceil(180.0 / bin_deg)) + 1
    bins, keys = _bin_keys(np.ascontiguousarray(rays.directions), np.ascontiguousarray(rays.ranges),
                           np.ascontiguousarray(rays.no_return), float(bin_deg), n_yaw, n_pitch)
    return subset_rays(rays, _bin_select(bins, keys, _order_keys(keys), n_yaw * n_pitch, statistic))


@functools.lru_cache(maxsize=16)
def _level_camera_bins(spec: CameraSpec, bin_deg: float):
    """Per pixel of a level camera (pitch = roll = 0, yaw 0): unit camera directions [N, 3]
    float32, planar-to-range factors [N] float32, world azimuth + 180 deg [N] float64 and the
    pitch bin [N] int64. A yaw turn about the world's z axis shifts the azimuth and keeps the pitch.
    """
    camera = spec.pixel_directions().reshape(-1, 3)
    norms = np.linalg.norm(camera, axis=1)
    units = camera / norms[:, None]
    world = units @ Pose(0, 0, 0).rotation().T
    azimuth = np.degrees(np.arctan2(world[:, 1], world[:, 0])) + 180.0
    pitch = np.degrees(np.arcsin(np.clip(world[:, 2], -1.0, 1.0))) + 90.0
    n_pitch = int(math.ceil(180.0 / bin_deg)) + 1
    pitch_bins = np.minimum((pitch / bin_deg).astype(np.int64), n_pitch - 1)
    return units.astype(np.float32), norms.astype(np.float32), azimuth, pitch_bins


def _level_columns(azimuth, yaw_deg: float, bin_deg: float, n_yaw: int) -> np.ndarray:
    """Per pixel the world yaw bin at camera yaw ``yaw_deg`` (``azimuth`` in [0, 360])."""
    yaw = azimuth + yaw_deg
    yaw = np.where(yaw >= 360.0, yaw - 360.0, yaw)
    return np.minimum((yaw / bin_deg).astype(np.int64), n_yaw - 1)


@functools.lru_cache(maxsize=16)
def _level_groups(spec: CameraSpec, bin_deg: float):
    """The pixels of a level camera at yaw 0 grouped by bin: the pixel indices [N] int32 (by bin,
    ascending within a bin), the groups' starts [G + 1] int64 and the largest group's size."""
    n_yaw = int(math.ceil(360.0 / bin_deg))
    _, _, azimuth, pitch_bins = _level_camera_bins(spec, bin_deg)
    bins = pitch_bins * n_yaw + _level_columns(azimuth, 0.0, bin_deg, n_yaw)
    order = np.argsort(bins, kind="stable").astype(np.int32)
    sorted_bins = bins[order]
    starts = np.flatnonzero(np.r_[True, sorted_bins[1:] != sorted_bins[:-1], True])
    return order, starts, int(np.diff(starts).max())


@functools.lru_cache(maxsize=512)
def _same_groups(spec: CameraSpec, bin_deg: float, yaw_deg: float) -> bool:
    """Whether the bins at camera yaw ``yaw_deg`` group the pixels exactly as at yaw 0 (a yaw turn
    by whole bins only relabels them; a pixel on a bin edge may fall apart under rounding)."""
    n_yaw = int(math.ceil(360.0 / bin_deg))
    _, _, azimuth, pitch_bins = _level_camera_bins(spec, bin_deg)
    order, starts, _ = _level_groups(spec, bin_deg)
    bins = (pitch_bins * n_yaw + _level_columns(azimuth, yaw_deg, bin_deg, n_yaw))[order]
    inside = np.ones(len(bins) - 1, bool)
    inside[starts[1:-1] - 1] = False
    firsts = bins[starts[:-1]]
    return bool(np.all(bins[1:][inside] == bins[:-1][inside]) and len(np.unique(firsts)) == len(firsts))


@njit(cache=True)
def _level_keys(planar, no_return, dropped, norms):
    """Per pixel its range, planar depth x the pixel's planar-to-range factor in float32 (+inf for
    no return, NaN if dropped or not a positive finite range)."""
    n = planar.shape[0]
    keys = np.full(n, np.nan, np.float32)
    for i in range(n):
        if dropped[i]:
            continue
        if no_return[i]:
            keys[i] = np.inf
        else:
            r = np.float32(planar[i] * norms[i])
            if math.isfinite(r) and r > 0.0:
                keys[i] = r
    return keys


@njit(cache=True)
def _group_select_packed(order, starts, largest, keys, median):
    """``_bin_select_packed`` over precomputed groups (``order`` by group, ascending within one):
    each group's kept pixel among those with a key that is not NaN; sorted indices. A finite
    key's order key (range bits << 32 | index) is made as the group is read."""
    kept = np.zeros(keys.shape[0], np.bool_)
    finite_keys = np.empty(largest, np.uint64)
    bits = keys.view(np.uint32)
    for g in range(starts.shape[0] - 1):
        finite = 0
        returns = 0
        for j in range(starts[g], starts[g + 1]):
            i = order[j]
            key = keys[i]
            if key < np.inf:
                finite_keys[finite] = (np.uint64(bits[i]) << np.uint64(32)) | np.uint64(i)
                finite += 1
            elif key == np.inf:
                returns += 1
        count = finite + returns
        if count == 0:
            continue
        rank = (count - 1) // 2 if median else 0
        if rank < finite:
            kept[_select_packed(finite_keys[:finite], rank) & np.uint64(0xFFFFFFFF)] = True
            continue
        skip = rank - finite
        for j in range(starts[g], starts[g + 1]):
            if keys[order[j]] == np.inf:
                if skip == 0:
                    kept[order[j]] = True
                    break
                skip -= 1
    return np.nonzero(kept)[0]


def _level_bin_keys(planar, no_return, dropped, norms, azimuth, pitch_bins, yaw_deg, bin_deg, n_yaw):
    """Per pixel of a level camera: its world yaw/pitch bin (-1 where its range is NaN), its range
    (``_level_keys``) and its order key; ``azimuth`` in [0, 360], ``yaw_deg`` in [0, 360). The
    ranges are positive float32 or +inf, whose bit patterns order as their values: (bits << 32) |
    index orders the pixels by (range, index)."""
    keys = _level_keys(planar, no_return, dropped, norms)
    bins = pitch_bins * n_yaw + _level_columns(azimuth, yaw_deg, bin_deg, n_yaw)
    bins[np.isnan(keys)] = -1
    packed = (keys.view(np.uint32).astype(np.uint64) << np.uint64(32)) | np.arange(len(keys), dtype=np.uint64)
    return bins, keys, packed


def binned_depth_rays(planar, no_return, dropped, pose: Pose, spec: CameraSpec, bin_deg: float,
                      statistic: str = DEFAULT_RAY_BIN_STATISTIC) -> Rays:
    """``reduce_rays(rays of the depth image, bin_deg, statistic)`` straight from the image [H, W].

    For a level camera (pitch = roll = 0, all the planner's poses) the bins come from per-pixel
    angles cached per camera, and only the kept rays get world directions: no per-pixel
    trigonometry and no full-resolution ray bundle. Other poses take the general path. The kept
    rays are the same (up to float rounding exactly on a bin boundary).
    """
    planar = np.asarray(planar)
    if planar.shape != (spec.height, spec.width):
        raise L2SError(f"depth: expected shape ({spec.height}, {spec.width}), got {planar.shape}")
    if not (np.isfinite(bin_deg) and 0 < bin_deg <= 90):
        raise L2SError(f"reduce_rays: bin_deg must be in (0, 90], got {bin_deg}")
    no_return = np.asarray(no_return, dtype=bool).reshape(-1)
    dropped = np.asarray(dropped, dtype=bool).reshape(-1)
    units, norms, azimuth, pitch_bins = _level_camera_bins(spec, float(bin_deg))
    if pose.pitch != 0.0 or pose.roll != 0.0:
        free = no_return & ~dropped
        ranges = planar.reshape(-1).astype(np.float32) * norms
        ranges[free] = np.inf
        ranges[dropped] = np.nan
        rays = Rays(pose.position, units @ pose.rotation().T.astype(np.float32), ranges, free)
        return reduce_rays(rays, bin_deg, statistic)
    yaw_deg = float(pose.yaw) % 360.0
    if _same_groups(spec, float(bin_deg), yaw_deg):
        order, starts, largest = _level_groups(spec, float(bin_deg))
        keys = _level_keys(np.ascontiguousarray(planar, dtype=np.float32).reshape(-1), no_return, dropped, norms)
        chosen = _group_select_packed(order, starts, largest, keys, resolve_ray_bin_statistic(statistic) == "median")
        directions = units[chosen] @ pose.rotation().T.astype(np.float32)
        return Rays(pose.position, directions, keys[chosen], no_return[chosen])
    n_yaw = int(math.ceil(360.0 / bin_deg))
    n_pitch = int(math.ceil(180.0 / bin_deg)) + 1
    bins, keys, packed = _level_bin_keys(np.ascontiguousarray(planar, dtype=np.float32).reshape(-1), no_return,
                                         dropped, norms, azimuth, pitch_bins, yaw_deg, float(bin_deg),
                                         n_yaw)
    chosen = _bin_select(bins, keys, packed, n_yaw * n_pitch, statistic)
    directions = units[chosen] @ pose.rotation().T.astype(np.float32)
    return Rays(pose.position, directions, keys[chosen], no_return[chosen])


def frame_rays(frame, bin_deg: float | None, statistic: str = DEFAULT_RAY_BIN_STATISTIC) -> Rays:
    """The rays a depth frame inserts into the map under the ray reduction ``bin_deg``/``statistic``.

    ``frame`` is the sensor's depth frame (planar, no_return, dropped, pose, spec and to_rays()):
    its full-resolution rays for ``bin_deg=None``, else ``binned_depth_rays``.
    """
    if bin_deg is None:
        resolve_ray_bin_statistic(statistic)
        return frame.to_rays()
    return binned_depth_rays(frame.planar, frame.no_return, frame.dropped, frame.pose, frame.spec, bin_deg, statistic)
