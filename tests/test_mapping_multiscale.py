"""The multi-scale input x(M, p): layout, scales, rotation, outside and unknown values."""

import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.mapping import Grid, MultiScaleConfig, VoxelMap, multiscale_input

GRID = Grid((0.0, 0.0, 0.0), (64, 64, 32), 0.25)
SPOT = (40, 35, 20)  # the one occupied voxel


def map_with_one_voxel(reduction="mean"):
    voxel_map = VoxelMap(GRID, level_reduction=reduction)
    voxel_map.logodds[SPOT] = voxel_map.sensor_model.log_max
    voxel_map.obs_count[SPOT] = 3
    voxel_map.refresh()
    return voxel_map


def expected_cell(position, yaw_deg, level):
    """(d, h, w) of the sample whose cell holds SPOT, from the documented layout."""
    cell = GRID.resolution * 2 ** level
    spot_center = (np.floor(np.array(SPOT) / 2 ** level) + 0.5) * cell
    yaw = np.radians(yaw_deg)
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    left = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    delta = spot_center - position
    w = delta @ forward / cell + 7.5
    h = delta @ left / cell + 7.5
    d = delta @ up / cell + 3.5
    return tuple(int(round(v)) for v in (d, h, w))


@pytest.mark.parametrize("yaw", [0.0, 90.0, 180.0, -90.0])
def test_single_voxel_lands_in_the_right_cell(yaw):
    voxel_map = map_with_one_voxel("max")
    position = np.array([8.0, 8.0, 4.0])  # on a corner of the level-3 cells: samples hit cell centres
    x = multiscale_input(voxel_map, [[*position, yaw, 0.0, 0.0]]).numpy()
    assert x.shape == (1, 6, 8, 16, 16) and x.dtype == np.float32
    for index, level in enumerate((1, 2, 3)):
        occupancy, uncertainty = x[0, 2 * index], x[0, 2 * index + 1]
        cell = expected_cell(position, yaw, level)
        assert occupancy[cell] == pytest.approx(0.97, abs=1e-5)
        others = np.delete(occupancy.reshape(-1), np.ravel_multi_index(cell, occupancy.shape))
        inside = np.isclose(others, 0.5, atol=1e-6)
        outside = np.isclose(others, 0.12, atol=1e-6)  # coarse samples beyond the 16 m map
        assert np.all(inside | outside) and inside.any()
        expected_u = (np.exp(-1.0) + 8 ** level - 1) / 8 ** level
        assert uncertainty[cell] == pytest.approx(expected_u, abs=1e-5)


def test_mean_reduction_and_ninety_degree_rotation():
    voxel_map = map_with_one_voxel("mean")
    position = np.array([8.0, 8.0, 4.0])
    x0 = multiscale_input(voxel_map, [[*position, 0.0, 0.0, 0.0]]).numpy()[0]
    x90 = multiscale_input(voxel_map, [[*position, 90.0, 0.0, 0.0]]).numpy()[0]
    level1 = x0[0]
    d, h, w = expected_cell(position, 0.0, 1)
    assert level1[d, h, w] == pytest.approx((0.97 + 7 * 0.5) / 8, abs=1e-5)
    # Yaw +90: forward is world +Y, left is world -X; world +X (w offset) shows up at h mirrored.
    assert np.argmax(x90[0]) == np.ravel_multi_index((d, 15 - w, h), (8, 16, 16))
    assert np.allclose(np.rot90(x0, k=1, axes=(2, 3)), x90, atol=1e-6)


def test_outside_values_unknown_values_and_forward_shift():
    voxel_map = VoxelMap(GRID)
    corner = [0.1, 0.1, 0.1]
    x = multiscale_input(voxel_map, [[*corner, 0, 0, 0]]).numpy()[0]
    assert x[0, 0, 0, 0] == pytest.approx(0.12) and x[1, 0, 0, 0] == pytest.approx(0.0)
    assert x[0, -1, -1, -1] == pytest.approx(0.5) and x[1, -1, -1, -1] == pytest.approx(1.0)
    config = MultiScaleConfig(forward_shift=3 / 8, outside_occupancy=0.3, outside_uncertainty=0.2)
    shifted = multiscale_input(voxel_map, [[*corner, 0, 0, 0]], config).numpy()[0]
    assert shifted[0, 0, 0, 0] == pytest.approx(0.3) and shifted[1, 0, 0, 0] == pytest.approx(0.2)
    # Pushed forward by 3/8 of 16 cells = 6 cells: column w = 2 now reads what w = 8 read.
    assert x[0, -1, -1, 2] == pytest.approx(0.12) and x[0, -1, -1, 8] == pytest.approx(0.5)
    assert shifted[0, -1, -1, 2] == pytest.approx(0.5)
    batch = multiscale_input(voxel_map, np.tile([5.0, 5.0, 3.0, 30.0, 10.0, 5.0], (7, 1)))
    assert batch.shape == (7, 6, 8, 16, 16)


def test_bad_poses():
    voxel_map = VoxelMap(GRID)
    with pytest.raises(L2SError, match="shape"):
        multiscale_input(voxel_map, np.zeros((3, 5)))
    with pytest.raises(L2SError, match="finite"):
        multiscale_input(voxel_map, [[np.nan, 1, 1, 0, 0, 0]])
    with pytest.raises(L2SError, match="outside"):
        multiscale_input(voxel_map, [[-5, 1, 1, 0, 0, 0]])
