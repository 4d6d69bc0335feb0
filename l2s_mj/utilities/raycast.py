"""The one batched map ray caster that every ray-based utility reduces over.

Rays start at each candidate pose and pass through a strided grid of the camera's pixels
(``CameraSpec.pixel_directions(stride)`` rotated by the pose). Each ray is traversed voxel by
voxel with an exact 3D DDA (Amanatides & Woo 1987) up to the maximum range, visiting the voxels
that ``l2s_mj.mapping.traversal.walk`` visits (the integration's traversal; the tests compare
them); the traversal stops at the first occupied voxel, which is included, or where the ray
leaves the grid. A pose outside the grid casts no rays. This kernel is a separate, leaner loop
than ``walk`` (no tie bookkeeping, no entry distances), about twice as fast, which the frontier
step time needs.

Voxel classes for the information-gain metrics follow REFERENCE.md "Baseline utilities" (Isler
et al. 2016 / Delmerico et al. 2017): occupied p > 0.8, free p < 0.2, unknown in between or
never measured (p = 0.5). These deliberately differ from the map's own state thresholds
(0.25 / 0.75); both are configurable through the utility context. Kernels read the map's
log-odds directly (thresholds converted to log-odds; p and H(p) only for visited voxels), so
no whole-grid array is computed per call.

A utility kernel reads its ``KernelArgs`` by name (``args.logodds``, ``args.free_below``, ...):
a per-ray function (the metric: the ray's traversed flat voxel indices -> its values) run over
every ray by ``ray_values``, the one loop around ``cast`` (``prange`` over chunks of poses x rays,
a scratch buffer per chunk). ``ray_values`` and the per-ray function are inlined (numba IR) into
each metric's two-line kernel, so the kernel is compiled and cached with both and costs no call
per ray (a driver compiled on its own with the function as an argument would be recompiled in
every process: numba's cache cannot key that specialisation). Results are written per ray and summed per pose in a fixed order, so scores are
deterministic. The DDA step is written out once per axis (x, y and z branches of the same shape)
in the casters (``trace_ray`` here, ``mapping.kernels``' integration and ``mapping.traversal``):
a per-axis helper would pass and return the whole traversal state at every voxel of the
innermost loop, so ``duplicates`` lists these on purpose. Counting
distinct voxels (``count_distinct``) runs in parallel over groups of poses instead, each group
with its own bit set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, camera_rotations
from l2s_mj.mapping.sensor_model import logit
from l2s_mj.mapping.traversal import dda_init, max_voxels_per_ray

FREE_BELOW = 0.2
OCCUPIED_ABOVE = 0.8
UNKNOWN, FREE, OCCUPIED = 0, 1, 2
RAYS_PER_CHUNK = 128
LN2 = math.log(2.0)
TARGET_RAYS_ACROSS = 80


def default_stride(spec: CameraSpec) -> int:
    """Stride giving about 80 rays across the image (8 at 640 x 480: 80 x 60 rays)."""
    return max(1, spec.width // TARGET_RAYS_ACROSS)


@dataclass(frozen=True)
class MapArrays:
    """What the caster reads from a map: grid geometry and flat (C-order) log-odds occupancy."""

    origin: np.ndarray
    shape: np.ndarray
    resolution: float
    logodds: np.ndarray
    max_range: float

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))


def map_arrays(voxel_map) -> MapArrays:
    """Grid geometry, flat log-odds (a view) and the sensor model's maximum range of a ``VoxelMap``."""
    grid = voxel_map.grid
    shape = np.asarray(grid.shape, dtype=np.int64).reshape(3)
    logodds = np.ascontiguousarray(voxel_map.logodds, dtype=np.float32).reshape(-1)
    if logodds.size != int(np.prod(shape)):
        raise L2SError(f"map: log-odds has {logodds.size} voxels, grid shape {shape.tolist()} "
                       f"expects {int(np.prod(shape))}")
    return MapArrays(
        origin=np.asarray(grid.origin, dtype=np.float64).reshape(3),
        shape=shape,
        resolution=float(grid.resolution),
        logodds=logodds,
        max_range=float(voxel_map.sensor_model.max_range),
    )


def occlusion_distances(voxel_map, arrays: MapArrays) -> np.ndarray:
    """The map's flat ``occlusion_distance`` (m behind a hit, +inf where none), float32 view."""
    distance = np.ascontiguousarray(voxel_map.occlusion_distance, dtype=np.float32).reshape(-1)
    if distance.size != arrays.size:
        raise L2SError(f"map: occlusion_distance has {distance.size} voxels, the grid {arrays.size}")
    return distance


