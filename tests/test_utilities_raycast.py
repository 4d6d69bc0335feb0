"""The shared caster against the mapping room's DDA, batching, determinism and bad input."""

import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec
from l2s_mj.mapping import Grid, VoxelMap, max_voxels_per_ray, walk
from l2s_mj.utilities import UTILITIES, make_utility
from l2s_mj.utilities.raycast import (
    OCCUPIED_ABOVE,
    UNKNOWN,
    candidate_rays,
    count_distinct,
    logit,
    map_arrays,
)

SPEC = CameraSpec(32, 24, 90.0)
RAY_UTILITIES = [name for name in UTILITIES if name not in ("oracle", "learned", "random")]


def random_map(seed=0, shape=(30, 28, 12)):
    rng = np.random.default_rng(seed)
    voxel_map = VoxelMap(Grid((-2.0, -3.0, 0.0), shape, 0.4))
    voxel_map.logodds[:] = rng.choice(np.array([-2.0, 0.0, 0.5, 2.0], np.float32), size=shape, p=[0.6, 0.25, 0.1, 0.05])
    voxel_map.occlusion_distance[rng.random(shape) < 0.1] = 0.3
    return voxel_map


def random_poses(voxel_map, count, seed=1):
    rng = np.random.default_rng(seed)
    lo = voxel_map.grid.origin_array + 0.5
    hi = voxel_map.grid.bounds_max - 0.5
    poses = np.zeros((count, 6))
    poses[:, :3] = rng.uniform(lo, hi, (count, 3))
    poses[:, 3] = rng.integers(0, 72, count) * 5.0
    poses[:, 4] = rng.uniform(-20, 20, count)
    poses[:, 5] = rng.uniform(-10, 10, count)
    return poses


def brute_force_distinct_unknown(voxel_map, poses, max_range):
    """Per pose: the set of unknown voxels of mapping.walk's traversals, cut after the first occupied."""
    grid = voxel_map.grid
    logodds = voxel_map.logodds.reshape(-1)
    occupied, free = logit(OCCUPIED_ABOVE), logit(0.2)
    rays = candidate_rays(poses, SPEC, 4)
    counts = []
    for k in range(len(poses)):
        seen = set()
        for direction in (rays.rotations[k] @ rays.directions.T).T:
            flat = np.empty(max_voxels_per_ray(max_range, grid.resolution), np.int64)
            t = np.empty(len(flat))
            n = walk(*rays.origins[k], *direction, max_range, *grid.origin, grid.resolution, *grid.shape, flat, t)
            for v in flat[:n]:
                if logodds[v] > occupied:
                    break
                if logodds[v] >= free:
                    seen.add(int(v))
        counts.append(len(seen))
    return counts


def test_distinct_count_matches_mapping_walk():
    voxel_map = random_map()
    poses = random_poses(voxel_map, 6)
    rays = candidate_rays(poses, SPEC, 4)
    counts = count_distinct(map_arrays(voxel_map), rays, 6.0, 0.2, OCCUPIED_ABOVE, UNKNOWN)
    assert counts.tolist() == brute_force_distinct_unknown(voxel_map, poses, 6.0)


@pytest.mark.parametrize("name", RAY_UTILITIES + ["random"])
def test_batch_equals_one_by_one_and_repeats(name):
    voxel_map = random_map()
    poses = random_poses(voxel_map, 7)
    utility = make_utility(name, camera_spec=SPEC, stride=4, max_range=8.0, seed=3)
    batch = utility.score(voxel_map, poses)
    single = np.concatenate([utility.score(voxel_map, poses[i:i + 1]) for i in range(len(poses))])
    assert batch.dtype == np.float64 and batch.shape == (7,)
    np.testing.assert_array_equal(batch, single)
    np.testing.assert_array_equal(batch, utility.score(voxel_map, poses))
    assert np.all(np.isfinite(batch)) and np.all(batch >= 0)


def test_random_is_seeded():
    voxel_map = random_map()
    poses = random_poses(voxel_map, 50)
    a = make_utility("random", seed=5).score(voxel_map, poses)
    b = make_utility("random", seed=5).score(voxel_map, poses[::-1])[::-1]
    c = make_utility("random", seed=6).score(voxel_map, poses)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all((a >= 0) & (a < 1)) and len(np.unique(a)) == 50


def test_pose_outside_the_grid_sees_nothing():
    voxel_map = random_map()
    outside = np.array([[-50.0, 0.0, 2.0, 0.0, 0.0, 0.0]])
    for name in RAY_UTILITIES:
        assert make_utility(name, camera_spec=SPEC, stride=4).score(voxel_map, outside).tolist() == [0.0]


def test_default_stride_gives_about_80_by_60_rays():
    utility = make_utility("frontier")
    assert utility.stride == 8
    assert CameraSpec().pixel_directions(utility.stride).shape[:2] == (60, 80)
    assert make_utility("frontier", camera_spec=CameraSpec(160, 120)).stride == 2


def test_default_range_is_the_sensor_models():
    voxel_map = VoxelMap(Grid((0.0, 0.0, 0.0), (60, 3, 3), 0.4))
    voxel_map.logodds[:] = -3.0
    voxel_map.logodds[:, 1, 1] = 0.0
    pose = np.array([[0.2, 0.6, 0.6, 0.0, 0.0, 0.0]])
    one_ray = CameraSpec(1, 1, 1.0)
    assert make_utility("frontier", camera_spec=one_ray, stride=1).score(voxel_map, pose).tolist() == [51.0]


def test_bad_input():
    voxel_map = random_map()
    utility = make_utility("frontier", camera_spec=SPEC)
    assert utility.score(voxel_map, np.zeros((0, 6))).shape == (0,)
    with pytest.raises(L2SError, match="shape"):
        utility.score(voxel_map, np.zeros((3, 4)))
    with pytest.raises(L2SError, match="NaN"):
        utility.score(voxel_map, np.full((1, 6), np.nan))
    with pytest.raises(L2SError, match="unknown name 'nope'"):
        make_utility("nope")
    with pytest.raises(L2SError, match="unknown context keys"):
        make_utility("frontier", strdie=4)
    with pytest.raises(L2SError, match="stride"):
        make_utility("frontier", stride=0)
    with pytest.raises(L2SError, match="max_range"):
        make_utility("frontier", max_range=-1.0)
    with pytest.raises(L2SError, match="thresholds"):
        make_utility("frontier", free_below=0.9)
    with pytest.raises(L2SError, match="camera_spec"):
        make_utility("frontier", camera_spec=(640, 480))


def test_frontier_batches_over_64_poses():
    voxel_map = random_map(shape=(20, 20, 8))
    poses = random_poses(voxel_map, 70)
    utility = make_utility("frontier", camera_spec=CameraSpec(16, 12, 90.0), stride=4, max_range=5.0)
    single = np.concatenate([utility.score(voxel_map, poses[i:i + 1]) for i in range(len(poses))])
    np.testing.assert_array_equal(utility.score(voxel_map, poses), single)
