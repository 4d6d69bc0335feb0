"""Time to score 9 and 64 candidate poses per utility on a realistic map; prints JSON.

    python eval/bench_utilities.py [--scene washington2] [--frames 24] [--repeats 5] [--seed 0]
                                   [--utilities frontier,oracle,...] [--checkpoint PATH] [--ray-bin-deg D]

The map: the scene's grid at its voxel size, the (6 m)^3 box around a random ground-truth-free
start cleared, then ``--frames`` 640 x 480 depth images rendered along a short walk (a full turn
in 30 deg steps at the start, then 2.5 m moves through free space with a look around) and
integrated with the mapping room's default ray reduction. Candidates: the paper's 9 neighbours
of the last pose, and 64 poses at random in the cleared box (yaw a multiple of 5 deg). Each
utility is built as the episode builds it (default stride 8: 80 x 60 rays, range 20 m) and
called once untimed (JIT), then ``--repeats`` times per batch; the JSON gives the wall-clock
median and minimum and the median CPU time of the process over all threads, in ms (on a loaded
machine the CPU time, divided by the threads a kernel keeps busy, estimates the unloaded wall
time). The oracle's time includes rendering the ground-truth depth at every candidate.
``learned`` runs with ``--checkpoint`` or the default checkpoint; when neither exists, with a
randomly initialised ScoreNet of the paper's size (timing only; the JSON says so), and again
with bfloat16 autocast (``learned_bfloat16``). Timings depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

MOVES = 2.5
TURN = 25.0


def neighbours(pose: np.ndarray) -> np.ndarray:
    """The paper's 9 neighbours: +-2.5 m along the camera axes, yaw +-25 deg and 180 deg."""
    from l2s_mj.geometry import camera_rotation

    rotation = camera_rotation(*pose[3:6])
    out = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            moved = pose.copy()
            moved[:3] += sign * MOVES * rotation[:, axis]
            out.append(moved)
    for turn in (TURN, -TURN, 180.0):
        turned = pose.copy()
        turned[3] = (turned[3] + turn) % 360.0
        out.append(turned)
    return np.stack(out)


def free_start(scene, rng, box_m: float = 6.0) -> np.ndarray:
    """A random position whose (box_m)^3 box is free in the ground truth, near the ground."""
    half = int(np.ceil(box_m / 2 / scene.voxel_size))
    lo = np.asarray(scene.bounds_min, float) + box_m
    hi = np.asarray(scene.bounds_max, float) - box_m
    hi[2] = min(hi[2], lo[2] + 12.0)
    for _ in range(100_000):
        position = rng.uniform(lo, hi)
        index = np.floor((position - scene.grid_origin) / scene.voxel_size).astype(int)
        region = tuple(slice(max(i - half, 0), i + half + 1) for i in index)
        if not scene.occupied[region].any():
            return position
    raise SystemExit(f"bench_utilities: no free start found in scene {scene.name}")


def build_map(scene, camera, frames: int, bin_deg, rng):
    """The scene's map after a short walk of ``frames`` integrated depth images; returns (map, last pose)."""
    from l2s_mj.geometry import Pose
    from l2s_mj.mapping import Grid, VoxelMap, frame_rays

    voxel_map = VoxelMap(Grid.from_scene(scene))
    pose = np.zeros(6)
    pose[:3] = free_start(scene, rng)
    voxel_map.clear_box(pose[:3], 6.0)
    for frame in range(frames):
        if frame < 12:
            pose[3] = 30.0 * frame
        else:
            options = [p for p in neighbours(pose)[:6] if not voxel_map.collides(p[None, :3])[0]]
            pose = options[rng.integers(len(options))] if options else pose
            pose[3] = (pose[3] + 5.0 * rng.integers(-10, 11)) % 360.0
        rays = frame_rays(camera.render(Pose(*pose)), bin_deg)
        voxel_map.integrate(rays)
    return voxel_map, pose


def random_checkpoint(directory: Path, voxel_size: float) -> Path:
    from l2s_mj.mapping import MultiScaleConfig
    from l2s_mj.scorenet import CheckpointMeta, NetConfig, ScoreNet, multiscale_layout, save_checkpoint

    path = directory / "random_scorenet.pt"
    config = NetConfig()
    meta = CheckpointMeta(net=config, input_layout=multiscale_layout(MultiScaleConfig(), voxel_size))
    save_checkpoint(path, ScoreNet(config), meta)
    return path


