"""Training throughput of ``l2s train``, old tree vs new, in one run: samples trained per CPU second.

    python eval/bench_train.py [--data DIR] --baseline COMMIT [--repeats 2] [--threads 2] [--out JSON]

The old path is the ``l2s_mj`` package of ``--baseline`` (before ``--precision``), unpacked with
``git archive`` into a temporary folder; the new one is this tree's. Each arm trains one epoch of
``l2s train``'s loop on the same dataset folder (``--data``; generated when missing: 4 oracle
episodes of 100 steps on washington2 at 320x240, seed 0) in a process of its own with
``--threads`` torch threads, and the runs alternate in ABBA order. Arms: each tree's default
precision (old: float32; new: ``--precision auto``, bfloat16 autocast on a CPU with AMX or
AVX512-BF16, float32 elsewhere, so there both trees run the same float32 code), and both trees
with bfloat16 asked for (the same autocast code: a ratio near 1 says the gain of the first pair
is the precision). The rate is training samples times epochs over the CPU seconds of ``train()``
(validation pass included). Prints one JSON object with the medians and their ratios, the CPU
and whether it has native bfloat16.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import json, sys, time
import torch
a = json.loads(sys.argv[1])
torch.set_num_threads(a["threads"])
from l2s_mj.learning.train import TrainConfig, train
try:
    from l2s_mj.cli.learning import _training_bfloat16
    bfloat16 = _training_bfloat16(a["precision"], "cpu")
except ImportError:  # the old tree: float32 unless bfloat16 is asked for
    bfloat16 = a["precision"] == "bfloat16"
config = TrainConfig(max_epochs=1, patience=1, seed=0, bfloat16=bfloat16)
cpu = time.process_time()
result = train([a["data"]], a["out"], config, resume=False, progress=False)
cpu = time.process_time() - cpu
print(json.dumps({"cpu_seconds": cpu, "bfloat16": bfloat16}))
"""


def unpack_baseline(commit: str, into: Path) -> Path:
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "l2s_mj"], capture_output=True, check=True)
    with tarfile.open(fileobj=BytesIO(archive.stdout)) as tar:
        tar.extractall(into, filter="data")
    return into


def ensure_data(folder: Path) -> Path:
    """The benchmark's dataset folder, generated with the new tree when missing."""
    if not (folder / "manifest.json").is_file():
        subprocess.run([sys.executable, "-m", "l2s_mj", "datagen", "--scene", "washington2", "--samples", "1000000000",
                        "--episodes", "4", "--steps", "100", "--width", "320", "--height", "240", "--seed", "0",
                        "--workers", "1", "--quiet", "--out", str(folder)], cwd=ROOT, check=True)
    return folder


def train_samples(folder: Path) -> int:
    """Samples in the training split (what one epoch trains on)."""
    from l2s_mj.learning.dataset import ShardedDataset

    train, _ = ShardedDataset([folder]).split(0.2, 0)
    return len(train)


def run_arm(tree: Path, data: Path, precision: str, threads: int, out: Path) -> dict:
    payload = json.dumps({"data": str(data), "out": str(out), "precision": precision, "threads": threads})
    done = subprocess.run([sys.executable, "-c", CHILD, payload], cwd=tree, capture_output=True, text=True,
                          env={"PYTHONPATH": str(tree), "MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"})
    if done.returncode:
        raise SystemExit(f"bench_train: the {tree} run failed: {done.stderr.strip().splitlines()[-1]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def cpu_name() -> str:
    text = Path("/proc/cpuinfo").read_text()
    return next(line.split(":", 1)[1].strip() for line in text.splitlines() if line.startswith("model name"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT / "build" / "bench_train" / "data"))
    parser.add_argument("--baseline", required=True, help="commit of the old path (the code without the change measured)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args()
    data = ensure_data(Path(args.data))
    samples = train_samples(data)
    arms = {"default": ("float32", "auto"), "bfloat16": ("bfloat16", "bfloat16")}
    rates: dict = {f"{arm}_{side}": [] for arm in arms for side in ("old", "new")}
    precision_used = {}
    with tempfile.TemporaryDirectory() as scratch:
        old = unpack_baseline(args.baseline, Path(scratch) / "old")
        trees = {"old": old, "new": ROOT}
        for repeat in range(args.repeats):
            order = ("old", "new") if repeat % 2 == 0 else ("new", "old")
            for arm, (old_precision, new_precision) in arms.items():
                for side in order:
                    precision = old_precision if side == "old" else new_precision
                    row = run_arm(trees[side], data, precision, args.threads, Path(scratch) / f"{side}-{arm}.pt")
                    rates[f"{arm}_{side}"].append(samples / row["cpu_seconds"])
                    precision_used[f"{arm}_{side}"] = "bfloat16" if row["bfloat16"] else "float32"
    medians = {key: statistics.median(values) for key, values in rates.items()}
    from l2s_mj.utilities.learned import cpu_supports_bfloat16

    result = {"benchmark": "train", "command": "python eval/bench_train.py " + " ".join(sys.argv[1:]),
              "cpu": cpu_name(), "native_bfloat16": cpu_supports_bfloat16(), "threads": args.threads,
              "baseline": args.baseline, "train_samples_per_epoch": samples, "repeats": args.repeats,
              "precision": precision_used,
              "samples_per_cpu_second": {key: [round(v, 2) for v in values] for key, values in rates.items()},
              "median": {key: round(value, 2) for key, value in medians.items()},
              "speedup_default": round(medians["default_new"] / medians["default_old"], 3),
              "speedup_bfloat16_both": round(medians["bfloat16_new"] / medians["bfloat16_old"], 3)}
    text = json.dumps(result, indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
