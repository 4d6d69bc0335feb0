"""Each ray-cast utility on hand-built maps where its value can be counted by hand."""

import math

import numpy as np
import pytest

from l2s_mj.geometry import CameraSpec
from l2s_mj.mapping import Grid, VoxelMap
from l2s_mj.utilities import make_utility
from l2s_mj.utilities.vasquez_gomez_area_factor import area_factor

R = 0.4
FREE_L, UNKNOWN_L, OCCUPIED_L = -3.0, 0.0, 3.0
LN2 = math.log(2.0)
ONE_RAY = CameraSpec(1, 1, 1.0)
FOUR_PARALLEL_RAYS = CameraSpec(2, 2, 0.01)
TWO_SPLAYED_RAYS = CameraSpec(2, 1, 90.0)


def sigmoid(x):
    return 1.0 / (1.0 + math.exp(-x))


def entropy(p):
    return -p * math.log(p) - (1 - p) * math.log(1 - p)


def corridor_map(occupied_at=7, free_until=0):
    """12 x 5 x 5 grid, all free but a corridor of unknown voxels along +x at (j, k) = (2, 2);
    voxels i < free_until of the corridor are free, voxel i = occupied_at is occupied, and the
    corridor continues unknown behind it."""
    voxel_map = VoxelMap(Grid((0.0, 0.0, 0.0), (12, 5, 5), R))
    voxel_map.logodds[:] = FREE_L
    voxel_map.logodds[free_until:, 2, 2] = UNKNOWN_L
    voxel_map.logodds[occupied_at, 2, 2] = OCCUPIED_L
    return voxel_map


LOOK_X = np.array([[0.2, 1.0, 1.0, 0.0, 0.0, 0.0]])
LOOK_BACK = np.array([[0.2, 1.0, 1.0, 180.0, 0.0, 0.0]])


def score(name, voxel_map, poses, spec=ONE_RAY):
    return make_utility(name, camera_spec=spec, stride=1).score(voxel_map, poses)


def test_frontier_counts_unknown_voxels_up_to_the_wall():
    assert score("frontier", corridor_map(), LOOK_X).tolist() == [7.0]
    assert score("frontier", corridor_map(), LOOK_BACK).tolist() == [1.0]  # its own voxel, then the grid ends


def test_frontier_counts_distinct_voxels_over_rays():
    voxel_map = corridor_map()
    assert score("frontier", voxel_map, LOOK_X, FOUR_PARALLEL_RAYS).tolist() == [7.0]
    assert score("rear_side_voxel", voxel_map, LOOK_X, FOUR_PARALLEL_RAYS).tolist() == [4.0]


def test_frontier_range_limit():
    utility = make_utility("frontier", camera_spec=ONE_RAY, stride=1, max_range=3 * R)
    assert utility.score(corridor_map(), LOOK_X).tolist() == [4.0]  # enters voxels 1..3 before 1.2 m


def test_occlusion_aware_and_unobserved_voxel():
    voxel_map = corridor_map()
    unknown = sum(0.5**n * LN2 for n in range(7))
    wall = 0.5**7 * entropy(sigmoid(OCCUPIED_L))
    assert score("occlusion_aware", voxel_map, LOOK_X)[0] == pytest.approx(unknown + wall, rel=1e-6)
    assert score("unobserved_voxel", voxel_map, LOOK_X)[0] == pytest.approx(unknown, rel=1e-6)
    assert score("unobserved_voxel", voxel_map, LOOK_BACK)[0] == pytest.approx(LN2, rel=1e-6)


def test_visibility_uses_one_minus_occupancy():
    voxel_map = corridor_map(free_until=2)
    free_pass = (1.0 - sigmoid(FREE_L)) ** 2
    free_entropy = entropy(sigmoid(FREE_L)) * (1 + (1 - sigmoid(FREE_L)))
    unknown = free_pass * sum(0.5**n * LN2 for n in range(5))
    wall = free_pass * 0.5**5 * entropy(sigmoid(OCCUPIED_L))
    assert score("unobserved_voxel", voxel_map, LOOK_X)[0] == pytest.approx(unknown, rel=1e-6)
    assert score("occlusion_aware", voxel_map, LOOK_X)[0] == pytest.approx(free_entropy + unknown + wall, rel=1e-6)


def test_rear_side_voxel_and_entropy():
    voxel_map = corridor_map(free_until=3)
    free_pass = (1.0 - sigmoid(FREE_L)) ** 3
    run = free_pass * sum(0.5**n * LN2 for n in range(4))
    assert score("rear_side_voxel", voxel_map, LOOK_X).tolist() == [1.0]
    assert score("rear_side_entropy", voxel_map, LOOK_X)[0] == pytest.approx(run, rel=1e-6)
    assert score("rear_side_voxel", voxel_map, LOOK_BACK).tolist() == [0.0]
    assert score("rear_side_entropy", voxel_map, LOOK_BACK).tolist() == [0.0]
    seen_from_free = corridor_map(occupied_at=3, free_until=3)
    assert score("rear_side_voxel", seen_from_free, LOOK_X).tolist() == [0.0]
    assert score("rear_side_entropy", seen_from_free, LOOK_X).tolist() == [0.0]


