"""Datagen throughput, old path vs new, in one run: samples/s per core and whether the samples agree.

    python eval/bench_datagen.py [--scene washington2] [--width 640 --height 480] [--episodes 2]
                                 [--steps 100] --baseline COMMIT [--repeats 2] [--out JSON]

The old path is the ``l2s_mj`` package of ``--baseline`` (e.g. main before the change measured),
unpacked with ``git archive`` into a temporary folder; the new one is this tree's. Each path first
runs a 2-step warm-up (numba compiles into its own cache), then the runs alternate old, new, new,
old, old, new ... (so that neither path always runs first) on one worker (``run_datagen(..., workers=1)``) in the environment of that path's pool workers
(its ``WORKER_ENV``), so both see the same machine load. Each run's
process first generates one 0-step episode (``start_cpu_seconds``, the process start: the lazy
imports of torch, scipy and the scene builder, numba's cache loads, the first GL context, and that
episode), then the timed run. Rates per run, per-episode set-up included: samples per second of wall time (what
``l2s datagen`` reports per core on an idle machine), samples per CPU second of the process (all
its threads, the renderer's included: the per-core rate of a running datagen worker, which a
loaded, shared machine distorts less than the wall rate, though still by 10-30 % per kernel
through shared caches), and samples per CPU second with the process start counted. The best run of each path is the least disturbed by other jobs; its speed-up is given beside
the medians'. Every run's shards are compared array by array with the first old
run's: ``identical`` is true when all samples (inputs, targets, steps, poses, ObsSurf) are equal.
Both paths read the same scene folder. Timings depend on the machine's load; the JSON records it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import json, os, sys, time
try:
    from l2s_mj.executor import WORKER_ENV
except ImportError:  # trees before the executor room kept it in datagen
    from l2s_mj.learning.datagen import WORKER_ENV
os.environ.update(WORKER_ENV)
from l2s_mj.geometry import CameraSpec
from l2s_mj.learning.datagen import DatagenConfig, run_datagen
a = json.loads(sys.argv[1])
config = DatagenConfig(scene=a["scene"], samples=10**9, steps=a["steps"], seed=a["seed"], max_episodes=a["episodes"],
                       camera=CameraSpec(a["width"], a["height"], 90.0))
cpu = time.process_time()
run_datagen(DatagenConfig(scene=a["scene"], samples=10**9, steps=0, seed=a["seed"] + 1, max_episodes=1,
                          camera=config.camera), a["out"] + "-start", workers=1, progress=False)
start = time.process_time() - cpu
cpu = time.process_time()
result = run_datagen(config, a["out"], workers=1, progress=False)
cpu = time.process_time() - cpu
print(json.dumps({"samples": result.samples, "seconds": result.seconds, "cpu_seconds": cpu,
                  "start_cpu_seconds": start, "bytes_per_sample": result.bytes_per_sample}))
"""


