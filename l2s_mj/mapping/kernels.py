"""numba kernels of the voxel map: ray marking, per-image update, occlusion record, coarse levels.

One image is integrated in passes so that each voxel changes at most once per image:
``mark_rays`` (parallel over rays) writes 1 into a scratch byte per traversed voxel, then 2 into
every end voxel of a ray with a return (a hit wins over a miss); ``apply_marks`` scans the
bounding box of the marks in grid order, updates every marked voxel once and clears the marks.
``collect_marks`` / ``collect_gain`` read and clear the marks without touching the map.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from l2s_mj.mapping.traversal import dda_init, dda_next_axes, walk

UNKNOWN = 0
FREE = 1
OCCUPIED = 2


@njit(cache=True)
def _ray_segment(dirs, ranges, no_return, i, max_range):
    """(unit direction, segment length, has hit); length < 0 marks a dropped ray."""
    dx = np.float64(dirs[i, 0])
    dy = np.float64(dirs[i, 1])
    dz = np.float64(dirs[i, 2])
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    if not (norm > 0.0 and math.isfinite(norm)):
        return 0.0, 0.0, 0.0, -1.0, False
    dx /= norm
    dy /= norm
    dz /= norm
    if no_return[i]:
        return dx, dy, dz, max_range, False
    r = np.float64(ranges[i])
    if not (math.isfinite(r) and r > 0.0):
        return dx, dy, dz, -1.0, False
    if r > max_range:
        return dx, dy, dz, max_range, False
    return dx, dy, dz, r, True


@njit(parallel=True, cache=True)
def mark_rays(origin, dirs, ranges, no_return, max_range, grid_origin, resolution, shape, mark,
              end_flat):
    """Mark traversed voxels 1 and end voxels of returns 2; returns (valid rays, visits, bbox)."""
    n = dirs.shape[0]
    nx, ny, nz = shape[0], shape[1], shape[2]
    ox, oy, oz = origin[0], origin[1], origin[2]
    gx, gy, gz = grid_origin[0], grid_origin[1], grid_origin[2]
    stride_x = ny * nz
    ix0 = int(math.floor((ox - gx) / resolution))
    iy0 = int(math.floor((oy - gy) / resolution))
    iz0 = int(math.floor((oz - gz) / resolution))
    valid = 0
    visits = 0
    lo_x, lo_y, lo_z, hi_x, hi_y, hi_z = ix0, iy0, iz0, ix0, iy0, iz0
    for i in prange(n):
        end_flat[i] = -1
        dx, dy, dz, length, hit = _ray_segment(dirs, ranges, no_return, i, max_range)
        last_x, last_y, last_z = ix0, iy0, iz0
        count = 0
        if length >= 0.0:
            valid += 1
            ix, iy, iz, sx, sy, sz, tx, ty, tz, dtx, dty, dtz = dda_init(
                ox, oy, oz, dx, dy, dz, gx, gy, gz, resolution
            )
            flat = (ix * ny + iy) * nz + iz
            while True:
                count += 1
                last_x, last_y, last_z = ix, iy, iz
                axes, t = dda_next_axes(tx, ty, tz, sx, sy, sz, length)
                if axes == 0:
                    if hit:
                        end_flat[i] = flat
                    else:
                        count -= 1
                    break
                mark[flat] = 1
                if axes & 1:
                    ix += sx
                    tx += dtx
                    flat += sx * stride_x
                if axes & 2:
                    iy += sy
                    ty += dty
                    flat += sy * nz
                if axes & 4:
                    iz += sz
                    tz += dtz
                    flat += sz
                if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
                    break
        visits += count
        lo_x = min(lo_x, last_x)
        lo_y = min(lo_y, last_y)
        lo_z = min(lo_z, last_z)
        hi_x = max(hi_x, last_x)
        hi_y = max(hi_y, last_y)
        hi_z = max(hi_z, last_z)
    for i in range(n):
        if end_flat[i] >= 0:
            mark[end_flat[i]] = 2
    return valid, visits, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z


@njit(cache=True)
def apply_marks(mark, box, shape, logodds, counts, states, log_hit, log_miss, log_min, log_max,
                log_free, log_occupied, max_count, dirty, block_shift, out_flat, out_hit):
    """Update every marked voxel of the box once (hit or miss, count + 1), clear marks, list them."""
    ny, nz = shape[1], shape[2]
    k = 0
    for ix in range(box[0], box[3] + 1):
        for iy in range(box[1], box[4] + 1):
            row = (ix * ny + iy) * nz
            for iz in range(box[2], box[5] + 1):
                v = row + iz
                m = mark[v]
                if m == 0:
                    continue
                mark[v] = 0
                value = logodds[v] + (log_hit if m == 2 else log_miss)
                if value < log_min:
                    value = log_min
                elif value > log_max:
                    value = log_max
                logodds[v] = value
                if counts[v] < max_count:
                    counts[v] += 1
                if value < log_free:
                    states[v] = FREE
                elif value > log_occupied:
                    states[v] = OCCUPIED
                else:
                    states[v] = UNKNOWN
                dirty[ix >> block_shift, iy >> block_shift, iz >> block_shift] = 1
                out_flat[k] = v
                out_hit[k] = m == 2
                k += 1
    return k


@njit(cache=True)
def collect_marks(mark, box, shape, out_flat, out_hit):
    """List and clear the marked voxels of the box (grid order)."""
    ny, nz = shape[1], shape[2]
    k = 0
    for ix in range(box[0], box[3] + 1):
        for iy in range(box[1], box[4] + 1):
            row = (ix * ny + iy) * nz
            for iz in range(box[2], box[5] + 1):
                v = row + iz
                m = mark[v]
                if m != 0:
                    mark[v] = 0
                    out_flat[k] = v
                    out_hit[k] = m == 2
                    k += 1
    return k


@njit(cache=True)
def collect_gain(mark, box, shape, counts, surface, u_table, max_count):
    """Clear the marks of the box; return the ObsSurf increase one more observation would give."""
    ny, nz = shape[1], shape[2]
    gain = 0.0
    for ix in range(box[0], box[3] + 1):
        for iy in range(box[1], box[4] + 1):
            row = (ix * ny + iy) * nz
            for iz in range(box[2], box[5] + 1):
                v = row + iz
                if mark[v] != 0:
                    mark[v] = 0
                    if surface[v]:
                        n = counts[v]
                        gain += u_table[n] - u_table[min(n + 1, max_count)]
    return gain


@njit(cache=True)
def record_occlusion(origin, dirs, ranges, no_return, max_range, extent, grid_origin, resolution,
                     shape, end_flat, states, occlusion):
    """Behind each hit, unknown voxels within ``extent`` keep their minimum distance to the hit."""
    buffer_size = 3 * int(math.ceil(extent / resolution)) + 4
    flats = np.empty(buffer_size, np.int64)
    ts = np.empty(buffer_size, np.float64)
    for i in range(dirs.shape[0]):
        e = end_flat[i]
        if e < 0:
            continue
        dx, dy, dz, length, hit = _ray_segment(dirs, ranges, no_return, i, max_range)
        hx = origin[0] + dx * length
        hy = origin[1] + dy * length
        hz = origin[2] + dz * length
        count = walk(hx, hy, hz, dx, dy, dz, extent, grid_origin[0], grid_origin[1],
                     grid_origin[2], resolution, shape[0], shape[1], shape[2], flats, ts)
        for j in range(1, count):
            v = flats[j]
            if v != e and states[v] == UNKNOWN and ts[j] < occlusion[v]:
                occlusion[v] = ts[j]


@njit(cache=True)
def _voxel_weight(c, size, n):
    return min(size, n - c * size)


@njit(parallel=True, cache=True)
def refresh_level_one(blocks, block_size, logodds, counts, shape, u_table, use_max, occ, unc):
    """Recompute level-1 cells (2^3 voxels) inside the given coarse blocks."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    cells = block_size // 2
    mx, my, mz = occ.shape[0], occ.shape[1], occ.shape[2]
    for b in prange(blocks.shape[0]):
        for cx in range(blocks[b, 0] * cells, min((blocks[b, 0] + 1) * cells, mx)):
            for cy in range(blocks[b, 1] * cells, min((blocks[b, 1] + 1) * cells, my)):
                for cz in range(blocks[b, 2] * cells, min((blocks[b, 2] + 1) * cells, mz)):
                    occ_acc = 0.0
                    unc_acc = 0.0
                    n = 0
                    for ix in range(2 * cx, min(2 * cx + 2, nx)):
                        for iy in range(2 * cy, min(2 * cy + 2, ny)):
                            for iz in range(2 * cz, min(2 * cz + 2, nz)):
                                v = (ix * ny + iy) * nz + iz
                                p = 1.0 / (1.0 + math.exp(-np.float64(logodds[v])))
                                occ_acc = max(occ_acc, p) if use_max else occ_acc + p
                                unc_acc += u_table[counts[v]]
                                n += 1
                    occ[cx, cy, cz] = occ_acc if use_max else occ_acc / n
                    unc[cx, cy, cz] = unc_acc / n


