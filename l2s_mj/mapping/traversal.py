"""Exact voxel traversal of a ray segment (Amanatides & Woo 3D DDA), numba kernels.

The segment runs from an origin inside the grid along a unit direction for ``length`` metres
(end point included). Voxels are half-open boxes (see ``grid.py``), and the traversal visits
exactly the voxels that contain some point of the segment, in order: ties (a segment through an
edge or a corner) are resolved the half-open way, so a crossing in the positive direction
happens at the boundary and a crossing in the negative direction just after it. The traversal
stops where the segment ends or leaves the grid.

Reusable pieces (grid geometry as ``grid_origin`` float64 [3], ``resolution``, ``shape`` int64 [3]):
- ``dda_init(ox, oy, oz, dx, dy, dz, gx, gy, gz, resolution)`` -> the start state
  ``(ix, iy, iz, sx, sy, sz, tx, ty, tz, dtx, dty, dtz)``;
- ``dda_next_axes(tx, ty, tz, sx, sy, sz, length)`` -> ``(axes, t)``: a bit mask of the axes
  to step (1 x, 2 y, 4 z; 0 = the segment ends in the current voxel) and the entry distance of
  the next voxel;
- ``strict_first_axis(tx, ty, tz)``: the fast path, the one axis crossing strictly first (0 on
  a tie; then, or when that crossing is not before the end, use ``dda_next_axes``);
- ``traverse_ray(origin, direction, length, grid_origin, resolution, shape, out_flat, out_t)``
  fills flat voxel indices and entry distances (metres from the origin) and returns their count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def dda_init(ox, oy, oz, dx, dy, dz, gx, gy, gz, resolution):
    """Start voxel, step signs, first boundary distances and per-voxel distances along each axis."""
    qx = (ox - gx) / resolution
    qy = (oy - gy) / resolution
    qz = (oz - gz) / resolution
    ix = int(math.floor(qx))
    iy = int(math.floor(qy))
    iz = int(math.floor(qz))
    sx, tx, dtx = _axis_start(qx, ix, dx, resolution)
    sy, ty, dty = _axis_start(qy, iy, dy, resolution)
    sz, tz, dtz = _axis_start(qz, iz, dz, resolution)
    return ix, iy, iz, sx, sy, sz, tx, ty, tz, dtx, dty, dtz


@njit(cache=True)
def _axis_start(q, i, d, resolution):
    if d > 0.0:
        return 1, (i + 1.0 - q) * resolution / d, resolution / d
    if d < 0.0:
        return -1, (i - q) * resolution / d, -resolution / d
    return 0, np.inf, np.inf


@njit(cache=True)
def dda_next_axes(tx, ty, tz, sx, sy, sz, length):
    """Axes (bit mask) crossed next within the segment and the distance of that crossing."""
    t = min(tx, min(ty, tz))
    if t > length:
        return 0, t
    positive = 0
    negative = 0
    if tx == t:
        if sx > 0:
            positive |= 1
        else:
            negative |= 1
    if ty == t:
        if sy > 0:
            positive |= 2
        else:
            negative |= 2
    if tz == t:
        if sz > 0:
            positive |= 4
        else:
            negative |= 4
    if positive:
        return positive, t
    if t < length:
        return negative, t
    return 0, t


@njit(cache=True)
def strict_first_axis(tx, ty, tz):
    """The axis (1 x, 2 y, 4 z) whose boundary comes strictly first, or 0 on a tie."""
    if tx < ty:
        if tx < tz:
            return 1
        if tz < tx:
            return 4
    elif ty < tx:
        if ty < tz:
            return 2
        if tz < ty:
            return 4
    elif tz < tx:
        return 4
    return 0


@njit(cache=True)
def walk(ox, oy, oz, dx, dy, dz, length, gx, gy, gz, resolution, nx, ny, nz, out_flat, out_t):
    """Scalar-argument traversal; see ``traverse_ray``."""
    ix, iy, iz, sx, sy, sz, tx, ty, tz, dtx, dty, dtz = dda_init(
        ox, oy, oz, dx, dy, dz, gx, gy, gz, resolution
    )
    if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
        return 0
    count = 0
    t_enter = 0.0
    capacity = out_flat.shape[0]
    while count < capacity:
        out_flat[count] = (ix * ny + iy) * nz + iz
        out_t[count] = t_enter
        count += 1
        # A single axis crossing strictly before the end steps directly; ties and a crossing
        # exactly at the end follow the half-open rules of dda_next_axes.
        axes = strict_first_axis(tx, ty, tz)
        t = tx if axes == 1 else (ty if axes == 2 else tz)
        if axes == 0 or t >= length:
            axes, t = dda_next_axes(tx, ty, tz, sx, sy, sz, length)
            if axes == 0:
                break
        if axes & 1:
            ix += sx
            tx += dtx
        if axes & 2:
            iy += sy
            ty += dty
        if axes & 4:
            iz += sz
            tz += dtz
        if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
            break
        t_enter = t
    return count


@njit(cache=True)
def traverse_ray(origin, direction, length, grid_origin, resolution, shape, out_flat, out_t):
    """Visit the voxels of one segment; returns how many were written (at most len(out_flat))."""
    return walk(
        origin[0], origin[1], origin[2], direction[0], direction[1], direction[2], length,
        grid_origin[0], grid_origin[1], grid_origin[2], resolution,
        shape[0], shape[1], shape[2], out_flat, out_t,
    )


def max_voxels_per_ray(length: float, resolution: float) -> int:
    """An upper bound on the voxels one segment of ``length`` visits (buffer size)."""
    return 3 * int(math.ceil(length / resolution)) + 4
