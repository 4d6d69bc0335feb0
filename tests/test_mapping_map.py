"""Voxel map: log-odds updates, once-per-image semantics, free-space rays, queries, levels, bad input."""

import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose, Rays
from l2s_mj.mapping import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    Grid,
    SensorModel,
    VoxelMap,
    binned_depth_rays,
    frame_rays,
    log_camera_frustum,
    log_map,
    map_nbytes,
    rays_from_depth,
    reduce_rays,
    stride_rays,
)

GRID = Grid((0.0, 0.0, 0.0), (20, 12, 10), 0.5)
X = np.array([1.0, 0.0, 0.0])


def ray_along_x(y=1.25, z=1.25, start=0.25, length=3.0, no_return=False):
    return Rays([start, y, z], X[None], [length], [no_return])


def flat(i, j, k, grid=GRID):
    return int(grid.flat_index([i, j, k]))


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.float64(x)))


def test_log_odds_formula_and_clamps():
    model = SensorModel()
    voxel_map = VoxelMap(GRID, model)
    expected_hit = np.float32(0.0)
    expected_miss = np.float32(0.0)
    for step in range(12):
        voxel_map.integrate(ray_along_x(length=3.0))  # voxels x = 0..5 miss, x = 6 hit
        expected_hit = np.clip(expected_hit + model.log_hit, model.log_min, model.log_max)
        expected_miss = np.clip(expected_miss + model.log_miss, model.log_min, model.log_max)
        assert voxel_map.logodds[6, 2, 2] == pytest.approx(expected_hit, abs=1e-6)
        assert voxel_map.logodds[3, 2, 2] == pytest.approx(expected_miss, abs=1e-6)
        assert voxel_map.obs_count[6, 2, 2] == step + 1
    occupancy = voxel_map.occupancy()
    assert occupancy[6, 2, 2] == pytest.approx(0.97, abs=1e-5)
    assert occupancy[3, 2, 2] == pytest.approx(0.12, abs=1e-5)
    assert occupancy[7, 2, 2] == 0.5 and occupancy[0, 5, 5] == 0.5
    assert voxel_map.uncertainty()[3, 2, 2] == pytest.approx(np.exp(-12 / 3), rel=1e-6)
    states = voxel_map.states()
    assert states[6, 2, 2] == OCCUPIED and states[3, 2, 2] == FREE and states[7, 2, 2] == UNKNOWN
    # After one update a voxel sits between the thresholds (0.7 / 0.4): still unknown.
    fresh = VoxelMap(GRID, model)
    fresh.integrate(ray_along_x())
    assert fresh.states()[6, 2, 2] == UNKNOWN and fresh.states()[3, 2, 2] == UNKNOWN
    assert sigmoid(fresh.logodds[6, 2, 2]) == pytest.approx(0.7, abs=1e-6)


def test_one_image_updates_each_voxel_once_and_hit_wins():
    voxel_map = VoxelMap(GRID)
    rng = np.random.default_rng(0)
    n = 500
    directions = np.tile(X, (n, 1)) + rng.normal(scale=0.01, size=(n, 3))
    ranges = np.full(n, 3.0)
    ranges[0] = 1.5                      # ends in a voxel that the other rays traverse
    directions[0] = X
    rays = Rays([0.25, 1.25, 1.25], directions, ranges, np.zeros(n, bool))
    result = voxel_map.integrate(rays)
    assert len(np.unique(result.flat)) == len(result.flat)
    counts = voxel_map.obs_count.reshape(-1)
    assert set(np.flatnonzero(counts).tolist()) == set(result.flat.tolist())
    assert np.all(counts[result.flat] == 1)
    assert voxel_map.logodds[3, 2, 2] == pytest.approx(SensorModel().log_hit)
    assert result.hit[np.searchsorted(result.flat, flat(3, 2, 2))]


def test_free_space_rays_and_dropped_rays():
    model = SensorModel(max_range=2.0)
    voxel_map = VoxelMap(GRID, model)
    before = voxel_map.logodds.copy()
    bad = Rays([0.25, 1.25, 1.25], np.tile(X, (4, 1)), [np.nan, np.inf, -1.0, 0.0], [False] * 4)
    result = voxel_map.integrate(bad)
    assert result.valid_rays == 0 and len(result.flat) == 0
    assert np.array_equal(voxel_map.logodds, before) and voxel_map.obs_count.max() == 0
    # A no-return ray and a ray beyond the maximum range clear up to 2 m: voxels 0..3, no hit.
    for rays in (ray_along_x(no_return=True, length=np.nan), ray_along_x(length=7.0)):
        fresh = VoxelMap(GRID, model)
        result = fresh.integrate(rays)
        assert not result.hit.any()
        assert result.flat.tolist() == [flat(i, 2, 2) for i in range(4)]
    assert not np.isnan(voxel_map.logodds).any()


