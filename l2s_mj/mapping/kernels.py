"""numba kernels of the voxel map: ray marking, per-image update, occlusion record, coarse levels.

One image is integrated in passes so that each voxel changes at most once per image:
``mark_rays`` (parallel over rays) writes 1 into a scratch byte per traversed voxel, then 2 into
every end voxel of a ray with a return (a hit wins over a miss), and lists the voxels just
behind each hit; ``apply_marks`` scans the bounding box of the marks in grid order, updates
every marked voxel once, clears the marks and lists the level-1 cells to refresh;
``record_occlusion`` then keeps the minimum distance behind a hit of the voxels still unknown.
``collect_marks`` / ``collect_surface_marks`` read and clear the marks without touching the map. The
parallel pass only stores the same value (1) into shared bytes; every other shared write runs
serially, so results never depend on thread timing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from l2s_mj.mapping.traversal import dda_init, dda_next_axes, strict_first_axis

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


@njit(cache=True, inline="always")
def _extend(ix, iy, iz, sx, sy, sz, tx, ty, tz, dtx, dty, dtz, flat, length, extent, nx, ny, nz,
            flats, distances):
    """Continue a ray past its end voxel for ``extent`` m: voxels and entry distances behind the hit."""
    limit = length + extent
    k = 0
    while k < flats.shape[0]:
        axes, t = dda_next_axes(tx, ty, tz, sx, sy, sz, limit)
        if axes == 0:
            break
        if axes & 1:
            ix += sx
            tx += dtx
            flat += sx * ny * nz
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
        flats[k] = flat
        distances[k] = t - length
        k += 1
    return k


@njit(cache=True)
def _mark_ray(mark, ox, oy, oz, dx, dy, dz, length, hit, gx, gy, gz, resolution, nx, ny, nz,
              extent, behind_flat, behind_distance):
    """Mark one ray's traversed voxels 1 (all but its end voxel).

    Returns (visits, end voxel flat index or -1 when the ray leaves the grid first, last voxel
    inside the grid, voxels listed behind the hit). A crossing strictly first and before the end
    steps directly (branch prediction follows each ray's regular axis pattern); ties (edges,
    corners) and a crossing exactly at the end go to ``dda_next_axes``.
    """
    ix, iy, iz, sx, sy, sz, tx, ty, tz, dtx, dty, dtz = dda_init(
        ox, oy, oz, dx, dy, dz, gx, gy, gz, resolution
    )
    step_x = sx * ny * nz
    step_y = sy * nz
    flat = (ix * ny + iy) * nz + iz
    count = 1
    while True:
        axes = strict_first_axis(tx, ty, tz)
        if axes == 1 and tx < length:
            mark[flat] = 1
            ix += sx
            tx += dtx
            flat += step_x
            if ix < 0 or ix >= nx:
                break
        elif axes == 2 and ty < length:
            mark[flat] = 1
            iy += sy
            ty += dty
            flat += step_y
            if iy < 0 or iy >= ny:
                break
        elif axes == 4 and tz < length:
            mark[flat] = 1
            iz += sz
            tz += dtz
            flat += sz
            if iz < 0 or iz >= nz:
                break
        else:
            axes, t = dda_next_axes(tx, ty, tz, sx, sy, sz, length)
            if axes == 0:
                # The segment ends in the current voxel: a hit there, or nothing for a free ray.
                behind = 0
                if hit:
                    if extent > 0.0:
                        behind = _extend(ix, iy, iz, sx, sy, sz, tx, ty, tz, dtx, dty, dtz, flat,
                                         length, extent, nx, ny, nz, behind_flat, behind_distance)
                    return count, flat, ix, iy, iz, behind
                return count - 1, -1, ix, iy, iz, 0
            mark[flat] = 1
            if axes & 1:
                ix += sx
                tx += dtx
                flat += step_x
            if axes & 2:
                iy += sy
                ty += dty
                flat += step_y
            if axes & 4:
                iz += sz
                tz += dtz
                flat += sz
            if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
                break
        count += 1
    # Left the grid: the last voxel inside lies within the clamped index box of the path.
    return count, -1, min(max(ix, 0), nx - 1), min(max(iy, 0), ny - 1), min(max(iz, 0), nz - 1), 0


@njit(parallel=True, cache=True)
def mark_rays(origin, dirs, ranges, no_return, max_range, grid_origin, resolution, shape, mark,
              end_flat, extent, behind_flat, behind_distance, behind_count):
    """Mark traversed voxels 1 and end voxels of returns 2; returns (valid rays, visits, bbox).

    Each ray with a hit also lists up to ``behind_flat.shape[1]`` voxels within ``extent`` m
    behind its end voxel (row i of ``behind_*``; ProximityCount's occlusion record).
    """
    n = dirs.shape[0]
    nx, ny, nz = shape[0], shape[1], shape[2]
    ox, oy, oz = origin[0], origin[1], origin[2]
    gx, gy, gz = grid_origin[0], grid_origin[1], grid_origin[2]
    ix0 = int(math.floor((ox - gx) / resolution))
    iy0 = int(math.floor((oy - gy) / resolution))
    iz0 = int(math.floor((oz - gz) / resolution))
    valid = 0
    visits = 0
    lo_x, lo_y, lo_z, hi_x, hi_y, hi_z = ix0, iy0, iz0, ix0, iy0, iz0
    for i in prange(n):
        end_flat[i] = -1
        behind_count[i] = 0
        dx, dy, dz, length, hit = _ray_segment(dirs, ranges, no_return, i, max_range)
        last_x, last_y, last_z = ix0, iy0, iz0
        count = 0
        if length >= 0.0:
            valid += 1
            count, end, last_x, last_y, last_z, behind = _mark_ray(
                mark, ox, oy, oz, dx, dy, dz, length, hit, gx, gy, gz, resolution, nx, ny, nz,
                extent, behind_flat[i], behind_distance[i])
            end_flat[i] = end
            behind_count[i] = behind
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


def mark_words(size: int) -> np.ndarray:
    """A zeroed scratch mark array for ``size`` voxels, padded to whole 8-byte words so that the
    scans can also read it as uint64 (``mark.view(np.uint64)``)."""
    return np.zeros(-(-size // 8) * 8, np.uint8)


@njit(cache=True, inline="always")
def _next_marked(mark, words, v, end):
    """The first marked voxel in [v, end), or ``end``: whole zero words are skipped 8 at a time."""
    while v < end:
        if (v & 7) == 0 and v + 8 <= end and words[v >> 3] == 0:
            v += 8
        elif mark[v] != 0:
            return v
        else:
            v += 1
    return end


@njit(cache=True)
def apply_marks(mark, words, box, shape, logodds, counts, states, log_hit, log_miss, log_min, log_max,
                log_free, log_occupied, max_count, cell_flags, out_flat, out_hit, out_cells):
    """Update every marked voxel of the box once (hit or miss, count + 1), clear marks, list them.

    Also lists (once each, flagged in ``cell_flags``) the level-1 cells holding updated voxels.
    Returns (voxels, cells). ``words`` is ``mark`` as uint64 (``mark_words``). The update is
    written without branches (clamp by min/max, the state from the two threshold tests, which
    the sensor model keeps apart), so only the scan's own tests branch.
    """
    ny, nz = shape[1], shape[2]
    cy_size, cz_size = cell_flags.shape[1], cell_flags.shape[2]
    hit_step = np.float32(log_hit)
    miss_step = np.float32(log_miss)
    lowest = np.float32(log_min)
    highest = np.float32(log_max)
    free_below = np.float32(log_free)
    occupied_above = np.float32(log_occupied)
    k = 0
    n_cells = 0
    for ix in range(box[0], box[3] + 1):
        cx = ix >> 1
        for iy in range(box[1], box[4] + 1):
            cy = iy >> 1
            row = (ix * ny + iy) * nz
            end = row + box[5] + 1
            v = row + box[2]
            while v < end:
                if (v & 7) == 0 and v + 8 <= end and words[v >> 3] == 0:
                    v += 8
                    continue
                m = mark[v]
                if m != 0:
                    mark[v] = 0
                    hit = m == 2
                    value = min(max(logodds[v] + (hit_step if hit else miss_step), lowest), highest)
                    logodds[v] = value
                    count = counts[v]
                    counts[v] = count + (count < max_count)
                    states[v] = (value < free_below) * FREE + (value > occupied_above) * OCCUPIED
                    cz = (v - row) >> 1
                    if cell_flags[cx, cy, cz] == 0:
                        cell_flags[cx, cy, cz] = 1
                        out_cells[n_cells] = (cx * cy_size + cy) * cz_size + cz
                        n_cells += 1
                    out_flat[k] = v
                    out_hit[k] = hit
                    k += 1
                v += 1
    return k, n_cells


@njit(cache=True)
def collect_marks(mark, words, box, shape, out_flat, out_hit):
    """List and clear the marked voxels of the box (grid order)."""
    ny, nz = shape[1], shape[2]
    k = 0
    for ix in range(box[0], box[3] + 1):
        for iy in range(box[1], box[4] + 1):
            row = (ix * ny + iy) * nz
            end = row + box[5] + 1
            v = _next_marked(mark, words, row + box[2], end)
            while v < end:
                out_hit[k] = mark[v] == 2
                mark[v] = 0
                out_flat[k] = v
                k += 1
                v = _next_marked(mark, words, v + 1, end)
    return k


@njit(cache=True)
def collect_surface_marks(mark, words, box, shape, surface, out):
    """Clear the marks of the box; list the marked surface voxels in ``out`` (ascending flat
    index); returns how many."""
    ny, nz = shape[1], shape[2]
    k = 0
    for ix in range(box[0], box[3] + 1):
        for iy in range(box[1], box[4] + 1):
            row = (ix * ny + iy) * nz
            end = row + box[5] + 1
            v = _next_marked(mark, words, row + box[2], end)
            while v < end:
                mark[v] = 0
                if surface[v]:
                    out[k] = v
                    k += 1
                v = _next_marked(mark, words, v + 1, end)
    return k


@njit(cache=True)
def observed_terms(flat, counts, table, out):
    """out[i] = table[counts[flat[i]]] (ObsSurf's terms); False if an index lies outside ``counts``."""
    size = counts.shape[0]
    for i in range(flat.shape[0]):
        v = flat[i]
        if v < 0 or v >= size:
            return False
        out[i] = table[counts[v]]
    return True


@njit(cache=True)
def positive_voxels(logodds):
    """Ascending flat indices of the voxels with log-odds > 0 (``np.flatnonzero(logodds > 0)``
    without its grid-sized temporary: two passes over the map, no large allocation)."""
    n = 0
    for v in range(logodds.shape[0]):
        if logodds[v] > 0:
            n += 1
    out = np.empty(n, np.int64)
    k = 0
    for v in range(logodds.shape[0]):
        if logodds[v] > 0:
            out[k] = v
            k += 1
    return out


@njit(cache=True)
def count_terms(counts, table, out):
    """out[i] = table[counts[i]] (ObsSurf's terms from counts kept in surface order)."""
    for i in range(counts.shape[0]):
        out[i] = table[counts[i]]


@njit(cache=True)
def update_surface_counts(flat, surface, counts, surface_counts):
    """surface_counts[q] = counts[surface[q]] for every voxel of ``flat`` that is a surface voxel;
    ``flat`` and ``surface`` ascending (``surface`` strictly): one galloping merge."""
    n = surface.shape[0]
    q = 0
    for f in flat:
        if q >= n:
            break
        if surface[q] < f:
            lo = q
            step = 1
            hi = lo + step
            while hi < n and surface[hi] < f:
                lo = hi
                step *= 2
                hi = lo + step
            hi = min(hi, n)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if surface[mid] < f:
                    lo = mid
                else:
                    hi = mid
            q = hi
        if q < n and surface[q] == f:
            surface_counts[q] = counts[f]


@njit(cache=True)
def footprint_gain(flat, counts, u_table, max_count):
    """The ObsSurf increase one more observation of the voxels ``flat`` would give (summed in
    their order)."""
    gain = 0.0
    for v in flat:
        n = counts[v]
        gain += u_table[n] - u_table[min(n + 1, max_count)]
    return gain


@njit(cache=True)
def record_occlusion(behind_flat, behind_distance, behind_count, states, occlusion):
    """Unknown voxels behind hits keep their minimum distance to the hit (serial: deterministic)."""
    for i in range(behind_count.shape[0]):
        for j in range(behind_count[i]):
            v = behind_flat[i, j]
            if states[v] == UNKNOWN and behind_distance[i, j] < occlusion[v]:
                occlusion[v] = behind_distance[i, j]


@njit(cache=True)
def _voxel_weight(c, size, n):
    return min(size, n - c * size)


@njit(cache=True)
def refresh_level_one(cells, logodds, counts, shape, u_table, use_max, occ, unc, flags):
    """Recompute the listed level-1 cells (2^3 voxels each) and clear their flags."""
    ny, nz = shape[1], shape[2]
    my, mz = occ.shape[1], occ.shape[2]
    occ_flat = occ.reshape(-1)
    unc_flat = unc.reshape(-1)
    flags_flat = flags.reshape(-1)
    for j in range(cells.shape[0]):
        c = cells[j]
        cx = c // (my * mz)
        cy = (c // mz) % my
        cz = c % mz
        occ_acc = 0.0
        unc_acc = 0.0
        n = 0
        for ix in range(2 * cx, min(2 * cx + 2, shape[0])):
            for iy in range(2 * cy, min(2 * cy + 2, ny)):
                for iz in range(2 * cz, min(2 * cz + 2, nz)):
                    v = (ix * ny + iy) * nz + iz
                    p = 1.0 / (1.0 + math.exp(-np.float64(logodds[v])))
                    occ_acc = max(occ_acc, p) if use_max else occ_acc + p
                    unc_acc += u_table[counts[v]]
                    n += 1
        occ_flat[c] = occ_acc if use_max else occ_acc / n
        unc_flat[c] = unc_acc / n
        flags_flat[c] = 0


@njit(cache=True)
def parent_cells(cells, child_shape, parent_flags, out):
    """List (once each) the parent cells of the listed child cells; returns their count."""
    ky, kz = child_shape[1], child_shape[2]
    py, pz = parent_flags.shape[1], parent_flags.shape[2]
    flags_flat = parent_flags.reshape(-1)
    n = 0
    for j in range(cells.shape[0]):
        c = cells[j]
        parent = (((c // (ky * kz)) >> 1) * py + (((c // kz) % ky) >> 1)) * pz + ((c % kz) >> 1)
        if flags_flat[parent] == 0:
            flags_flat[parent] = 1
            out[n] = parent
            n += 1
    return n


@njit(cache=True)
def refresh_coarser(cells, level, shape, use_max, child_occ, child_unc, occ, unc, flags):
    """Recompute the listed cells of ``level`` from ``level - 1`` (voxel-count weighted), clear flags."""
    child_size = 1 << (level - 1)
    my, mz = occ.shape[1], occ.shape[2]
    kx, ky, kz = child_occ.shape[0], child_occ.shape[1], child_occ.shape[2]
    occ_flat = occ.reshape(-1)
    unc_flat = unc.reshape(-1)
    flags_flat = flags.reshape(-1)
    for j in range(cells.shape[0]):
        c = cells[j]
        cx = c // (my * mz)
        cy = (c // mz) % my
        cz = c % mz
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
        occ_flat[c] = occ_acc if use_max else occ_acc / total
        unc_flat[c] = unc_acc / total
        flags_flat[c] = 0


@njit(cache=True)
def _corner(occ, unc, x, y, z, outside_occ, outside_unc):
    if 0 <= x < occ.shape[0] and 0 <= y < occ.shape[1] and 0 <= z < occ.shape[2]:
        return np.float64(occ[x, y, z]), np.float64(unc[x, y, z])
    return outside_occ, outside_unc


@njit(cache=True)
def _trilinear_pair(occ, unc, fx, fy, fz, outside_occ, outside_unc):
    """Trilinear occupancy and uncertainty at continuous cell coordinates (cell centres at integers)."""
    x0 = int(math.floor(fx))
    y0 = int(math.floor(fy))
    z0 = int(math.floor(fz))
    ax = fx - x0
    ay = fy - y0
    az = fz - z0
    bx = 1.0 - ax
    by = 1.0 - ay
    bz = 1.0 - az
    if 0 <= x0 and x0 + 1 < occ.shape[0] and 0 <= y0 and y0 + 1 < occ.shape[1] and 0 <= z0 \
            and z0 + 1 < occ.shape[2]:
        o = (bx * (by * (bz * occ[x0, y0, z0] + az * occ[x0, y0, z0 + 1])
                   + ay * (bz * occ[x0, y0 + 1, z0] + az * occ[x0, y0 + 1, z0 + 1]))
             + ax * (by * (bz * occ[x0 + 1, y0, z0] + az * occ[x0 + 1, y0, z0 + 1])
                     + ay * (bz * occ[x0 + 1, y0 + 1, z0] + az * occ[x0 + 1, y0 + 1, z0 + 1])))
        u = (bx * (by * (bz * unc[x0, y0, z0] + az * unc[x0, y0, z0 + 1])
                   + ay * (bz * unc[x0, y0 + 1, z0] + az * unc[x0, y0 + 1, z0 + 1]))
             + ax * (by * (bz * unc[x0 + 1, y0, z0] + az * unc[x0 + 1, y0, z0 + 1])
                     + ay * (bz * unc[x0 + 1, y0 + 1, z0] + az * unc[x0 + 1, y0 + 1, z0 + 1])))
        return o, u
    o = 0.0
    u = 0.0
    for cx in range(2):
        wx = ax if cx else bx
        for cy in range(2):
            wy = ay if cy else by
            for cz in range(2):
                w = wx * wy * (az if cz else bz)
                co, cu = _corner(occ, unc, x0 + cx, y0 + cy, z0 + cz, outside_occ, outside_unc)
                o += w * co
                u += w * cu
    return o, u


@njit(parallel=True, cache=True)
def sample_level(occ, unc, grid_origin, cell, centers, axes, offsets, outside_occ, outside_unc,
                 out, channel):
    """Trilinear samples of one level at ``centers[k] + axes[k] @ offsets[s]`` -> out[k, c, s]."""
    n_poses = centers.shape[0]
    n_samples = offsets.shape[0]
    inv = 1.0 / cell
    for k in prange(n_poses):
        cx = (centers[k, 0] - grid_origin[0]) * inv - 0.5
        cy = (centers[k, 1] - grid_origin[1]) * inv - 0.5
        cz = (centers[k, 2] - grid_origin[2]) * inv - 0.5
        a00, a01, a02 = axes[k, 0, 0] * inv, axes[k, 0, 1] * inv, axes[k, 0, 2] * inv
        a10, a11, a12 = axes[k, 1, 0] * inv, axes[k, 1, 1] * inv, axes[k, 1, 2] * inv
        a20, a21, a22 = axes[k, 2, 0] * inv, axes[k, 2, 1] * inv, axes[k, 2, 2] * inv
        for s in range(n_samples):
            wx, wy, wz = offsets[s, 0], offsets[s, 1], offsets[s, 2]
            o, u = _trilinear_pair(occ, unc, cx + a00 * wx + a01 * wy + a02 * wz,
                                   cy + a10 * wx + a11 * wy + a12 * wz,
                                   cz + a20 * wx + a21 * wy + a22 * wz, outside_occ, outside_unc)
            out[k, channel, s] = o
            out[k, channel + 1, s] = u


@njit(cache=True, inline="always")
def box_collides(i0, j0, k0, i1, j1, k1, states, free):
    """Whether the voxel index box [i0..i1, j0..j1, k0..k1] (inclusive) leaves the grid or holds a
    voxel whose state is not ``free``."""
    if i0 < 0 or j0 < 0 or k0 < 0 or i1 >= states.shape[0] or j1 >= states.shape[1] or k1 >= states.shape[2]:
        return True
    for ix in range(i0, i1 + 1):
        for iy in range(j0, j1 + 1):
            for iz in range(k0, k1 + 1):
                if states[ix, iy, iz] != free:
                    return True
    return False


@njit(cache=True)
def boxes_collide(lo, hi, states, free):
    """Whether each voxel index box [lo, hi] (inclusive) leaves the grid or holds a voxel whose
    state is not ``free`` (the map's states, or a solid occupancy grid as uint8 with free = 0)."""
    result = np.zeros(lo.shape[0], np.bool_)
    for k in range(lo.shape[0]):
        result[k] = box_collides(lo[k, 0], lo[k, 1], lo[k, 2], hi[k, 0], hi[k, 1], hi[k, 2], states, free)
    return result
