"""Noise levels of the paper's Table 4: statistics, direct settings, seeding, bad input."""

import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.sensor import NOISE_LEVELS, DepthFrame, apply_noise, noise_model


def flat_frame(depth=30.0, sky_rows=20):
    spec = CameraSpec(320, 240)
    planar = np.full((240, 320), depth, dtype=np.float32)
    no_return = np.zeros_like(planar, dtype=bool)
    no_return[:sky_rows] = True
    planar[no_return] = np.nan
    return DepthFrame(planar, no_return, np.zeros_like(no_return), Pose(0, 0, 5), spec)


@pytest.mark.parametrize("level", [name for name in NOISE_LEVELS if name != "none"])
def test_levels_have_the_paper_statistics(level):
    frame = flat_frame()
    noisy = apply_noise(frame, level, seed=1)
    expected = noise_model(level)
    assert expected.dropout == 0.4
    assert abs(noisy.dropped.mean() - 0.4) < 0.01
    kept = noisy.valid
    assert not np.isnan(noisy.planar[kept]).any() and np.isnan(noisy.planar[~kept]).all()
    sigma = np.std(noisy.planar[kept] - 30.0)
    assert abs(sigma - expected.sigma) < 0.05 * expected.sigma
    assert not (noisy.no_return & noisy.dropped).any()
    assert np.array_equal(frame.planar[~frame.no_return], np.full((220 * 320,), 30.0, np.float32))


def test_sigmas_and_none():
    assert [NOISE_LEVELS[n].sigma for n in ("low", "medium", "high", "very_high")] == [0.1, 0.2, 0.5, 1.0]
    frame = flat_frame()
    clean = apply_noise(frame, "none", seed=3)
    assert clean is not frame and np.array_equal(clean.planar, frame.planar, equal_nan=True)


def test_direct_settings_and_seeding():
    frame = flat_frame()
    noisy = apply_noise(frame, dropout=0.1, sigma=0.3, seed=7)
    assert abs(noisy.dropped.mean() - 0.1) < 0.01
    assert abs(np.std(noisy.planar[noisy.valid] - 30.0) - 0.3) < 0.015
    again = apply_noise(frame, dropout=0.1, sigma=0.3, seed=7)
    other = apply_noise(frame, dropout=0.1, sigma=0.3, seed=8)
    assert np.array_equal(noisy.planar, again.planar, equal_nan=True)
    assert np.array_equal(noisy.dropped, again.dropped)
    assert not np.array_equal(noisy.dropped, other.dropped)
    override = apply_noise(frame, "low", sigma=0.0, seed=1)
    assert np.all(override.planar[override.valid] == 30.0) and abs(override.dropped.mean() - 0.4) < 0.01


def test_negative_depth_is_dropped():
    noisy = apply_noise(flat_frame(depth=0.5), dropout=0.0, sigma=1.0, seed=0)
    assert np.all(noisy.planar[noisy.valid] > 0) and noisy.dropped.any()


def test_bad_noise_input():
    with pytest.raises(L2SError, match="unknown level"):
        apply_noise(flat_frame(), "loud")
    with pytest.raises(L2SError, match="dropout"):
        apply_noise(flat_frame(), dropout=1.5)
    with pytest.raises(L2SError, match="sigma"):
        apply_noise(flat_frame(), sigma=-1.0)
