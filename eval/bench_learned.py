"""Time for the learned utility to score 64 candidates (multi-scale input extraction + forward
pass), float32 vs bfloat16 autocast, each also with BatchNorm folded into the convs
(``ScoreNet.folded()``), and Spearman's rho of both precisions on a held-out set; JSON.

    python eval/bench_learned.py [--checkpoint CKPT] [--data DIR] [--scene default] [--candidates 64]
                                 [--repeats 20] [--threads 2]

The map is a real one: a short frontier-driven episode on ``--scene``; the candidates are random
lattice poses around its last pose. Without ``--checkpoint`` the shipped checkpoint is used when
present, else a freshly initialised ScoreNet (timing only). With ``--data`` (a dataset folder),
rho is computed on the checkpoint's held-out episodes of that dataset when it was trained on it,
else on all of it. Timings depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TARGET_MS = 60.0
RHO_TOLERANCE = 0.005
SHIPPED = Path(__file__).resolve().parents[1] / "l2s_mj" / "data" / "checkpoints" / "learned.pt"


class _LastMap:
    """Episode observer keeping the map and pose of the latest step."""

    def on_step(self, state) -> None:
        self.map, self.pose = state.map, np.asarray(state.pose, dtype=np.float64)


def explored_map(scene: str, steps: int, camera):
    """The map after a short frontier episode, and its last pose."""
    from l2s_mj.episode import EpisodeConfig, run_episode

    last = _LastMap()
    run_episode(EpisodeConfig(scene=scene, utility="frontier", steps=steps, camera=camera), observer=last)
    return last.map, last.pose


def candidate_poses(voxel_map, last_pose: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """``count`` random poses within 5 m of ``last_pose`` (inside the map grid), yaw on the 5 deg lattice."""
    rng = np.random.default_rng(seed)
    poses = np.tile(last_pose, (count, 1))
    poses[:, :3] += rng.uniform(-5.0, 5.0, size=(count, 3)) * np.array([1.0, 1.0, 0.3])
    margin = voxel_map.grid.resolution
    poses[:, :3] = np.clip(poses[:, :3], voxel_map.grid.origin_array + margin, voxel_map.grid.bounds_max - margin)
    poses[:, 3] = rng.integers(0, 72, size=count) * 5.0
    return poses


def time_scoring(model, voxel_map, poses, multiscale, repeats: int, dtype) -> dict:
    """Median/min milliseconds of input extraction, forward pass and both together."""
    import torch

    from l2s_mj.mapping import multiscale_input

    extract, forward = [], []
    with torch.inference_mode():
        for repeat in range(repeats + 2):
            start = time.perf_counter()
            inputs = multiscale_input(voxel_map, poses, multiscale)
            middle = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == "bfloat16"):
                model(inputs).float()
            end = time.perf_counter()
            if repeat >= 2:
                extract.append(middle - start)
                forward.append(end - middle)
    total = np.add(extract, forward) * 1e3
    return {
        "extract_ms": float(np.median(extract) * 1e3),
        "forward_ms": float(np.median(forward) * 1e3),
        "total_ms": float(np.median(total)),
        "total_ms_min": float(np.min(total)),
        "meets_target": bool(np.median(total) <= TARGET_MS),
    }


def heldout_rho(checkpoint: Path, data: Path) -> dict:
    """Spearman's rho of float32 and bfloat16 predictions on the held-out part of ``data``."""
    import torch

    from l2s_mj.learning.evaluate import evaluate_checkpoint

    rows = {}
    for name, dtype in (("float32", None), ("bfloat16", torch.bfloat16)):
        result = evaluate_checkpoint(checkpoint, [data], autocast_dtype=dtype)
        held = [r for r in result["rows"] if r["name"].endswith(" test")] or result["rows"]
        rows[name] = held[0]
    difference = abs(rows["float32"]["spearman"] - rows["bfloat16"]["spearman"])
    return {
        "set": rows["float32"]["name"],
        "samples": rows["float32"]["samples"],
        "rho_float32": rows["float32"]["spearman"],
        "rho_bfloat16": rows["bfloat16"]["spearman"],
        "rho_difference": difference,
        "within_tolerance": bool(difference <= RHO_TOLERANCE),
    }


def main(argv=None) -> int:
    import torch

    from l2s_mj.geometry import CameraSpec
    from l2s_mj.mapping import MultiScaleConfig
    from l2s_mj.scorenet import ScoreNet, load_checkpoint

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED if SHIPPED.is_file() else None)
    parser.add_argument("--data", type=Path, default=None, help="dataset folder for the rho comparison")
    parser.add_argument("--scene", default="default")
    parser.add_argument("--map-steps", type=int, default=10)
    parser.add_argument("--candidates", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    if args.checkpoint is not None:
        model, _ = load_checkpoint(args.checkpoint)
    else:
        model = ScoreNet().eval()
    folded = model.folded()
    voxel_map, last_pose = explored_map(args.scene, args.map_steps, CameraSpec(160, 120, 90.0))
    poses = candidate_poses(voxel_map, last_pose, args.candidates)
    multiscale = MultiScaleConfig()
    report = {
        "benchmark": "learned utility: score candidates (input extraction + forward pass)",
        "candidates": args.candidates,
        "checkpoint": str(args.checkpoint) if args.checkpoint else "random init (no checkpoint)",
        "scene": args.scene,
        "threads": args.threads,
        "target_ms": TARGET_MS,
        "machine": {"processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                    "torch": torch.__version__},
        "float32": time_scoring(model, voxel_map, poses, multiscale, args.repeats, "float32"),
        "bfloat16": time_scoring(model, voxel_map, poses, multiscale, args.repeats, "bfloat16"),
        "float32_bn_folded": time_scoring(folded, voxel_map, poses, multiscale, args.repeats, "float32"),
        "bfloat16_bn_folded": time_scoring(folded, voxel_map, poses, multiscale, args.repeats, "bfloat16"),
        "note": "wall-clock under shared load; median of the repeats",
    }
    if args.data is not None and args.checkpoint is not None:
        report["spearman"] = heldout_rho(args.checkpoint, args.data)
    else:
        report["spearman"] = None
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
