"""The oracle (ground truth gain == realised ObsSurf increase) and the learned utility's loading path."""

import numpy as np
import pytest
import torch

from l2s_mj.errors import L2SError
from l2s_mj.geometry import Pose, Rays
from l2s_mj.mapping import Grid, MultiScaleConfig, VoxelMap, multiscale_input, obs_surf
from l2s_mj.scorenet import (
    CheckpointMeta,
    NetConfig,
    ScoreNet,
    make_input_layout,
    multiscale_layout,
    save_checkpoint,
)
from l2s_mj.utilities import make_utility

GRID = Grid((0.0, 0.0, 0.0), (24, 24, 10), 0.4)


def fan_source(pose: Pose) -> Rays:
    """Ground-truth stand-in: a fan of rays in the viewing direction, all hitting at 3 m."""
    rotation = pose.rotation()
    u, v = np.meshgrid(np.linspace(-0.6, 0.6, 9), np.linspace(-0.4, 0.4, 5))
    cam = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    directions = cam / np.linalg.norm(cam, axis=1, keepdims=True) @ rotation.T
    return Rays(pose.position, directions, np.full(len(cam), 3.0), np.zeros(len(cam), bool))


POSES = np.array([[4.8, 4.8, 2.0, 0.0, 0.0, 0.0], [4.8, 4.8, 2.0, 90.0, 0.0, 0.0], [6.0, 5.0, 2.0, 45.0, 0.0, 0.0]])


def test_oracle_equals_realised_gain():
    voxel_map = VoxelMap(GRID)
    surface = np.arange(0, GRID.size, 3, dtype=np.int64)
    voxel_map.integrate(fan_source(Pose(*POSES[2])))
    oracle = make_utility("oracle", surface_flat=surface, ray_source=fan_source, camera_spec=None)
    scores = oracle.score(voxel_map, POSES)
    assert scores.shape == (3,) and np.all(scores > 0)
    for pose, expected in zip(POSES, scores):
        trial = VoxelMap(GRID)
        trial.integrate(fan_source(Pose(*POSES[2])))
        before = obs_surf(trial, surface)
        trial.integrate(fan_source(Pose(*pose)))
        assert obs_surf(trial, surface) - before == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_oracle_needs_ground_truth():
    with pytest.raises(L2SError, match="surface_flat and ray_source"):
        make_utility("oracle")
    with pytest.raises(L2SError, match="callable"):
        make_utility("oracle", surface_flat=np.arange(3), ray_source=5)


def tiny_checkpoint(path, voxel_size=0.4, mean=10.0, std=2.0, layout=None):
    torch.manual_seed(0)
    config = NetConfig(blocks=1, units=1, features=2, hidden=(4,), dropout=0.0)
    model = ScoreNet(config)
    meta = CheckpointMeta(net=config, target_mean=mean, target_std=std,
                          input_layout=layout or make_input_layout(3, (8, 16, 16), voxel_size))
    save_checkpoint(path, model, meta)
    return model.eval()


def observed_map():
    voxel_map = VoxelMap(GRID)
    for pose in POSES:
        voxel_map.integrate(fan_source(Pose(*pose)))
    return voxel_map


def test_learned_scores_are_the_denormalised_network_output(tmp_path, monkeypatch):
    from l2s_mj.utilities import learned

    model = tiny_checkpoint(tmp_path / "tiny.pt")
    voxel_map = observed_map()
    utility = make_utility("learned", checkpoint=tmp_path / "tiny.pt", device="cpu", inference_dtype="float32")
    scores = utility.score(voxel_map, POSES)
    with torch.inference_mode():
        expected = model(multiscale_input(voxel_map, POSES)).numpy() * 2.0 + 10.0
    assert scores.dtype == np.float64
    np.testing.assert_allclose(scores, expected, rtol=1e-5, atol=1e-5)
    one_by_one = np.concatenate([utility.score(voxel_map, p[None]) for p in POSES])
    np.testing.assert_allclose(scores, one_by_one, rtol=1e-6)  # float32 convolutions vary with the batch size
    np.testing.assert_array_equal(scores, utility.score(voxel_map, POSES))
    monkeypatch.setattr(learned, "cpu_supports_bfloat16", lambda: True)  # emulated where the CPU lacks it
    fast = make_utility("learned", checkpoint=tmp_path / "tiny.pt", inference_dtype="bfloat16").score(voxel_map, POSES)
    np.testing.assert_allclose(fast, expected, rtol=0.05, atol=0.1 * float(np.abs(expected).max()))


def test_learned_uses_the_checkpoints_input_layout(tmp_path):
    shifted = MultiScaleConfig(forward_shift=0.375)
    model = tiny_checkpoint(tmp_path / "shifted.pt", layout=multiscale_layout(shifted, 0.4))
    voxel_map = observed_map()
    scores = make_utility("learned", checkpoint=tmp_path / "shifted.pt", inference_dtype="float32").score(voxel_map, POSES)
    with torch.inference_mode():
        expected = model(multiscale_input(voxel_map, POSES, shifted)).numpy() * 2.0 + 10.0
    np.testing.assert_allclose(scores, expected, rtol=1e-5, atol=1e-5)


def test_learned_bad_checkpoints(tmp_path):
    missing = tmp_path / "absent.pt"
    with pytest.raises(L2SError, match=str(missing)):
        make_utility("learned", checkpoint=missing)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(L2SError, match="garbage.pt"):
        make_utility("learned", checkpoint=garbage)
    tiny_checkpoint(tmp_path / "coarse.pt", voxel_size=0.8)
    utility = make_utility("learned", checkpoint=tmp_path / "coarse.pt")
    with pytest.raises(L2SError, match="voxel_size"):
        utility.score(VoxelMap(GRID), POSES)
    with pytest.raises(L2SError, match="device"):
        make_utility("learned", checkpoint=tmp_path / "coarse.pt", device="no-such-device")
