"""Ground-truth voxels: exact triangle-box overlap (separating axis test) and solid fill.

Voxel (i, j, k) covers the half-open box ``origin + [i, i+1) * r`` per axis; a surface lying
exactly on a voxel boundary belongs to the voxel above it (triangles are nudged by 1e-6 m).
"""

from __future__ import annotations

import numba
import numpy as np
from scipy import ndimage

NUDGE = 1e-6


@numba.njit(cache=True, inline="always")
def _separated(p0, p1, p2, radius):
    return min(p0, p1, p2) > radius or max(p0, p1, p2) < -radius


@numba.njit(cache=True, inline="always")
def _edge_axes_separate(ex, ey, ez, v0, v1, v2, h):
    """The three tests of edge (ex, ey, ez) crossed with the box axes x, y, z."""
    # x cross e = (0, -ez, ey)
    if _separated(-ez * v0[1] + ey * v0[2], -ez * v1[1] + ey * v1[2], -ez * v2[1] + ey * v2[2],
                  h * (abs(ez) + abs(ey))):
        return True
    # y cross e = (ez, 0, -ex)
    if _separated(ez * v0[0] - ex * v0[2], ez * v1[0] - ex * v1[2], ez * v2[0] - ex * v2[2],
                  h * (abs(ez) + abs(ex))):
        return True
    # z cross e = (-ey, ex, 0)
    return _separated(-ey * v0[0] + ex * v0[1], -ey * v1[0] + ex * v1[1], -ey * v2[0] + ex * v2[1],
                      h * (abs(ey) + abs(ex)))


@numba.njit(cache=True)
def _triangle_box_overlap(v0, v1, v2, h):
    """Akenine-Moeller separating axis test: triangle (box-centred coordinates) vs cube of half-size h."""
    for a in range(3):
        if _separated(v0[a], v1[a], v2[a], h):
            return False
    e0 = v1 - v0
    e1 = v2 - v1
    e2 = v0 - v2
    if _edge_axes_separate(e0[0], e0[1], e0[2], v0, v1, v2, h):
        return False
    if _edge_axes_separate(e1[0], e1[1], e1[2], v0, v1, v2, h):
        return False
    if _edge_axes_separate(e2[0], e2[1], e2[2], v0, v1, v2, h):
        return False
    nx = e0[1] * e1[2] - e0[2] * e1[1]
    ny = e0[2] * e1[0] - e0[0] * e1[2]
    nz = e0[0] * e1[1] - e0[1] * e1[0]
    d = nx * v0[0] + ny * v0[1] + nz * v0[2]
    return abs(d) <= h * (abs(nx) + abs(ny) + abs(nz))


@numba.njit(cache=True)
def _mark_range(tris, start, stop, origin, r, grid):
    """Mark the voxels that triangles ``start:stop`` intersect (serial)."""
    nx, ny, nz = grid.shape
    h = 0.5 * r
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    dims = (nx, ny, nz)
    centre = np.empty(3)
    v0 = np.empty(3)
    v1 = np.empty(3)
    v2 = np.empty(3)
    for t in range(start, stop):
        tri = tris[t]
        for a in range(3):
            lo[a] = max(int(np.floor((min(tri[0, a], tri[1, a], tri[2, a]) - origin[a]) / r)) - 1, 0)
            hi[a] = min(int(np.floor((max(tri[0, a], tri[1, a], tri[2, a]) - origin[a]) / r)) + 1, dims[a] - 1)
        for i in range(lo[0], hi[0] + 1):
            centre[0] = origin[0] + (i + 0.5) * r
            for j in range(lo[1], hi[1] + 1):
                centre[1] = origin[1] + (j + 0.5) * r
                for k in range(lo[2], hi[2] + 1):
                    if grid[i, j, k]:
                        continue
                    centre[2] = origin[2] + (k + 0.5) * r
                    for a in range(3):
                        v0[a] = tri[0, a] - centre[a]
                        v1[a] = tri[1, a] - centre[a]
                        v2[a] = tri[2, a] - centre[a]
                    if _triangle_box_overlap(v0, v1, v2, h):
                        grid[i, j, k] = True


@numba.njit(cache=True, parallel=True)
def _mark_parallel(tris, origin, r, grid, chunk):
    """``_mark_range`` over chunks of triangles in parallel (writes of True may race harmlessly)."""
    chunks = (tris.shape[0] + chunk - 1) // chunk
    for c in numba.prange(chunks):
        _mark_range(tris, c * chunk, min((c + 1) * chunk, tris.shape[0]), origin, r, grid)


