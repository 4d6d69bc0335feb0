"""Training throughput of ``l2s train``, old tree vs new, in one run: samples trained per CPU second.

    python eval/bench_train.py --baseline COMMIT [--data DIR] [--epochs 2] [--repeats 2] [--threads 1] [--out JSON]

The old path is the ``l2s_mj`` package of ``--baseline`` (before ``--precision``), unpacked with
``git archive`` into a temporary folder; the new one is this tree's. Each run trains ``--epochs``
epochs of ``l2s train``'s loop (``train()``) on the same dataset folder (``--data``; generated when
missing: 4 oracle episodes of 100 steps on washington2 at 320x240, seed 0) in a process of its own
with ``--threads`` torch threads; the runs alternate in ABBA order. Runs: the old tree's default
(float32) and with bfloat16 asked for; the new tree's default (``--precision auto``: bfloat16
autocast on a CPU with AMX or AVX512-BF16, float32 elsewhere), with float32 asked for, and with
bfloat16 asked for. Pairs: ``default`` (what a user gets), ``float32`` (the same float32 code in both
trees: its ratio is near 1 and its losses must be equal, the "same results in float32" check) and
``bfloat16`` (the same autocast code in both trees).

Two rates per run: ``training`` is training samples times epochs over the CPU seconds spent in the
epoch loops (``_train_epoch`` and ``_validate``, validation included): what a long run converges
to. ``whole_call`` is over the CPU seconds of the whole ``train()`` call, which adds its one-time
setup (the evaluation-scene check, the first optimiser step's imports, writing the checkpoint, its
README and plot). Modules every run imports in any tree (torch._dynamo, scipy.stats, matplotlib,
mujoco) are imported before the clocks start. Prints one JSON object with the medians and their
ratios, the CPU and whether it has native bfloat16.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_datagen import unpack_baseline  # eval/bench_datagen.py: the baseline commit's package

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import json, sys, time
import torch
a = json.loads(sys.argv[1])
torch.set_num_threads(a["threads"])
import matplotlib.pyplot, mujoco, scipy.stats, torch._dynamo  # imported by every tree: kept off the clocks
import l2s_mj.learning.train as training
from l2s_mj.learning.train import TrainConfig, train
try:
    from l2s_mj.cli.learning import _training_bfloat16
    bfloat16 = _training_bfloat16(a["precision"], "cpu")
except ImportError:  # the old tree: float32 unless bfloat16 is asked for
    bfloat16 = a["precision"] == "bfloat16"
loops = [0.0]
def timed(function):
    def run(*args, **kwargs):
        start = time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            loops[0] += time.process_time() - start
    return run
training._train_epoch, training._validate = timed(training._train_epoch), timed(training._validate)
config = TrainConfig(max_epochs=a["epochs"], patience=a["epochs"], seed=0, bfloat16=bfloat16)
cpu = time.process_time()
result = train([a["data"]], a["out"], config, resume=False, progress=False)
cpu = time.process_time() - cpu
print(json.dumps({"cpu_seconds": cpu, "loop_cpu_seconds": loops[0], "bfloat16": bfloat16,
                  "losses": [[row["train_loss"], row["val_loss"]] for row in result.history]}))
"""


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


def run_arm(tree: Path, data: Path, precision: str, threads: int, epochs: int, out: Path) -> dict:
    payload = json.dumps({"data": str(data), "out": str(out), "precision": precision, "threads": threads,
                          "epochs": epochs})
    done = subprocess.run([sys.executable, "-c", CHILD, payload], cwd=tree, capture_output=True, text=True,
                          env={"PYTHONPATH": str(tree), "MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"})
    if done.returncode:
        raise SystemExit(f"bench_train: the {tree} run failed: {done.stderr.strip().splitlines()[-1]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


RUNS = {"old_default": ("old", "float32"), "old_bfloat16": ("old", "bfloat16"),
        "new_default": ("new", "auto"), "new_float32": ("new", "float32"), "new_bfloat16": ("new", "bfloat16")}
PAIRS = {"default": ("new_default", "old_default"), "float32": ("new_float32", "old_default"),
         "bfloat16": ("new_bfloat16", "old_bfloat16")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT / "build" / "bench_train" / "data"))
    parser.add_argument("--baseline", required=True, help="commit of the old path (the code without the change measured)")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args()
    data = ensure_data(Path(args.data))
    trained = train_samples(data) * args.epochs
    rates: dict = {rate: {run: [] for run in RUNS} for rate in ("training", "whole_call")}
    precision_used, losses = {}, {}
    with tempfile.TemporaryDirectory() as scratch:
        trees = {"old": unpack_baseline(args.baseline, Path(scratch) / "old"), "new": ROOT}
        for repeat in range(args.repeats):
            sides = ("old", "new") if repeat % 2 == 0 else ("new", "old")
            for side in sides:
                for run, (tree, precision) in RUNS.items():
                    if tree != side:
                        continue
                    row = run_arm(trees[tree], data, precision, args.threads, args.epochs, Path(scratch) / f"{run}.pt")
                    rates["training"][run].append(trained / row["loop_cpu_seconds"])
                    rates["whole_call"][run].append(trained / row["cpu_seconds"])
                    precision_used[run] = "bfloat16" if row["bfloat16"] else "float32"
                    losses.setdefault(run, row["losses"])
    medians = {rate: {run: statistics.median(values) for run, values in runs.items()} for rate, runs in rates.items()}
    from l2s_mj.executor import cpu_model
    from l2s_mj.utilities.learned import cpu_supports_bfloat16

    result = {"benchmark": "train", "command": "python eval/bench_train.py " + " ".join(sys.argv[1:]),
              "cpu": cpu_model(), "native_bfloat16": cpu_supports_bfloat16(), "threads": args.threads,
              "baseline": args.baseline, "epochs": args.epochs, "samples_trained_per_run": trained,
              "repeats": args.repeats, "precision": precision_used,
              "samples_per_cpu_second": {rate: {run: [round(v, 2) for v in values] for run, values in runs.items()}
                                         for rate, runs in rates.items()},
              "median": {rate: {run: round(v, 2) for run, v in runs.items()} for rate, runs in medians.items()},
              "speedup": {rate: {pair: round(runs[new] / runs[old], 3) for pair, (new, old) in PAIRS.items()}
                          for rate, runs in medians.items()},
              "float32_losses_equal": losses["new_float32"] == losses["old_default"],
              "losses": losses}
    text = json.dumps(result, indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
