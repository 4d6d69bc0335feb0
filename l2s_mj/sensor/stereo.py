"""Depth from the rig's rendered stereo pair by semi-global matching (OpenCV StereoSGBM).

The left and right cameras sit 0.25 m either side of the depth camera (0.5 m baseline),
parallel to it, so a disparity d (px) means planar depth Z = fx * B / d in all three frames.
Matching runs twice: left-referenced, and right-referenced (both images mirrored and swapped),
because each leaves a border of ``num_disparities`` columns without matches on its own side.
A left pixel u with disparity d lands at column u - d / 2 of the depth camera, a right pixel at
u + d / 2; each image is splatted with a z-buffer (nearest surface wins) and the two are fused:
the mean where both have depth within ``fuse_tolerance`` of each other, the nearer one where
they disagree, whichever exists where only one does. One-pixel gaps the splatting leaves on
slanted surfaces are filled with the mean of their left and right neighbours when those agree.
A pixel whose only match is farther than the camera's far plane (disparity at most
fx * B / far, in practice the sky's zero disparity) is ``no_return``, as in rendered depth,
so the map clears free space along it; pixels without any disparity are dropped.

SGBM parameters (``SGBMParameters``): disparity range 0 .. num_disparities with
num_disparities = fx * B / min_depth rounded up to a multiple of 16 (min_depth 1 m: 160 px at
640 x 480), block size 5, P1 = 8 * block^2, P2 = 32 * block^2 (grey images), uniqueness ratio
10 %, speckle filter window 100 px with disparity range 2, left-right check disp12MaxDiff 1,
pre-filter cap 63, mode SGBM_3WAY (OpenCV's fast 3-direction variant of Hirschmueller's
8-path SGM; "hh" selects the full 8 paths). A disparity is also discarded where its block in the
reference image is textureless (intensity standard deviation <= 1 grey level), which keeps
SGM's smoothness term from painting depth onto the uniform sky. SGBM's sub-pixel values lock
towards integers (up to 0.2 px off on fine textures); three Gauss-Newton steps on the same
windows (``refine_iterations``, 0 turns them off) remove that bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import Pose
from l2s_mj.scenes.rig import STEREO_BASELINE
from l2s_mj.sensor.camera import FAR_FRACTION, DepthCamera, DepthFrame
from l2s_mj.sensor.noise import DepthNoise, Measure

SGBM_MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
              "hh": cv2.STEREO_SGBM_MODE_HH, "hh4": cv2.STEREO_SGBM_MODE_HH4}


@dataclass(frozen=True)
class SGBMParameters:
    """Semi-global matching settings (see the module docstring)."""

    min_depth: float = 1.0
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1
    pre_filter_cap: int = 63
    mode: str = "sgbm_3way"
    fuse_tolerance: float = 0.05
    min_texture_std: float = 1.0
    refine_iterations: int = 3

    def __post_init__(self):
        if self.mode not in SGBM_MODES:
            raise L2SError(f"stereo: unknown SGBM mode {self.mode!r}; choose one of {', '.join(SGBM_MODES)}")
        if not self.min_depth > 0.0:
            raise L2SError(f"stereo: min_depth must be positive, got {self.min_depth}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise L2SError(f"stereo: block_size must be a positive odd number, got {self.block_size}")

    def num_disparities(self, fx: float, baseline: float = STEREO_BASELINE) -> int:
        return int(16 * np.ceil(fx * baseline / self.min_depth / 16.0 - 1e-9))

    def matcher(self, fx: float) -> cv2.StereoSGBM:
        area = self.block_size * self.block_size
        return cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=self.num_disparities(fx), blockSize=self.block_size,
            P1=8 * area, P2=32 * area, disp12MaxDiff=self.disp12_max_diff,
            preFilterCap=self.pre_filter_cap, uniquenessRatio=self.uniqueness_ratio,
            speckleWindowSize=self.speckle_window_size, speckleRange=self.speckle_range,
            mode=SGBM_MODES[self.mode])


def _textured(grey: np.ndarray, block_size: int, min_std: float) -> np.ndarray:
    """Pixels whose block has an intensity standard deviation above ``min_std`` grey levels."""
    image = grey.astype(np.float32)
    mean = cv2.boxFilter(image, -1, (block_size, block_size))
    square = cv2.boxFilter(image * image, -1, (block_size, block_size))
    return np.sqrt(np.maximum(square - mean * mean, 0.0)) > min_std


def _refine_subpixel(reference: np.ndarray, other: np.ndarray, disparity: np.ndarray,
                     block_size: int, iterations: int) -> np.ndarray:
    """Gauss-Newton refinement of disparity on ``block_size`` windows (undoes pixel locking).

    Minimises sum (I_ref(x) - I_other(x - d))^2 over each window, starting from SGBM's value; a
    pixel whose refined value moves by more than 1 px keeps the SGBM value.
    """
    reference = reference.astype(np.float32)
    other = other.astype(np.float32)
    gradient = cv2.Sobel(other, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    height, width = reference.shape
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    found = disparity > 0.0
    refined = np.where(found, disparity, 0.0).astype(np.float32)
    window = (block_size, block_size)
    for _ in range(iterations):
        map_x = xs - refined
        residual = reference - cv2.remap(other, map_x, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        slope = cv2.remap(gradient, map_x, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        numerator = cv2.boxFilter(residual * slope, -1, window, normalize=False)
        denominator = cv2.boxFilter(slope * slope, -1, window, normalize=False)
        step = np.where(denominator > 1e-3, -numerator / np.maximum(denominator, 1e-3), 0.0)
        refined += np.clip(step, -0.5, 0.5).astype(np.float32)
    keep = found & (np.abs(refined - disparity) <= 1.0)
    return np.where(keep, refined, disparity).astype(np.float32)


def _splat(disparity: np.ndarray, fx: float, shift_sign: float) -> np.ndarray:
    """Depth [H, W] (inf where empty) at columns u + shift_sign * d / 2 of the depth camera."""
    height, width = disparity.shape
    rows, cols = np.nonzero(disparity > 0.0)
    disp = disparity[rows, cols]
    target = np.rint(cols + shift_sign * 0.5 * disp).astype(np.int64)
    inside = (target >= 0) & (target < width)
    depth = np.full(height * width, np.inf, dtype=np.float64)
    np.minimum.at(depth, rows[inside] * width + target[inside], fx * STEREO_BASELINE / disp[inside])
    return depth.reshape(height, width)


def _fill_splat_gaps(planar: np.ndarray, tolerance: float) -> np.ndarray:
    """Fill one-pixel horizontal gaps left by splatting where both neighbours agree (their mean)."""
    left, right = planar[:, :-2], planar[:, 2:]
    gap = ~np.isfinite(planar[:, 1:-1]) & np.isfinite(left) & np.isfinite(right)
    gap[gap] = np.abs(left[gap] - right[gap]) <= tolerance * np.minimum(left[gap], right[gap])
    filled = planar.copy()
    filled[:, 1:-1][gap] = 0.5 * (left[gap] + right[gap])
    return filled


class StereoDepth:
    """Renders the stereo pair of a ``DepthCamera`` and turns it into a depth frame."""

    def __init__(self, camera: DepthCamera, params: SGBMParameters = SGBMParameters()):
        self.camera = camera
        self.params = params
        self._matcher = params.matcher(camera.spec.fx)

    def disparities(self, left_rgb: np.ndarray, right_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Left- and right-referenced disparity (px, float32; <= 0 where none was found)."""
        left = cv2.cvtColor(left_rgb, cv2.COLOR_RGB2GRAY)
        right = cv2.cvtColor(right_rgb, cv2.COLOR_RGB2GRAY)
        size, min_std = self.params.block_size, self.params.min_texture_std
        left_ref = self._matcher.compute(left, right).astype(np.float32) / 16.0
        right_mirror, left_mirror = np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1])
        mirrored = self._matcher.compute(right_mirror, left_mirror).astype(np.float32) / 16.0
        if self.params.refine_iterations > 0:
            left_ref = _refine_subpixel(left, right, left_ref, size, self.params.refine_iterations)
            mirrored = _refine_subpixel(right_mirror, left_mirror, mirrored, size, self.params.refine_iterations)
        right_ref = np.ascontiguousarray(mirrored[:, ::-1])
        left_ref[~_textured(left, size, min_std)] = -1.0
        right_ref[~_textured(right, size, min_std)] = -1.0
        return left_ref, right_ref

    def depth_from_pair(self, left_rgb: np.ndarray, right_rgb: np.ndarray, pose: Pose) -> DepthFrame:
        """Depth in the depth camera's frame from a rendered stereo pair taken at ``pose``."""
        fx = self.camera.spec.fx
        left_ref, right_ref = self.disparities(left_rgb, right_rgb)
        beyond_far = fx * STEREO_BASELINE / (FAR_FRACTION * self.camera.far)
        sky = ((left_ref >= 0.0) & (left_ref <= beyond_far)) | ((right_ref >= 0.0) & (right_ref <= beyond_far))
        from_left = _splat(left_ref, fx, -1.0)
        from_right = _splat(right_ref, fx, +1.0)
        planar = np.minimum(from_left, from_right)
        both = np.isfinite(from_left) & np.isfinite(from_right)
        agree = both.copy()
        agree[both] = (np.abs(from_left[both] - from_right[both])
                       <= self.params.fuse_tolerance * planar[both])
        planar[agree] = 0.5 * (from_left[agree] + from_right[agree])
        planar = _fill_splat_gaps(planar, self.params.fuse_tolerance)
        planar[planar >= FAR_FRACTION * self.camera.far] = np.inf
        missing = ~np.isfinite(planar)
        no_return = missing & sky
        planar[missing] = np.nan
        return DepthFrame(planar.astype(np.float32), no_return, missing & ~sky, pose, self.camera.spec,
                          (left_rgb, right_rgb))

    def render(self, pose: Pose) -> DepthFrame:
        """Render the rig's stereo pair at ``pose`` and compute its depth frame."""
        left, right = self.camera.render_stereo(pose)
        return self.depth_from_pair(left, right, pose)


@dataclass(frozen=True)
class StereoNoise(DepthNoise):
    """Depth matched from the rig's rendered stereo pair (``StereoDepth``) instead of rendered depth."""

    params: SGBMParameters = SGBMParameters()
    backend = "render"

    def bind(self, camera: DepthCamera) -> Measure:
        stereo = StereoDepth(camera, self.params)
        return lambda pose, rng: stereo.render(pose)
