"""``l2s sensor check``: render a scene from several poses and measure the sensor against its targets.

Reports rendered-vs-ray-cast depth error, frame rates against a bare ``mujoco.Renderer`` loop,
stereo accuracy and the measured noise statistics, each with its target and whether it is met.
Timings are wall-clock on whatever machine runs it (a shared CPU here: read them as such).
"""

from __future__ import annotations

import time
from dataclasses import asdict

import mujoco
import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import YAW_STEP_DEG, YAW_STEPS, CameraSpec, Pose
from l2s_mj.scenes.rig import DEPTH_CAMERA
from l2s_mj.sensor.camera import DepthCamera, DepthFrame
from l2s_mj.sensor.gl import current_gl_strings, select_gl_backend
from l2s_mj.sensor.noises import NOISE_LEVELS, apply_noise, noise_model
from l2s_mj.sensor.stereo import SGBMParameters, StereoDepth

DEFAULT_RESOLUTIONS = ((160, 120), (320, 240), (640, 480))
TARGETS = {"max_abs_error_m": 0.001, "fps_ratio": 0.8, "stereo_median_abs_error_m": 0.2,
           "stereo_valid_fraction": 0.75, "dropout_abs_error": 0.01, "sigma_rel_error": 0.05}
ERROR_RANGE = 100.0
STEREO_RANGE = 20.0
# A pixel off by more than SILHOUETTE_MIN_ERROR_M whose rendered depth a ray SILHOUETTE_PX from
# its centre reproduces is on a silhouette (smaller errors always count as depth error).
SILHOUETTE_PX = 0.02
SILHOUETTE_MIN_ERROR_M = 0.05