def test_rear_side_entropy_keeps_only_the_last_unknown_run():
    voxel_map = corridor_map()
    voxel_map.logodds[3, 2, 2] = FREE_L
    passed = 0.5**3 * (1.0 - sigmoid(FREE_L))
    expected = passed * sum(0.5**n * LN2 for n in range(3))
    assert score("rear_side_entropy", voxel_map, LOOK_X)[0] == pytest.approx(expected, rel=1e-6)


def test_average_entropy():
    voxel_map = corridor_map()
    expected = (7 * LN2 + entropy(sigmoid(OCCUPIED_L))) / 8
    assert score("average_entropy", voxel_map, LOOK_X)[0] == pytest.approx(expected, rel=1e-6)
    assert score("average_entropy", voxel_map, LOOK_BACK).tolist() == [0.0]  # no ray ends on an occupied voxel


def test_proximity_count():
    voxel_map = corridor_map()
    voxel_map.occlusion_distance[2, 2, 2] = 0.3
    voxel_map.occlusion_distance[3, 2, 2] = 0.5
    voxel_map.occlusion_distance[1, 2, 2] = 0.1
    voxel_map.logodds[1, 2, 2] = FREE_L  # recorded but observed free since: not unknown
    voxel_map.occlusion_distance[9, 2, 2] = 0.1  # behind the wall: never reached
    d_max = 2 * voxel_map.occlusion_extent
    expected = (d_max - 0.3) + (d_max - 0.5)
    assert score("proximity_count", voxel_map, LOOK_X)[0] == pytest.approx(expected, rel=1e-6)
    assert score("proximity_count", corridor_map(), LOOK_X).tolist() == [0.0]


def test_proximity_count_after_integration():
    from l2s_mj.geometry import Rays

    voxel_map = VoxelMap(Grid((0.0, 0.0, 0.0), (12, 5, 5), R))
    voxel_map.integrate(Rays([0.2, 1.0, 1.0], [[1.0, 0.0, 0.0]], [2.2], [False]))
    distances = voxel_map.occlusion_distance[:, 2, 2]
    behind = np.isfinite(distances)
    assert behind.any()
    d_max = 2 * voxel_map.occlusion_extent
    expected = float(np.sum(d_max - distances[behind]))
    looking_back = np.array([[4.6, 1.0, 1.0, 180.0, 0.0, 0.0]])
    assert score("proximity_count", voxel_map, looking_back)[0] == pytest.approx(expected, rel=1e-6)


def splayed_map(right_side):
    """Two horizontal rays at +-26.6 deg yaw from (i, j, k) = (1, 3, 2): the left one (+y) passes
    a free voxel into an occupied half-space; ``right_side`` decides the right one (-y)."""
    voxel_map = VoxelMap(Grid((0.0, 0.0, 0.0), (8, 7, 5), R))
    voxel_map.logodds[:] = FREE_L
    voxel_map.logodds[:, 4:, :] = OCCUPIED_L
    voxel_map.logodds[:, :3, :] = UNKNOWN_L
    if right_side == "occplane":
        voxel_map.occlusion_distance[:, :3, :] = 0.2
    elif right_side == "occupied_behind_unknown":
        voxel_map.logodds[:, :2, :] = OCCUPIED_L
    return voxel_map


CENTRE = np.array([[0.6, 1.4, 1.0, 0.0, 0.0, 0.0]])


def test_vasquez_gomez_area_factor_ray_classes():
    occplane = score("vasquez_gomez_area_factor", splayed_map("occplane"), CENTRE, TWO_SPLAYED_RAYS)[0]
    assert occplane == pytest.approx(area_factor(0.5, 0.2) + area_factor(0.5, 0.8))
    unobserved = score("vasquez_gomez_area_factor", splayed_map("unobserved"), CENTRE, TWO_SPLAYED_RAYS)[0]
    assert unobserved == pytest.approx(area_factor(0.5, 0.2))
    uncounted = score("vasquez_gomez_area_factor", splayed_map("occupied_behind_unknown"), CENTRE, TWO_SPLAYED_RAYS)
    assert uncounted[0] == pytest.approx(area_factor(1.0, 0.2)) and uncounted[0] == pytest.approx(0.0, abs=1e-12)


def test_area_factor_shape():
    for alpha in (0.2, 0.8):
        values = area_factor(np.array([0.0, alpha, 1.0]), alpha)
        assert values == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
        x = np.linspace(0, 1, 101)
        assert np.all(area_factor(x, alpha) >= -1e-12) and np.all(area_factor(x, alpha) <= 1 + 1e-12)