def unpack_baseline(commit: str, into: Path) -> Path:
    """The ``l2s_mj`` package of ``commit`` under ``into``."""
    archive = subprocess.run(["git", "archive", "--format=tar", commit, "l2s_mj"], cwd=ROOT, check=True,
                             capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into


def run_datagen(tree: Path, scene: str, out: Path, args, episodes: int, steps: int) -> dict:
    """One datagen run on one worker in ``tree`` (its working directory and path, so that no other
    tree's package shadows it): samples, wall and CPU seconds."""
    env = dict(os.environ, PYTHONPATH=str(tree), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    settings = {"scene": scene, "steps": steps, "seed": args.seed, "episodes": episodes, "width": args.width,
                "height": args.height, "out": str(out)}
    done = subprocess.run([sys.executable, "-c", CHILD, json.dumps(settings)], env=env, cwd=tree, capture_output=True,
                          text=True)
    if done.returncode:
        raise SystemExit(f"datagen in {tree} failed: {done.stderr.strip().splitlines()[-1:]}")
    run = json.loads(done.stdout.strip().splitlines()[-1])
    run["samples_per_second"] = run["samples"] / run["seconds"]
    run["samples_per_cpu_second"] = run["samples"] / run["cpu_seconds"]
    run["samples_per_cpu_second_with_start"] = run["samples"] / (run["cpu_seconds"] + run["start_cpu_seconds"])
    return run


def shard_arrays(folder: Path) -> dict:
    """Every shard's arrays of a dataset folder, by shard name."""
    from l2s_mj.learning.dataset import SHARD_DIR, read_shard

    return {path.name: read_shard(path) for path in sorted((folder / SHARD_DIR).glob("*.h5"))}


def depth_frame_cpu_ms(scene: str, width: int, height: int, rounds: int = 3, poses: int = 30) -> dict:
    """CPU milliseconds per depth frame of a bare ``mujoco.Renderer`` with the model's multisampling
    and without (offsamples 0), alternating; and whether the two give the same depth."""
    import mujoco

    from l2s_mj.geometry import CameraSpec, Pose
    from l2s_mj.scenes import load_scene
    from l2s_mj.sensor import DepthCamera
    from l2s_mj.starts import start_poses

    loaded = load_scene(scene)
    chosen = [Pose.from_array(p) for p in start_poses(loaded, poses, 0)]
    times, frames, samples = {"msaa": [], "no_msaa": []}, {}, None
    for _ in range(rounds):
        for name in times:
            model = mujoco.MjModel.from_xml_path(str(loaded.xml_path))
            samples = int(model.vis.quality.offsamples)
            model.vis.quality.offsamples = samples if name == "msaa" else 0
            poser = DepthCamera(model, CameraSpec(width, height, 90.0), backend="raycast")
            with mujoco.Renderer(model, height=height, width=width) as renderer:
                renderer.enable_depth_rendering()
                depth = []
                started = time.process_time()
                for pose in chosen:
                    poser.set_pose(pose)
                    renderer.update_scene(poser.data, poser.camera_ids[0])
                    depth.append(renderer.render())
                times[name].append(1e3 * (time.process_time() - started) / len(chosen))
            frames[name] = depth
    same = all(np.array_equal(a, b) for a, b in zip(frames["msaa"], frames["no_msaa"]))
    return {"model_offsamples": samples, "poses": poses, **{f"{k}_cpu_ms": statistics.median(v) for k, v in times.items()},
            "same_depth": bool(same)}


def same_samples(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        np.array_equal(a[name][field], b[name][field]) for name in a for field in a[name])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="washington2", help="scene name or folder (default washington2)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--baseline", required=True, help="commit of the old path (the code without the change measured)")
    parser.add_argument("--repeats", type=int, default=2, help="runs per path (alternating)")
    parser.add_argument("--out", default=None, help="write the JSON here too")
    args = parser.parse_args()

    from l2s_mj.executor import cpu_model
    from l2s_mj.io import atomic_write_json
    from l2s_mj.scenes import load_scene

    scene_dir = str(Path(load_scene(args.scene).dir).resolve())
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-datagen-") as temp:
        temp = Path(temp)
        trees = {"old": unpack_baseline(args.baseline, temp / "old"), "new": ROOT}
        for name, tree in trees.items():
            run_datagen(tree, scene_dir, temp / f"warmup-{name}", args, 1, 2)
        runs = {"old": [], "new": []}
        reference = None
        identical = True
        for repeat in range(args.repeats):
            for name, tree in (trees.items() if repeat % 2 == 0 else reversed(trees.items())):
                out = temp / f"{name}-{repeat}"
                runs[name].append(run_datagen(tree, scene_dir, out, args, args.episodes, args.steps))
                arrays = shard_arrays(out)
                reference = arrays if reference is None else reference
                identical &= same_samples(reference, arrays)
    def rates(key: str) -> dict:
        values = {name: [round(run[key], 3) for run in rows] for name, rows in runs.items()}
        medians = {name: statistics.median(v) for name, v in values.items()}
        best = {name: max(v) for name, v in values.items()}
        return {"runs": values, "median": medians, "speedup": medians["new"] / medians["old"], "best": best,
                "speedup_of_best": best["new"] / best["old"]}

    result = {
        "command": "python " + " ".join([Path(__file__).relative_to(ROOT).as_posix(), *sys.argv[1:]]),
        "scene": args.scene, "camera": [args.width, args.height], "episodes": args.episodes, "steps": args.steps,
        "seed": args.seed, "baseline": args.baseline,
        "samples_per_run": runs["new"][0]["samples"],
        "samples_per_cpu_second": rates("samples_per_cpu_second"),
        "samples_per_cpu_second_with_start": rates("samples_per_cpu_second_with_start"),
        "start_cpu_seconds": rates("start_cpu_seconds")["median"],
        "samples_per_second_one_worker": rates("samples_per_second"),
        "identical_samples": bool(identical),
        "depth_frame": depth_frame_cpu_ms(args.scene, args.width, args.height),
        "bytes_per_sample": runs["new"][0]["bytes_per_sample"],
        "cpu": cpu_model(), "cores": os.cpu_count(),
        "load_average_before_after": [list(load_before), list(os.getloadavg())],
    }
    if args.out:
        atomic_write_json(args.out, result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