@njit(parallel=True, cache=True)
def refresh_coarser(blocks, block_size, level, shape, use_max, child_occ, child_unc, occ, unc):
    """Recompute level ``level`` cells inside the coarse blocks from level ``level - 1``."""
    child_size = 1 << (level - 1)
    cells = block_size >> level
    mx, my, mz = occ.shape[0], occ.shape[1], occ.shape[2]
    kx, ky, kz = child_occ.shape[0], child_occ.shape[1], child_occ.shape[2]
    for b in prange(blocks.shape[0]):
        for cx in range(blocks[b, 0] * cells, min((blocks[b, 0] + 1) * cells, mx)):
            for cy in range(blocks[b, 1] * cells, min((blocks[b, 1] + 1) * cells, my)):
                for cz in range(blocks[b, 2] * cells, min((blocks[b, 2] + 1) * cells, mz)):
                    occ_acc = 0.0
                    unc_acc = 0.0
                    total = 0.0
                    for jx in range(2 * cx, min(2 * cx + 2, kx)):
                        wx = _voxel_weight(jx, child_size, shape[0])
                        for jy in range(2 * cy, min(2 * cy + 2, ky)):
                            wy = _voxel_weight(jy, child_size, shape[1])
                            for jz in range(2 * cz, min(2 * cz + 2, kz)):
                                w = np.float64(wx * wy * _voxel_weight(jz, child_size, shape[2]))
                                p = np.float64(child_occ[jx, jy, jz])
                                occ_acc = max(occ_acc, p) if use_max else occ_acc + w * p
                                unc_acc += w * child_unc[jx, jy, jz]
                                total += w
                    occ[cx, cy, cz] = occ_acc if use_max else occ_acc / total
                    unc[cx, cy, cz] = unc_acc / total


