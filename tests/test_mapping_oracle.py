"""ObsSurf and the oracle: the predicted gain equals the realised ObsSurf increase."""

import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose, Rays
from l2s_mj.mapping import (
    Grid,
    ObsSurfTracker,
    VoxelMap,
    obs_surf,
    oracle_gain,
    oracle_gains,
    rays_from_depth,
    surface_mask,
)

GRID = Grid((0.0, 0.0, 0.0), (30, 20, 12), 0.4)
SPEC = CameraSpec(40, 30, 90.0)


def random_scan(rng):
    pose = Pose(*rng.uniform([2, 2, 1], [10, 6, 4]), yaw=rng.uniform(0, 360), pitch=rng.uniform(-20, 20))
    depth = rng.uniform(0.5, 8.0, (SPEC.height, SPEC.width))
    depth[rng.random(depth.shape) < 0.1] = np.nan
    return rays_from_depth(depth, pose, SPEC, no_return=rng.random(depth.shape) < 0.05)


def test_oracle_equals_realised_gain():
    rng = np.random.default_rng(0)
    voxel_map = VoxelMap(GRID)
    surface = np.unique(rng.integers(0, GRID.size, 2000))
    mask = surface_mask(voxel_map, surface)
    for _ in range(6):
        rays = random_scan(rng)
        counts_before = voxel_map.obs_count.copy()
        predicted = oracle_gain(voxel_map, mask, rays)
        assert np.array_equal(voxel_map.obs_count, counts_before), "the oracle must not change the map"
        before = obs_surf(voxel_map, surface)
        observed = voxel_map.observed_voxels(rays)
        result = voxel_map.integrate(rays)
        assert np.array_equal(observed.flat, result.flat) and np.array_equal(observed.hit, result.hit)
        realised = obs_surf(voxel_map, surface) - before
        assert predicted > 0
        assert predicted == pytest.approx(realised, rel=1e-12, abs=1e-9)


def test_obs_surf_tracker_equals_obs_surf():
    """Followed through integrations, a trial and a direct edit (with refresh), the tracker reads
    exactly ``obs_surf``; an unsorted surface array reads the same too."""
    rng = np.random.default_rng(3)
    voxel_map = VoxelMap(GRID)
    surface = np.unique(rng.integers(0, GRID.size, 3000))
    tracker = ObsSurfTracker(voxel_map, surface)
    shuffled = ObsSurfTracker(voxel_map, rng.permutation(surface))
    assert tracker.value() == obs_surf(voxel_map, surface) == 0.0
    for step in range(8):
        tracker.integrate(random_scan(rng))
        if step == 3:
            with voxel_map.trial(random_scan(rng)):
                assert tracker.value() == obs_surf(voxel_map, surface)
        if step == 5:
            voxel_map.obs_count.reshape(-1)[surface[::7]] += 3
            voxel_map.refresh()
        assert tracker.value() == obs_surf(voxel_map, surface) > 0
        assert shuffled.value() == obs_surf(voxel_map, shuffled.surface_flat)


def test_batched_oracle_matches_single_and_formula():
    rng = np.random.default_rng(1)
    voxel_map = VoxelMap(GRID)
    voxel_map.integrate(random_scan(rng))
    surface = np.unique(rng.integers(0, GRID.size, 3000))
    mask = surface_mask(voxel_map, surface)
    scans = [random_scan(rng) for _ in range(4)]
    batched = oracle_gains(voxel_map, mask, scans)
    assert batched.tolist() == [oracle_gain(voxel_map, mask, rays) for rays in scans]
    # The paper's closed form: sum over observed surface voxels of (1 - exp(-eta)) u(v).
    observed = voxel_map.observed_voxels(scans[0]).flat
    u = voxel_map.uncertainty().reshape(-1).astype(np.float64)
    expected = (1 - np.exp(-1 / 3)) * u[observed[mask[observed]]].sum()
    assert batched[0] == pytest.approx(expected, rel=1e-6)


def test_gains_are_kept_until_the_map_changes():
    """A (rays, mask) pair's gain is kept while the map stands still and recomputed after each
    change; the kept gains equal those of a map that never kept any."""
    rng = np.random.default_rng(3)
    voxel_map, fresh = VoxelMap(GRID), VoxelMap(GRID)
    surface = np.unique(rng.integers(0, GRID.size, 3000))
    mask = surface_mask(voxel_map, surface)
    assert surface_mask(voxel_map, surface) is mask and not mask.flags.writeable
    assert np.array_equal(mask, surface_mask(VoxelMap(GRID), surface.copy()))
    scans = [random_scan(rng) for _ in range(3)]
    for step in range(4):
        gains = oracle_gains(voxel_map, mask, scans)
        assert oracle_gains(voxel_map, mask, scans).tolist() == gains.tolist()
        fresh_mask = surface_mask(fresh, surface.copy())
        assert gains.tolist() == [oracle_gain(fresh, fresh_mask, Rays(r.origin, r.directions.copy(), r.ranges.copy(),
                                                                       r.no_return.copy())) for r in scans]
        measured = random_scan(rng)
        if step == 2:
            with voxel_map.trial(measured), fresh.trial(measured):
                assert oracle_gains(voxel_map, mask, scans).tolist() == [
                    oracle_gain(fresh, fresh_mask, rays) for rays in scans]
        else:
            voxel_map.integrate(measured)
            fresh.integrate(measured)


def test_oracle_bad_input():
    voxel_map = VoxelMap(GRID)
    rays = random_scan(np.random.default_rng(2))
    with pytest.raises(L2SError, match="surface mask"):
        oracle_gain(voxel_map, np.zeros(10, bool), rays)
    with pytest.raises(L2SError, match="surface indices"):
        obs_surf(voxel_map, np.array([GRID.size]))