def test_uncertainty_and_obs_surf_monotone():
    from l2s_mj.mapping import obs_surf

    voxel_map = VoxelMap(GRID)
    surface = np.arange(0, GRID.size, 7)
    spec = CameraSpec(32, 24, 90.0)
    rng = np.random.default_rng(3)
    previous_u = voxel_map.uncertainty()
    previous_surf = obs_surf(voxel_map, surface)
    for _ in range(5):
        pose = Pose(*rng.uniform([1, 1, 1], [9, 5, 4]), yaw=rng.uniform(0, 360))
        voxel_map.integrate(rays_from_depth(rng.uniform(0.5, 6, (24, 32)), pose, spec))
        u = voxel_map.uncertainty()
        assert np.all(u <= previous_u)
        surf = obs_surf(voxel_map, surface)
        assert surf >= previous_surf
        previous_u, previous_surf = u, surf


def test_collision_and_clear_box():
    voxel_map = VoxelMap(GRID)
    center = np.array([5.0, 3.0, 2.5])
    cleared = voxel_map.clear_box(center, 3.0)
    assert cleared == 6 ** 3
    assert voxel_map.obs_count.max() == 0, "clearing is not a measurement"
    assert np.all(voxel_map.occupancy()[7:13, 3:9, 2:8] == pytest.approx(0.12))
    positions = [center, center + [0.9, 0, 0], center + [1.1, 0, 0], [-1.0, 0, 0], [0.4, 0.4, 0.4]]
    assert voxel_map.collides(positions).tolist() == [False, False, True, True, True]
    # An occupied voxel inside the free box makes the box collide.
    for _ in range(5):  # from the lower clamp, five hits pass 0.75
        voxel_map.integrate(Rays(center, X[None], [0.3], [False]))
    assert voxel_map.states()[10, 6, 5] == OCCUPIED
    assert voxel_map.collides([center])[0]
    assert not voxel_map.collides([center - [0.5, 0, 0]], size=0.9)[0]


def test_levels_match_block_means_and_max():
    grid = Grid((0.0, 0.0, 0.0), (21, 13, 10), 0.5)  # not divisible by 8: partial blocks at edges
    rng = np.random.default_rng(4)
    spec = CameraSpec(32, 24, 90.0)
    for reduction in ("mean", "max"):
        voxel_map = VoxelMap(grid, level_reduction=reduction)
        for _ in range(4):
            pose = Pose(*rng.uniform([1, 1, 1], [9, 5, 4]), yaw=rng.uniform(0, 360))
            voxel_map.integrate(rays_from_depth(rng.uniform(0.5, 6, (24, 32)), pose, spec))
        voxel_map.clear_box([2, 2, 2], 1.5)
        occupancy = voxel_map.occupancy().astype(np.float64)
        uncertainty = voxel_map.uncertainty().astype(np.float64)
        for level in (1, 2, 3):
            size = 2 ** level
            occ, unc = voxel_map.level(level)
            for index in np.ndindex(occ.shape):
                block = tuple(slice(i * size, (i + 1) * size) for i in index)
                expected = occupancy[block].max() if reduction == "max" else occupancy[block].mean()
                assert occ[index] == pytest.approx(expected, abs=1e-5)
                assert unc[index] == pytest.approx(uncertainty[block].mean(), abs=1e-5)


def test_occlusion_distance_behind_hits():
    voxel_map = VoxelMap(GRID, occlusion_extent=1.0)
    voxel_map.integrate(ray_along_x(length=3.0))   # hit at x = 3.25 (voxel 6)
    distance = voxel_map.occlusion_distance[:, 2, 2]
    assert np.isinf(distance[:7]).all()
    assert distance[7] == pytest.approx(0.25) and distance[8] == pytest.approx(0.75)
    assert np.isinf(distance[9:]).all()