def time_scores(utility, voxel_map, poses: np.ndarray, repeats: int) -> dict:
    """Wall-clock median / minimum and the median CPU time of the process (all threads), in ms."""
    utility.score(voxel_map, poses)
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        utility.score(voxel_map, poses)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return {"median_ms": round(1e3 * statistics.median(wall), 2), "min_ms": round(1e3 * min(wall), 2),
            "cpu_median_ms": round(1e3 * statistics.median(cpu), 2)}


def main(argv=None) -> int:
    import mujoco
    import numba
    import torch

    from l2s_mj import mapping
    from l2s_mj.geometry import CameraSpec
    from l2s_mj.mapping import frame_rays
    from l2s_mj.scenes import load_scene
    from l2s_mj.sensor import DepthCamera
    from l2s_mj.utilities import UTILITIES, make_utility
    from l2s_mj.utilities.learned import DEFAULT_CHECKPOINT

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="washington2")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--utilities", default=",".join(UTILITIES))
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ray-bin-deg", type=float, default=None, help="ray reduction (default: the mapping room's)")
    args = parser.parse_args(argv)
    bin_deg = mapping.DEFAULT_RAY_BIN_DEG if args.ray_bin_deg is None else args.ray_bin_deg

    spec = CameraSpec()
    scene = load_scene(args.scene)
    model = mujoco.MjModel.from_xml_path(str(scene.xml_path))
    camera = DepthCamera(model, spec)
    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    voxel_map, last = build_map(scene, camera, args.frames, bin_deg, rng)
    map_seconds = time.perf_counter() - start
    poses = {
        "9": neighbours(last),
        "64": np.column_stack([last[:3] + rng.uniform(-2.5, 2.5, (64, 3)), 5.0 * rng.integers(0, 72, 64),
                               np.zeros((64, 2))]),
    }
    states = np.bincount(voxel_map.states().reshape(-1), minlength=3) / voxel_map.grid.size
    result = {
        "benchmark": "utilities",
        "settings": {
            "scene": scene.name, "grid_shape": [int(n) for n in scene.grid_shape], "voxel_size_m": scene.voxel_size,
            "camera": [spec.width, spec.height, spec.hfov_deg], "utility_stride": 8, "rays_per_pose": 80 * 60,
            "max_range_m": voxel_map.sensor_model.max_range, "frames_integrated": args.frames,
            "ray_bin_deg": bin_deg, "repeats": args.repeats, "seed": args.seed,
            "map_states_fraction": {name: round(float(value), 4)
                                    for name, value in zip(("unknown", "free", "occupied"), states)},
            "map_build_s": round(map_seconds, 2),
            "numba_threads": numba.get_num_threads(), "torch_threads": torch.get_num_threads(),
            "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "note": "measured on a shared machine; other processes add load",
            "load_average_1min_start": round(os.getloadavg()[0], 2),
        },
        "utilities": {},
    }
    context = {
        "camera_spec": spec, "surface_flat": scene.surface_flat, "seed": args.seed,
        "ray_source": lambda pose: frame_rays(camera.render(pose), bin_deg),
    }
    with tempfile.TemporaryDirectory() as scratch:
        for name in [u for u in args.utilities.split(",") if u]:
            extra = {}
            if name == "learned":
                checkpoint = args.checkpoint or (DEFAULT_CHECKPOINT if DEFAULT_CHECKPOINT.is_file() else None)
                extra = {"checkpoint": checkpoint or random_checkpoint(Path(scratch), scene.voxel_size), "device": "cpu"}
                result["settings"]["learned_checkpoint"] = (
                    str(checkpoint) if checkpoint else "random initialisation (timing only)")
            variants = {name: extra} if name != "learned" else {name: extra, "learned_bfloat16": extra | {"bfloat16": True}}
            for label, options in variants.items():
                utility = make_utility(name, **context, **options)
                result["utilities"][label] = {
                    batch: time_scores(utility, voxel_map, candidates, args.repeats) for batch, candidates in poses.items()}
    camera.close()
    result["settings"]["load_average_1min_end"] = round(os.getloadavg()[0], 2)
    json.dump(result, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