@dataclass(frozen=True)
class CandidateRays:
    """Rays of K candidate poses: origins [K, 3], rotations [K, 3, 3], camera-frame unit directions [R, 3]."""

    origins: np.ndarray
    rotations: np.ndarray
    directions: np.ndarray

    @property
    def poses(self) -> int:
        return len(self.origins)

    @property
    def per_pose(self) -> int:
        return len(self.directions)


def check_poses(poses) -> np.ndarray:
    """Poses as float64 [K, 6] (x, y, z, yaw, pitch, roll in degrees); anything else -> L2SError."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 6:
        raise L2SError(f"utility: poses must have shape [K, 6] (x, y, z, yaw, pitch, roll), got {list(poses.shape)}")
    if not np.all(np.isfinite(poses)):
        raise L2SError("utility: poses contain NaN or inf")
    return poses


def candidate_rays(poses: np.ndarray, spec: CameraSpec, stride: int) -> CandidateRays:
    """The strided pixel rays of every pose (directions stay in the camera frame)."""
    directions = spec.pixel_directions(stride).reshape(-1, 3)
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    rotations = camera_rotations(poses[:, 3], poses[:, 4], poses[:, 5]).reshape(-1, 3, 3)
    return CandidateRays(np.ascontiguousarray(poses[:, :3]), np.ascontiguousarray(rotations),
                         np.ascontiguousarray(directions))


def max_steps(arrays: MapArrays, max_range: float) -> int:
    """Upper bound on the voxels one ray traverses (scratch buffer length)."""
    return int(min(max_voxels_per_ray(max_range, arrays.resolution), int(arrays.shape.sum()) + 1))


@njit(cache=True, inline="always")
def voxel_class(logodds, free_below, occupied_above):
    """UNKNOWN, FREE or OCCUPIED by the IG-metric thresholds (given in log-odds)."""
    if logodds > occupied_above:
        return OCCUPIED
    if logodds < free_below:
        return FREE
    return UNKNOWN


@njit(cache=True, inline="always")
def occupancy_entropy(logodds):
    """(p, H(p)) of a log-odds value: occupancy probability and binary entropy in nats.

    With a = |L| and e = exp(-a): H = log(1 + e) + a e / (1 + e), one exp and one log1p; a
    voxel never measured (L = 0, most of a map) takes a shortcut.
    """
    if logodds == 0.0:
        return 0.5, LN2
    a = abs(logodds)
    e = math.exp(-a)
    tail = e / (1.0 + e)
    p = 1.0 - tail if logodds >= 0.0 else tail
    return p, math.log1p(e) + a * tail


@njit(cache=True, inline="always")
def entropy_along(logodds, last, p, h):
    """``(logodds, *occupancy_entropy(logodds))``, reusing ``(p, h)`` when ``logodds`` equals
    ``last`` (the previous voxel's value, NaN before the first). Along a ray, runs of voxels share
    one log-odds value (free space at the lower clamp, unknown space at 0), so most voxels skip
    the exp and log1p; the values are the same."""
    if logodds == last:
        return last, p, h
    p, h = occupancy_entropy(logodds)
    return logodds, p, h


@njit(cache=True, inline="always")
def ray_world(origins, rotations, directions, ray):
    """Origin and world direction of flat ray index ``ray`` (pose-major)."""
    per_pose = directions.shape[0]
    k = ray // per_pose
    j = ray - k * per_pose
    cx, cy, cz = directions[j, 0], directions[j, 1], directions[j, 2]
    dx = rotations[k, 0, 0] * cx + rotations[k, 0, 1] * cy + rotations[k, 0, 2] * cz
    dy = rotations[k, 1, 0] * cx + rotations[k, 1, 1] * cy + rotations[k, 1, 2] * cz
    dz = rotations[k, 2, 0] * cx + rotations[k, 2, 1] * cy + rotations[k, 2, 2] * cz
    return origins[k, 0], origins[k, 1], origins[k, 2], dx, dy, dz


@njit(cache=True)
def trace_ray(ox, oy, oz, dx, dy, dz, max_range, grid_origin, resolution, shape, logodds, occupied_above, voxels):
    """Write the flat indices of the voxels the ray traverses into ``voxels``.

    Returns (count, ended_on_occupied). A voxel belongs to the ray if the ray enters it within
    ``max_range`` (the rule of ``mapping.traversal.walk``); the traversal stops after the first
    voxel with log-odds > ``occupied_above`` or where the ray leaves the grid; an origin outside
    the grid gives no voxels. At an exact tie (a ray through a voxel edge or corner) it steps one
    axis at a time, x before y before z.
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    ix, iy, iz, sx, sy, sz, tx, ty, tz, ddx, ddy, ddz = dda_init(ox, oy, oz, dx, dy, dz, grid_origin[0],
                                                                  grid_origin[1], grid_origin[2], resolution)
    if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
        return 0, False
    count = 0
    capacity = voxels.shape[0]
    while count < capacity:
        flat = (ix * ny + iy) * nz + iz
        voxels[count] = flat
        count += 1
        if logodds[flat] > occupied_above:
            return count, True
        if tx <= ty and tx <= tz:
            if tx > max_range:
                break
            ix += sx
            tx += ddx
            if ix < 0 or ix >= nx:
                break
        elif ty <= tz:
            if ty > max_range:
                break
            iy += sy
            ty += ddy
            if iy < 0 or iy >= ny:
                break
        else:
            if tz > max_range:
                break
            iz += sz
            tz += ddz
            if iz < 0 or iz >= nz:
                break
    return count, False


@njit(cache=True, parallel=True)
def _count_class(origins, rotations, directions, max_range, grid_origin, resolution, shape, logodds,
                 free_below, occupied_above, wanted_class, bit_sets, steps):
    """Per pose, count the distinct traversed voxels of ``wanted_class``.

    The poses fall into groups, one per row of ``bit_sets`` (run in parallel); a group owns that
    bit set over the whole grid (flat index = bit index, all clear) and runs its poses one after
    another, clearing the bits a pose set before the next, so the sets are clear again at the end.
    """
    poses = origins.shape[0]
    per_pose = directions.shape[0]
    counts = np.zeros(poses, np.int64)
    groups = bit_sets.shape[0]
    for group in prange(groups):
        bits = bit_sets[group]
        voxels = np.empty(steps, np.int64)
        counted = np.empty(per_pose * steps, np.int64)
        for k in range(group, poses, groups):
            total = 0
            for ray in range(k * per_pose, (k + 1) * per_pose):
                ox, oy, oz, dx, dy, dz = ray_world(origins, rotations, directions, ray)
                count, _ = trace_ray(ox, oy, oz, dx, dy, dz, max_range, grid_origin, resolution, shape, logodds,
                                     occupied_above, voxels)
                for i in range(count):
                    flat = voxels[i]
                    byte = flat >> 3
                    bit = np.uint8(1 << (flat & 7))
                    if (bits[byte] & bit) == 0 and voxel_class(logodds[flat], free_below,
                                                               occupied_above) == wanted_class:
                        bits[byte] |= bit
                        counted[total] = byte
                        total += 1
            counts[k] = total
            for i in range(total):
                bits[counted[i]] = 0
    return counts


def count_distinct(arrays: MapArrays, rays: CandidateRays, max_range: float, free_below: float,
                   occupied_above: float, wanted_class: int) -> np.ndarray:
    """Per pose, the number of distinct traversed voxels of ``wanted_class`` (int64 [K]).

    One bit set over the grid per numba thread, reused pose after pose and call after call (they
    are clear between calls): a new set per call faulted its pages in every time.
    """
    groups = max(1, min(rays.poses, numba.get_num_threads()))
    return _count_class(rays.origins, rays.rotations, rays.directions, float(max_range), arrays.origin,
                        arrays.resolution, arrays.shape, arrays.logodds, logit(free_below), logit(occupied_above),
                        int(wanted_class), _clear_bit_sets(groups, (arrays.size + 7) // 8), max_steps(arrays, max_range))


_BIT_SETS: dict = {}  # bytes per set -> the clear bit sets [groups, bytes] of count_distinct


def _clear_bit_sets(groups: int, size: int) -> np.ndarray:
    """``groups`` clear bit sets of ``size`` bytes (kept for the next call of that size only)."""
    sets = _BIT_SETS.get(size)
    if sets is None or sets.shape[0] < groups:
        _BIT_SETS.clear()
        sets = _BIT_SETS[size] = np.zeros((groups, size), np.uint8)
    return sets[:groups]


class KernelArgs(NamedTuple):
    """What a utility kernel reads, by name (a named tuple: numba passes it into nopython code)."""

    origins: np.ndarray  # float64 [K, 3] candidate positions
    rotations: np.ndarray  # float64 [K, 3, 3] world-from-camera rotations
    directions: np.ndarray  # float64 [R, 3] camera-frame unit ray directions, the same for every pose
    grid_origin: np.ndarray  # float64 [3] world position of voxel (0, 0, 0)'s min corner
    resolution: float  # voxel edge (m)
    shape: np.ndarray  # int64 [3] (nx, ny, nz)
    logodds: np.ndarray  # float32 [nx * ny * nz] the map's log-odds occupancy, flat (C order)
    max_range: float  # ray length (m)
    free_below: float  # the IG-metric free threshold, in log-odds
    occupied_above: float  # the IG-metric occupied threshold, in log-odds


def kernel_args(arrays: MapArrays, rays: CandidateRays, max_range: float, free_below: float,
                occupied_above: float) -> KernelArgs:
    """The named arguments of a utility kernel (the thresholds given as probabilities)."""
    return KernelArgs(rays.origins, rays.rotations, rays.directions, arrays.origin, arrays.resolution, arrays.shape,
                      arrays.logodds, float(max_range), logit(free_below), logit(occupied_above))


@njit(cache=True, inline="always")
def classify(args, flat):
    """UNKNOWN, FREE or OCCUPIED of voxel ``flat`` by the thresholds in ``args``."""
    return voxel_class(args.logodds[flat], args.free_below, args.occupied_above)


@njit(cache=True, inline="always")
def ray_count(args):
    return args.origins.shape[0] * args.directions.shape[0]


@njit(cache=True, inline="always")
def chunk_count(args):
    return (ray_count(args) + RAYS_PER_CHUNK - 1) // RAYS_PER_CHUNK


@njit(cache=True, inline="always")
def chunk_rays(args, chunk):
    """The flat ray indices [start, stop) of one chunk."""
    return chunk * RAYS_PER_CHUNK, min(ray_count(args), (chunk + 1) * RAYS_PER_CHUNK)


@njit(cache=True, inline="always")
def cast(args, ray, voxels):
    """Traverse flat ray ``ray`` of ``kernel_args``; returns (count, ended_on_occupied)."""
    ox, oy, oz, dx, dy, dz = ray_world(args.origins, args.rotations, args.directions, ray)
    return trace_ray(ox, oy, oz, dx, dy, dz, args.max_range, args.grid_origin, args.resolution, args.shape,
                     args.logodds, args.occupied_above, voxels)


@njit(inline="always")  # compiled into each metric's kernel (an @njit(parallel=True) one)
def ray_values(args, steps, ray_value, values, extra):
    """Fill ``values`` (zeros, one row per ray of ``args``) ray by ray: ``ray_value(args, voxels, count,
    ended_on_occupied, values, ray, extra)`` sees the ray's traversed voxels ``voxels[:count]`` (up
    to the first occupied one) and writes ``values[ray]``; ``extra`` is a tuple of what it reads
    beside the map. The rays run in chunks of ``RAYS_PER_CHUNK`` over ``prange``, a scratch of
    ``steps`` voxels per chunk. Returns ``values``."""
    for chunk in prange(chunk_count(args)):
        voxels = np.empty(steps, np.int64)
        start, stop = chunk_rays(args, chunk)
        for ray in range(start, stop):
            count, ended_on_occupied = cast(args, ray, voxels)
            ray_value(args, voxels, count, ended_on_occupied, values, ray, extra)
    return values


def per_pose_sum(per_ray: np.ndarray, rays: CandidateRays) -> np.ndarray:
    """Sum per-ray values [K * R, ...] over each pose's rays -> [K, ...] (fixed order)."""
    return per_ray.reshape(rays.poses, rays.per_pose, *per_ray.shape[1:]).sum(axis=1)


@njit(inline="always")  # compiled into visible_entropy
def _visible_entropy(args, voxels, count, ended_on_occupied, gains, ray, extra):
    (unknown_only,) = extra
    logodds = args.logodds
    visibility = 1.0
    gain = 0.0
    last, p, h = np.nan, 0.0, 0.0
    for i in range(count):
        last, p, h = entropy_along(logodds[voxels[i]], last, p, h)
        if not unknown_only or classify(args, voxels[i]) == UNKNOWN:
            gain += visibility * h
        visibility *= 1.0 - p
    gains[ray] = gain


@njit(cache=True, parallel=True)
def visible_entropy(args, steps, unknown_only):
    """Per ray: the sum over its traversed voxels x_n (only the unknown ones with ``unknown_only``)
    of V(x_n) H(x_n), the visibility V(x_n) = prod_{j<n} (1 - p(x_j)) over every voxel before x_n
    (the OcclusionAware and UnobservedVoxel gains, Isler et al. 2016)."""
    return ray_values(args, steps, _visible_entropy, np.zeros(ray_count(args)), (unknown_only,))