@njit(cache=True)
def _trilinear(volume, outside, fx, fy, fz):
    nx, ny, nz = volume.shape[0], volume.shape[1], volume.shape[2]
    x0 = int(math.floor(fx))
    y0 = int(math.floor(fy))
    z0 = int(math.floor(fz))
    ax = fx - x0
    ay = fy - y0
    az = fz - z0
    total = 0.0
    for cx in range(2):
        wx = ax if cx else 1.0 - ax
        x = x0 + cx
        for cy in range(2):
            wy = ay if cy else 1.0 - ay
            y = y0 + cy
            for cz in range(2):
                wz = az if cz else 1.0 - az
                z = z0 + cz
                if 0 <= x < nx and 0 <= y < ny and 0 <= z < nz:
                    value = np.float64(volume[x, y, z])
                else:
                    value = outside
                total += wx * wy * wz * value
    return total


@njit(parallel=True, cache=True)
def sample_level(occ, unc, grid_origin, cell, centers, axes, offsets, outside_occ, outside_unc,
                 out, channel):
    """Trilinear samples of one level at ``centers[k] + axes[k] @ offsets[s]`` -> out[k, c, s]."""
    n_poses = centers.shape[0]
    n_samples = offsets.shape[0]
    for job in prange(n_poses * n_samples):
        k = job // n_samples
        s = job % n_samples
        fx = -0.5
        fy = -0.5
        fz = -0.5
        px = centers[k, 0] + axes[k, 0, 0] * offsets[s, 0] + axes[k, 0, 1] * offsets[s, 1] \
            + axes[k, 0, 2] * offsets[s, 2]
        py = centers[k, 1] + axes[k, 1, 0] * offsets[s, 0] + axes[k, 1, 1] * offsets[s, 1] \
            + axes[k, 1, 2] * offsets[s, 2]
        pz = centers[k, 2] + axes[k, 2, 0] * offsets[s, 0] + axes[k, 2, 1] * offsets[s, 1] \
            + axes[k, 2, 2] * offsets[s, 2]
        fx += (px - grid_origin[0]) / cell
        fy += (py - grid_origin[1]) / cell
        fz += (pz - grid_origin[2]) / cell
        out[k, channel, s] = _trilinear(occ, outside_occ, fx, fy, fz)
        out[k, channel + 1, s] = _trilinear(unc, outside_unc, fx, fy, fz)


@njit(parallel=True, cache=True)
def boxes_collide(lo, hi, states):
    """Whether each voxel index box [lo, hi] (inclusive) leaves the grid or holds a non-free voxel."""
    nx, ny, nz = states.shape[0], states.shape[1], states.shape[2]
    k_total = lo.shape[0]
    result = np.zeros(k_total, np.bool_)
    for k in prange(k_total):
        if lo[k, 0] < 0 or lo[k, 1] < 0 or lo[k, 2] < 0 or hi[k, 0] >= nx or hi[k, 1] >= ny \
                or hi[k, 2] >= nz:
            result[k] = True
            continue
        hit = False
        for ix in range(lo[k, 0], hi[k, 0] + 1):
            for iy in range(lo[k, 1], hi[k, 1] + 1):
                for iz in range(lo[k, 2], hi[k, 2] + 1):
                    if states[ix, iy, iz] != FREE:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                break
        result[k] = hit
    return result