def parse_resolution(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480)."""
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise L2SError(f"resolution: expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    if width <= 0 or height <= 0:
        raise L2SError(f"resolution: must be positive, got {text!r}")
    return width, height


def pose_problems(scene, pose: Pose) -> list[str]:
    """Why ``pose`` is not a valid camera pose in ``scene`` (outside bounds, inside a building)."""
    def text(values) -> str:
        return "(" + ", ".join(f"{value:g}" for value in np.asarray(values, float)) + ")"

    problems = []
    position = pose.position
    low, high = np.asarray(scene.bounds_min, float), np.asarray(scene.bounds_max, float)
    if np.any(position < low) or np.any(position > high):
        problems.append(f"pose {text(position)} is outside the scene bounds {text(low)}..{text(high)}")
    index = np.floor((position - np.asarray(scene.grid_origin)) / scene.voxel_size).astype(int)
    occupied = np.asarray(scene.occupied)
    if np.all(index >= 0) and np.all(index < occupied.shape) and occupied[tuple(index)]:
        problems.append(f"pose {text(position)} is inside a building (occupied voxel)")
    return problems


def sample_poses(scene, count: int, seed: int = 0) -> list[Pose]:
    """``count`` poses in free space of the scene bounds, yaw a multiple of 5 degrees."""
    rng = np.random.default_rng(seed)
    low, high = np.asarray(scene.bounds_min, float), np.asarray(scene.bounds_max, float)
    poses: list[Pose] = []
    for _ in range(200 * count):
        if len(poses) == count:
            break
        position = rng.uniform(low, high)
        pose = Pose(*position, yaw=float(YAW_STEP_DEG) * rng.integers(0, YAW_STEPS))
        if not pose_problems(scene, pose):
            poses.append(pose)
    if len(poses) < count:
        raise L2SError(f"scene {scene.name}: found only {len(poses)} free poses of {count} in its bounds")
    return poses


def _silhouette_pixels(cast: DepthCamera, pose: Pose, rendered: np.ndarray, rows, cols) -> np.ndarray:
    """Which pixels' rendered depth matches a ray cast within ``SILHOUETTE_PX`` of their centre.

    Such a pixel straddles a depth edge: rasterisation and the ray through the exact centre fell
    on different sides of it, both correctly to within a hair of a pixel.
    """
    angles = np.arange(8) * np.pi / 4.0
    u = cols[:, None] + 0.5 + SILHOUETTE_PX * np.cos(angles)
    v = rows[:, None] + 0.5 + SILHOUETTE_PX * np.sin(angles)
    nearby = cast.planar_at(pose, u, v)
    close = np.abs(nearby - rendered[:, None]) <= TARGETS["max_abs_error_m"]
    return np.any(close, axis=1)


def _depth_agreement(model: mujoco.MjModel, poses: list[Pose]) -> tuple[dict, list[DepthFrame]]:
    """Rendered vs ray-cast planar depth at the paper camera, silhouette pixels set apart."""
    errors, pixels, silhouettes, mismatched = [], 0, 0, 0
    frames = []
    raw_max = 0.0
    with DepthCamera(model) as rendered, DepthCamera(model, backend="raycast") as cast:
        for pose in poses:
            frame, truth = rendered.render(pose), cast.render(pose)
            frames.append(frame)
            both = frame.valid & truth.valid & (truth.planar < ERROR_RANGE)
            mismatched += int((frame.valid != truth.valid).sum())
            error = np.abs(frame.planar.astype(np.float64) - truth.planar)
            error[~both] = 0.0
            raw_max = max(raw_max, float(error.max()))
            rows, cols = np.nonzero(error > SILHOUETTE_MIN_ERROR_M)
            edge = np.zeros_like(both)
            if len(rows):
                edge[rows, cols] = _silhouette_pixels(cast, pose, frame.planar[rows, cols].astype(np.float64),
                                                      rows, cols)
            pixels += int(both.sum())
            silhouettes += int(edge.sum())
            errors.append(error[both & ~edge])
    error = np.concatenate(errors)
    result = {
        "pixels": pixels,
        "max_abs_error_m": float(error.max()) if error.size else None,
        "median_abs_error_m": float(np.median(error)) if error.size else None,
        "silhouette_pixels": silhouettes,
        "max_abs_error_with_silhouettes_m": raw_max,
        "hit_vs_sky_mismatch_pixels": mismatched,
        "silhouette_offset_px": SILHOUETTE_PX,
        "silhouette_min_error_m": SILHOUETTE_MIN_ERROR_M,
        "max_range_m": ERROR_RANGE,
        "target_max_abs_error_m": TARGETS["max_abs_error_m"],
    }
    result["ok"] = bool(error.size and error.max() <= TARGETS["max_abs_error_m"])
    return result, frames


def _frame_rates(model: mujoco.MjModel, poses: list[Pose], resolutions, frames: int) -> dict:
    """Our camera's depth fps vs a bare ``mujoco.Renderer`` depth loop.

    The two alternate frame by frame (so both see the same machine load) and each rate is one
    over the median frame time.
    """
    results = {}
    for width, height in resolutions:
        spec = CameraSpec(width, height, 90.0)
        with DepthCamera(model, spec) as camera, mujoco.Renderer(model, height, width) as bare:
            bare.enable_depth_rendering()
            camera.set_pose(poses[0])
            bare_data = mujoco.MjData(model)
            bare_data.qpos[:] = camera.data.qpos
            mujoco.mj_forward(model, bare_data)
            ours_times, bare_times = [], []
            for index in range(frames + 1):
                start = time.perf_counter()
                camera.render(poses[index % len(poses)])
                middle = time.perf_counter()
                bare.update_scene(bare_data, DEPTH_CAMERA)
                bare.render()
                end = time.perf_counter()
                if index:
                    ours_times.append(middle - start)
                    bare_times.append(end - middle)
        ours, bare_fps = 1.0 / float(np.median(ours_times)), 1.0 / float(np.median(bare_times))
        results[f"{width}x{height}"] = {"ours_fps": ours, "bare_renderer_fps": bare_fps,
                                        "ratio": ours / bare_fps,
                                        "ok": ours / bare_fps >= TARGETS["fps_ratio"]}
    return results


def _stereo_accuracy(model: mujoco.MjModel, poses: list[Pose], truths: list[DepthFrame]) -> dict:
    """SGBM depth against true depth on pixels nearer than ``STEREO_RANGE``, pooled over poses."""
    errors, near_pixels, valid_pixels, sky_pixels, sky_with_depth, sky_cleared = [], 0, 0, 0, 0, 0
    with DepthCamera(model) as camera:
        stereo = StereoDepth(camera)
        for pose, truth in zip(poses, truths):
            frame = stereo.render(pose)
            sky_pixels += int(truth.no_return.sum())
            sky_with_depth += int((truth.no_return & frame.valid).sum())
            sky_cleared += int((truth.no_return & frame.no_return).sum())
            near = truth.valid & (truth.planar < STEREO_RANGE)
            found = near & frame.valid
            near_pixels += int(near.sum())
            valid_pixels += int(found.sum())
            errors.append(np.abs(frame.planar[found].astype(np.float64) - truth.planar[found]))
    error = np.concatenate(errors)
    median = float(np.median(error)) if error.size else None
    valid = valid_pixels / near_pixels if near_pixels else None
    params = SGBMParameters()
    return {
        "median_abs_error_m": median, "valid_fraction": valid, "pixels_true_depth_below_20m": near_pixels,
        "max_true_depth_m": STEREO_RANGE, "num_disparities": params.num_disparities(CameraSpec().fx),
        "sgbm": asdict(params),
        "sky_pixels_with_depth_fraction": sky_with_depth / sky_pixels if sky_pixels else 0.0,
        "sky_pixels_no_return_fraction": sky_cleared / sky_pixels if sky_pixels else 0.0,
        "ok": bool(median is not None and valid is not None
                   and median <= TARGETS["stereo_median_abs_error_m"]
                   and valid >= TARGETS["stereo_valid_fraction"]),
    }


def _noise_statistics(frames: list[DepthFrame], levels, seed: int) -> dict:
    """Measured dropout and sigma per level (sigma on pixels deeper than 5 sigma)."""
    results = {}
    for level in levels:
        model = noise_model(level)
        dropped = total = 0
        deviations = []
        for index, frame in enumerate(frames):
            noisy = apply_noise(frame, level, seed=np.random.default_rng([seed, index]))
            dropped += int((noisy.dropped & ~frame.dropped).sum())
            total += frame.planar.size
            deep = noisy.valid & frame.valid & (frame.planar > 5.0 * model.sigma)
            deviations.append(noisy.planar[deep].astype(np.float64) - frame.planar[deep])
        deviation = np.concatenate(deviations)
        sigma = float(deviation.std()) if deviation.size else 0.0
        dropout = dropped / total
        sigma_ok = abs(sigma - model.sigma) <= TARGETS["sigma_rel_error"] * model.sigma + 1e-9
        results[level] = {"dropout": model.dropout, "measured_dropout": dropout, "sigma_m": model.sigma,
                          "measured_sigma_m": sigma,
                          "ok": bool(abs(dropout - model.dropout) <= TARGETS["dropout_abs_error"] and sigma_ok)}
    return results


def sensor_check(scene, poses: list[Pose] | None = None, n_poses: int = 6, seed: int = 0,
                 resolutions=DEFAULT_RESOLUTIONS, noise_levels=tuple(NOISE_LEVELS),
                 fps_frames: int = 40) -> dict:
    """Run every sensor measurement on ``scene`` (a ``l2s_mj.scenes.Scene``) and return the report."""
    backend = select_gl_backend()
    for level in noise_levels:
        noise_model(level)
    model = mujoco.MjModel.from_xml_path(str(scene.xml_path))
    for width, height in resolutions:
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise L2SError(f"resolution {width}x{height} exceeds the scene's offscreen buffer "
                           f"offwidth/offheight = {model.vis.global_.offwidth}x{model.vis.global_.offheight}")
    problems = [problem for pose in poses or [] for problem in pose_problems(scene, pose)]
    poses = list(poses) if poses else sample_poses(scene, n_poses, seed)
    depth, frames = _depth_agreement(model, poses)
    with DepthCamera(model) as camera:
        camera.render(poses[0])
        gl = current_gl_strings(backend)
    report = {
        "scene": scene.name,
        "backend": backend,
        "gl_renderer": gl["GL_RENDERER"],
        "gl_version": gl["GL_VERSION"],
        "poses": [pose.as_array().round(3).tolist() for pose in poses],
        "pose_problems": problems,
        "depth_vs_raycast": depth,
        "fps": _frame_rates(model, poses, resolutions, fps_frames),
        "stereo": _stereo_accuracy(model, poses, frames),
        "noise": _noise_statistics(frames, noise_levels, seed),
        "timing_note": "wall-clock medians on this machine, ours and the bare loop alternating frame by frame",
    }
    report["targets_met"] = bool(depth["ok"] and report["stereo"]["ok"]
                                 and all(entry["ok"] for entry in report["fps"].values())
                                 and all(entry["ok"] for entry in report["noise"].values()))
    return report