PARALLEL_MIN_TRIANGLES = 4096


def subdivide(tris: np.ndarray, max_edge: float) -> np.ndarray:
    """Split triangles (midpoint, 1 -> 4) until no edge exceeds ``max_edge``; the union is unchanged."""
    done = []
    while len(tris):
        edges = np.linalg.norm(tris - np.roll(tris, -1, axis=1), axis=2).max(axis=1)
        small = edges <= max_edge
        done.append(tris[small])
        big = tris[~small]
        if not len(big):
            break
        a, b, c = big[:, 0], big[:, 1], big[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tris = np.concatenate([np.stack(s, axis=1) for s in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return np.concatenate(done) if done else np.zeros((0, 3, 3))


def surface_grid(tris: np.ndarray, origin, shape, voxel_size: float) -> np.ndarray:
    """Boolean grid of every voxel that a triangle of ``tris`` [T, 3, 3] intersects."""
    grid = np.zeros(tuple(int(s) for s in shape), dtype=np.bool_)
    if len(tris):
        tris = np.ascontiguousarray(subdivide(np.asarray(tris, dtype=np.float64) + NUDGE, 6.0 * voxel_size))
        origin = np.asarray(origin, dtype=np.float64)
        if len(tris) < PARALLEL_MIN_TRIANGLES:
            _mark_range(tris, 0, len(tris), origin, float(voxel_size), grid)
        else:
            _mark_parallel(tris, origin, float(voxel_size), grid, 256)
    return grid


@numba.njit(cache=True)
def _rasterise_heights(tris, origin, r, heights):
    """Highest triangle height at each column centre (NaN where no triangle covers it)."""
    nx, ny = heights.shape
    for t in range(tris.shape[0]):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        det = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if abs(det) < 1e-12:
            continue
        i0 = max(int(np.floor((min(a[0], b[0], c[0]) - origin[0]) / r - 0.5)), 0)
        i1 = min(int(np.ceil((max(a[0], b[0], c[0]) - origin[0]) / r - 0.5)), nx - 1)
        j0 = max(int(np.floor((min(a[1], b[1], c[1]) - origin[1]) / r - 0.5)), 0)
        j1 = min(int(np.ceil((max(a[1], b[1], c[1]) - origin[1]) / r - 0.5)), ny - 1)
        for i in range(i0, i1 + 1):
            x = origin[0] + (i + 0.5) * r
            for j in range(j0, j1 + 1):
                y = origin[1] + (j + 0.5) * r
                w0 = ((b[1] - c[1]) * (x - c[0]) + (c[0] - b[0]) * (y - c[1])) / det
                w1 = ((c[1] - a[1]) * (x - c[0]) + (a[0] - c[0]) * (y - c[1])) / det
                w2 = 1.0 - w0 - w1
                if w0 >= -1e-9 and w1 >= -1e-9 and w2 >= -1e-9:
                    z = w0 * a[2] + w1 * b[2] + w2 * c[2]
                    if np.isnan(heights[i, j]) or z > heights[i, j]:
                        heights[i, j] = z


def height_map(tris: np.ndarray, origin, nx: int, ny: int, cell: float) -> np.ndarray:
    """Terrain height [nx, ny] sampled at cell centres; gaps take the nearest covered value."""
    heights = np.full((nx, ny), np.nan)
    _rasterise_heights(np.ascontiguousarray(tris, dtype=np.float64), np.asarray(origin, np.float64), float(cell), heights)
    missing = np.isnan(heights)
    if missing.all():
        return np.zeros((nx, ny))
    if missing.any():
        index = ndimage.distance_transform_edt(missing, return_distances=False, return_indices=True)
        heights = heights[tuple(index)]
    return heights


def below_ground(heights: np.ndarray, origin, nz: int, voxel_size: float) -> np.ndarray:
    """Voxels whose centre lies below the ground height of their column: [nx, ny, nz]."""
    centres = origin[2] + (np.arange(nz) + 0.5) * voxel_size
    return centres[None, None, :] < heights[:, :, None]


def solid_fill(surface: np.ndarray, ground: np.ndarray) -> np.ndarray:
    """Surface plus every voxel it encloses together with the ground (cavities with no way out)."""
    padded = np.pad(surface | ground, ((1, 1), (1, 1), (0, 1)), constant_values=False)
    filled = ndimage.binary_fill_holes(padded)
    return filled[1:-1, 1:-1, :-1]