def test_ray_reduction_and_striding():
    spec = CameraSpec(64, 48, 90.0)
    depth = np.full((48, 64), 5.0)
    depth[10, 10] = 2.0
    rays = rays_from_depth(depth, Pose(5, 3, 2), spec)
    reduced = reduce_rays(rays, 2.0, "min")
    assert 0 < len(reduced) < len(rays)
    assert reduced.ranges.min() == pytest.approx(rays.ranges[10 * 64 + 10])
    median = reduce_rays(rays, 2.0, "median")
    assert len(median) == len(reduced)
    assert median.ranges.min() > 4.9
    strided = stride_rays(rays, (48, 64), 4)
    assert len(strided) == 12 * 16
    assert np.allclose(strided.directions[0], rays.directions[2 * 64 + 2])


def test_median_binning_keeps_the_middle_range_and_no_return_counts_as_farthest():
    spec = CameraSpec(64, 48, 90.0)
    rng = np.random.default_rng(0)
    depth = rng.uniform(4.0, 6.0, (48, 64))
    no_return = np.zeros((48, 64), bool)
    no_return[:6] = True
    rays = rays_from_depth(depth, Pose(0, 0, 0), spec, no_return=no_return)
    reduced = reduce_rays(rays, 5.0, "median")
    yaw = np.floor((np.degrees(np.arctan2(rays.directions[:, 1], rays.directions[:, 0])) + 180.0) / 5.0)
    pitch = np.floor((np.degrees(np.arcsin(np.clip(rays.directions[:, 2], -1, 1))) + 90.0) / 5.0)
    keys = np.where(rays.no_return, np.inf, rays.ranges)
    for kept in range(len(reduced)):
        kept_yaw = np.floor((np.degrees(np.arctan2(reduced.directions[kept, 1], reduced.directions[kept, 0])) + 180.0) / 5.0)
        kept_pitch = np.floor((np.degrees(np.arcsin(np.clip(reduced.directions[kept, 2], -1, 1))) + 90.0) / 5.0)
        members = np.sort(keys[(yaw == kept_yaw) & (pitch == kept_pitch)])
        kept_key = np.inf if reduced.no_return[kept] else reduced.ranges[kept]
        assert kept_key == members[(len(members) - 1) // 2]
    assert reduced.no_return.any() and not reduced.no_return.all()
    with pytest.raises(L2SError, match="statistic"):
        reduce_rays(rays, 5.0, "mean")
    strided = stride_rays(rays, (48, 64), 4)
    assert len(strided) == 12 * 16
    assert np.allclose(strided.directions[0], rays.directions[2 * 64 + 2])


@pytest.mark.parametrize("pose", [Pose(5, 3, 2, 0.0), Pose(5, 3, 2, 235.0), Pose(5, 3, 2, -40.0), Pose(5, 3, 2, 12.3),
                                  Pose(5, 3, 2, 95.0, 12.0, 4.0)])
@pytest.mark.parametrize("statistic", ["median", "min"])
def test_binned_frame_rays_equal_reducing_the_full_bundle(pose, statistic):
    from l2s_mj.sensor.camera import DepthFrame

    spec = CameraSpec(160, 120, 90.0)
    rng = np.random.default_rng(3)
    planar = rng.uniform(0.5, 30.0, (120, 160)).astype(np.float32)
    no_return = rng.random((120, 160)) < 0.1
    dropped = rng.random((120, 160)) < 0.1
    planar[no_return | dropped] = np.nan
    frame = DepthFrame(planar, no_return, dropped, pose, spec)
    expected, binned = reduce_rays(frame.to_rays(), 1.0, statistic), frame_rays(frame, 1.0, statistic)
    assert len(binned) == len(expected) > 0
    assert np.array_equal(binned.ranges, expected.ranges)
    assert np.array_equal(binned.no_return, expected.no_return)
    assert np.allclose(binned.directions, expected.directions, atol=1e-6)
    assert len(frame_rays(frame, None)) == 160 * 120


@pytest.mark.parametrize("statistic", ["median", "min"])
def test_grouped_binning_equals_per_pixel_bins_at_every_lattice_yaw(statistic):
    """Level poses on the yaw lattice reuse yaw 0's pixel groups; the kept rays are exactly those
    of binning every pixel at that yaw."""
    from l2s_mj.geometry import YAW_STEP_DEG
    from l2s_mj.mapping import reduction

    spec = CameraSpec(160, 120, 90.0)
    rng = np.random.default_rng(5)
    planar = np.round(rng.uniform(0.5, 30.0, (120, 160)), 0).astype(np.float32)  # many equal depths
    no_return = rng.random((120, 160)) < 0.2
    dropped = rng.random((120, 160)) < 0.1
    planar[no_return | dropped] = np.nan
    planar[:, :40] = np.nan  # whole bins of no return
    no_return[:, :40] = ~dropped[:, :40]
    units, norms, azimuth, pitch_bins = reduction._level_camera_bins(spec, 1.0)
    flat = planar.reshape(-1)
    for yaw in range(-360, 360, YAW_STEP_DEG):
        pose = Pose(1, 2, 3, float(yaw))
        assert reduction._same_groups(spec, 1.0, float(yaw) % 360.0)
        bins, keys, packed = reduction._level_bin_keys(flat, no_return.reshape(-1), dropped.reshape(-1), norms,
                                                       azimuth, pitch_bins, float(yaw) % 360.0, 1.0, 360)
        chosen = reduction._bin_select(bins, keys, packed, 360 * 181, statistic)
        rays = binned_depth_rays(planar, no_return, dropped, pose, spec, 1.0, statistic)
        assert np.array_equal(rays.ranges, keys[chosen])
        assert np.array_equal(rays.directions, units[chosen] @ pose.rotation().T.astype(np.float32))
    assert not reduction._same_groups(spec, 1.0, 0.5)


def test_surface_counter_counts_the_surface_voxels_a_map_would_observe():
    from l2s_mj.mapping import SurfaceCounter

    rng = np.random.default_rng(2)
    surface = np.flatnonzero(rng.random(GRID.size) < 0.3)
    counter = SurfaceCounter(GRID, surface, SensorModel(max_range=6.0))
    voxel_map = VoxelMap(GRID, SensorModel(max_range=6.0))
    for _ in range(5):
        directions = rng.normal(size=(200, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        rays = Rays(rng.uniform(1.0, 4.0, 3), directions, rng.uniform(0.5, 8.0, 200), rng.random(200) < 0.2)
        expected = np.isin(voxel_map.observed_voxels(rays).flat, surface).sum()
        assert counter.count(rays) == expected > 0
    with pytest.raises(L2SError, match="outside the map grid"):
        counter.count(Rays([-5.0, 0, 0], X[None], [1.0], [False]))


def test_bad_input():
    spec = CameraSpec(32, 24, 90.0)
    with pytest.raises(L2SError, match="shape"):
        rays_from_depth(np.ones((10, 10)), Pose(1, 1, 1), spec)
    with pytest.raises(L2SError, match="dtype"):
        rays_from_depth(np.ones((24, 32), np.int32), Pose(1, 1, 1), spec)
    voxel_map = VoxelMap(GRID)
    with pytest.raises(L2SError, match="outside"):
        voxel_map.integrate(rays_from_depth(np.ones((24, 32)), Pose(-3, 1, 1), spec))
    with pytest.raises(L2SError, match="Rays"):
        voxel_map.integrate(np.ones((5, 3)))
    with pytest.raises(L2SError, match="memory budget"):
        VoxelMap(Grid((0, 0, 0), (625, 625, 150), 0.4), memory_budget=1 << 29)
    with pytest.raises(L2SError, match="positions"):
        voxel_map.collides(np.ones((3, 2)))
    with pytest.raises(L2SError, match="p_hit"):
        SensorModel(p_hit=0.3)
    # NaN / inf depth pixels are never written.
    depth = np.full((24, 32), np.nan)
    depth[0, :4] = np.inf
    voxel_map.integrate(rays_from_depth(depth, Pose(5, 3, 2), spec))
    assert voxel_map.obs_count.max() == 0 and np.all(voxel_map.logodds == 0)


def test_paper_scene_memory_under_one_gib():
    grid = Grid.from_bounds([0, 0, 0], [250, 250, 60], 0.4)
    assert grid.shape == (625, 625, 150)
    assert map_nbytes(grid) < 1 << 30


def test_log_map_to_rerun(tmp_path):
    import rerun as rr

    recording = rr.RecordingStream("l2s-mapping-test")
    recording.save(str(tmp_path / "map.rrd"))
    voxel_map = VoxelMap(GRID)
    for _ in range(3):
        voxel_map.integrate(ray_along_x())
    logged = log_map(recording, voxel_map, "map", layers=("occupied", "free", "unknown"))
    assert logged == {"occupied": 1, "free": 6, "unknown": 0}
    log_map(recording, voxel_map, "points", as_boxes=False)
    log_camera_frustum(recording, Pose(1, 1, 1, 30), CameraSpec(32, 24, 90.0))
    recording.flush()
    assert (tmp_path / "map.rrd").stat().st_size > 0
    with pytest.raises(L2SError, match="layers"):
        log_map(recording, voxel_map, layers=("walls",))


def test_same_scans_give_identical_maps():
    spec = CameraSpec(64, 48, 90.0)
    rng = np.random.default_rng(5)
    scans = [rays_from_depth(rng.uniform(0.5, 8, (48, 64)), Pose(*rng.uniform([1, 1, 1], [9, 5, 4]),
                                                                      yaw=rng.uniform(0, 360)), spec)
             for _ in range(3)]
    maps = [VoxelMap(GRID), VoxelMap(GRID)]
    for voxel_map in maps:
        for rays in scans:
            voxel_map.integrate(rays)
    for name in ("logodds", "obs_count", "occlusion_distance"):
        assert np.array_equal(getattr(maps[0], name), getattr(maps[1], name))
    assert np.array_equal(maps[0].level(3)[0], maps[1].level(3)[0])


def test_levels_read_late_equal_levels_read_after_every_change():
    """Levels recompute when read, from the voxels as they are then: a map read after every image,
    clearing and trial equals one read only at the end, and both equal a full refresh."""
    grid = Grid((0.0, 0.0, 0.0), (21, 13, 10), 0.5)
    spec = CameraSpec(32, 24, 90.0)
    rng = np.random.default_rng(8)
    scans = [rays_from_depth(rng.uniform(0.5, 6, (24, 32)), Pose(*rng.uniform([1, 1, 1], [9, 5, 4]),
                                                                  yaw=rng.uniform(0, 360)), spec) for _ in range(5)]
    eager, late = VoxelMap(grid), VoxelMap(grid)
    for voxel_map, read in ((eager, True), (late, False)):
        for index, rays in enumerate(scans):
            voxel_map.integrate(rays)
            if index == 2:
                voxel_map.clear_box([2, 2, 2], 1.5)
                with voxel_map.trial(scans[0]):
                    if read:
                        voxel_map.level(2)
            if read:
                voxel_map.level(1)
    full = VoxelMap(grid)
    full.logodds[:], full.obs_count[:] = late.logodds, late.obs_count
    full.refresh()
    for level in (1, 2, 3):
        for a, b, c in zip(eager.level(level), late.level(level), full.level(level)):
            assert np.array_equal(a, b) and np.array_equal(b, c)


def _map_contents(voxel_map):
    levels = [voxel_map.level(level) for level in range(1, voxel_map.n_levels + 1)]
    return [voxel_map.logodds.copy(), voxel_map.obs_count.copy(), voxel_map.states().copy(),
            voxel_map.occlusion_distance.copy(), *[a.copy() for pair in levels for a in pair]]


def test_a_new_map_on_a_freed_maps_arrays_is_a_fresh_map():
    from l2s_mj.mapping import voxel_map as voxel_map_module

    fresh = _map_contents(VoxelMap(GRID))
    used = VoxelMap(GRID)
    used.integrate(Rays([0.25, 1.25, 1.25], np.array([[1.0, 0.1, 0.05], [1.0, -0.2, 0.1]]), [4.0, 3.0], [False, False]))
    used.clear_box(np.array([5.0, 3.0, 2.5]), 2.0)
    used.level(1)
    logodds = id(used.logodds)
    del used
    again = VoxelMap(GRID)
    assert id(again.logodds) == logodds  # the freed map's arrays, refilled
    assert all(np.array_equal(a, b) for a, b in zip(_map_contents(again), fresh))
    assert not voxel_map_module._RELEASED


def test_arrays_still_held_outside_a_freed_map_are_not_reused():
    held = VoxelMap(GRID)
    counts = held.obs_count.reshape(-1)
    held.integrate(ray_along_x())
    before = counts.copy()
    del held
    other = VoxelMap(GRID)
    other.integrate(ray_along_x(y=2.25))
    assert np.array_equal(counts, before) and np.shares_memory(counts, other.obs_count) is False
