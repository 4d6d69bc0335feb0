"""The exact DDA visits exactly the voxels a brute-force segment / half-open box test finds."""

import numpy as np
import pytest

from l2s_mj.geometry import Rays
from l2s_mj.mapping import Grid, SensorModel, VoxelMap, max_voxels_per_ray, traverse_ray


def brute_force_voxels(grid: Grid, origin, direction, length):
    """Flat indices of the half-open voxels that contain some point of the closed segment."""
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    g = grid.origin_array
    r = grid.resolution
    end = o + d * length
    lo_index = np.maximum(np.floor((np.minimum(o, end) - g) / r).astype(int) - 1, 0)
    hi_index = np.minimum(np.floor((np.maximum(o, end) - g) / r).astype(int) + 1, np.array(grid.shape) - 1)
    axes = [np.arange(lo_index[a], hi_index[a] + 1) for a in range(3)]
    ijk = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # Each interval: (low, low closed, high, high closed); start with the closed segment [0, L].
    low = np.zeros(len(ijk))
    low_closed = np.ones(len(ijk), bool)
    high = np.full(len(ijk), float(length))
    high_closed = np.ones(len(ijk), bool)
    empty = np.zeros(len(ijk), bool)
    for a in range(3):
        box_lo = g[a] + ijk[:, a] * r
        box_hi = g[a] + (ijk[:, a] + 1) * r
        if d[a] == 0.0:
            empty |= ~((box_lo <= o[a]) & (o[a] < box_hi))
            continue
        if d[a] > 0:
            a_lo, a_lo_closed = (box_lo - o[a]) / d[a], True
            a_hi, a_hi_closed = (box_hi - o[a]) / d[a], False
        else:
            a_lo, a_lo_closed = (box_hi - o[a]) / d[a], False
            a_hi, a_hi_closed = (box_lo - o[a]) / d[a], True
        raise_low = (a_lo > low) | ((a_lo == low) & ~a_lo_closed)
        low = np.where(raise_low, a_lo, low)
        low_closed = np.where(raise_low, a_lo_closed, low_closed)
        drop_high = (a_hi < high) | ((a_hi == high) & ~a_hi_closed)
        high = np.where(drop_high, a_hi, high)
        high_closed = np.where(drop_high, a_hi_closed, high_closed)
    nonempty = ~empty & ((low < high) | ((low == high) & low_closed & high_closed))
    return set(grid.flat_index(ijk[nonempty]).tolist())


def dda_voxels(grid: Grid, origin, direction, length):
    size = max_voxels_per_ray(length, grid.resolution)
    flats = np.empty(size, np.int64)
    ts = np.empty(size, np.float64)
    n = traverse_ray(np.asarray(origin, np.float64), np.asarray(direction, np.float64), float(length),
                     grid.origin_array, grid.resolution, grid.shape_array, flats, ts)
    assert n < size
    return flats[:n], ts[:n]


def check_ray(grid, origin, direction, length):
    flats, ts = dda_voxels(grid, origin, direction, length)
    assert len(set(flats.tolist())) == len(flats), "a voxel was visited twice"
    assert np.all(np.diff(ts) >= 0), "entry distances must not decrease"
    steps = np.abs(np.diff(grid.unravel(flats), axis=0))
    assert np.all(steps.max(axis=1) == 1), "consecutive voxels must be neighbours"
    assert set(flats.tolist()) == brute_force_voxels(grid, origin, direction, length)


GRID = Grid((-4.0, -4.0, -2.0), (20, 20, 10), 0.4)
DYADIC = Grid((0.0, 0.0, 0.0), (8, 8, 8), 0.5)


def test_random_rays_match_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(300):
        origin = rng.uniform(GRID.origin_array + 0.01, GRID.bounds_max - 0.01)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        check_ray(GRID, origin, direction, rng.uniform(0.0, 12.0))


def test_axis_aligned_rays_match_brute_force():
    rng = np.random.default_rng(1)
    for axis in range(3):
        for sign in (1.0, -1.0):
            direction = np.zeros(3)
            direction[axis] = sign
            for _ in range(10):
                origin = rng.uniform(GRID.origin_array + 0.01, GRID.bounds_max - 0.01)
                check_ray(GRID, origin, direction, rng.uniform(0.0, 9.0))
            # On a voxel face / edge: the half-open convention puts the ray in the upper voxel.
            check_ray(DYADIC, [1.0, 1.5, 2.0], direction, 2.25)


@pytest.mark.parametrize("origin, direction, length", [
    ([0.25, 0.25, 0.25], [1.0, 1.0, 1.0], 2.6),       # through voxel corners
    ([0.25, 0.75, 0.3], [1.0, -1.0, 0.0], 1.9),       # across a corner, mixed signs
    ([3.75, 3.75, 3.75], [-1.0, -1.0, -1.0], 3.0),    # corners, negative direction
    ([1.25, 0.25, 0.75], [1.0, 1.0, -1.0], 1.3),
    ([1.0, 1.0, 1.0], [-1.0, 1.0, 0.0], 1.5),         # starting on an edge
    ([0.25, 0.3, 0.3], [1.0, 0.0, 0.0], 0.25),        # ending on a face (positive step)
    ([0.75, 0.3, 0.3], [-1.0, 0.0, 0.0], 0.25),       # ending on a face (negative step)
    ([0.25, 0.25, 0.3], [1.0, 1.0, 0.0], 0.25 * np.sqrt(2.0)),  # ending on an edge
])
def test_corner_grazing_rays_match_brute_force(origin, direction, length):
    direction = np.asarray(direction) / np.linalg.norm(direction)
    check_ray(DYADIC, origin, direction, length)


def test_ray_stops_at_grid_boundary():
    flats, _ = dda_voxels(DYADIC, [3.9, 0.25, 0.25], [1.0, 0.0, 0.0], 50.0)
    assert len(flats) == 1


def test_integration_observes_the_dda_voxels():
    rng = np.random.default_rng(2)
    model = SensorModel(max_range=6.0)
    for _ in range(40):
        voxel_map = VoxelMap(GRID, model)
        origin = rng.uniform(GRID.origin_array + 0.01, GRID.bounds_max - 0.01)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        direction = direction.astype(np.float32).astype(np.float64)
        direction /= np.linalg.norm(direction)
        length = rng.uniform(0.1, 5.0)
        result = voxel_map.integrate(Rays(origin, direction[None], [length], [False]))
        flats, _ = dda_voxels(GRID, origin, direction, np.float32(length))
        assert result.flat.tolist() == sorted(flats.tolist())
        end_inside = GRID.contains(origin + direction * np.float32(length))
        assert result.hit.sum() == int(end_inside)
        if end_inside:
            assert result.flat[result.hit][0] == flats[-1]
