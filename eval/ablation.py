"""Ablation of the learned utility (issue 16): training data x scale x input layout -> Spearman's rho
per held-out city and efficiency (learned / oracle) on the held-out scenes; JSON and a markdown table.

    python eval/ablation.py --out DIR [--scales 200000 1000000] [--arms one_city procedural procedural_osm]
        [--layouts centred forward] [--cities eval/configs/cities_1m.toml] [--workers N]
        [--epochs 30 --patience 3] [--heldout-episodes 4 --heldout-steps 100]
        [--efficiency-starts 4 --efficiency-steps 100] [--init CHECKPOINT] [--json eval/results/ablation.json]

Arms: ``one_city`` (washington2 only), ``procedural`` (the cities file's new layouts of every style
and its catalogue scenes), ``procedural_osm`` (the same plus its OSM training scenes). Layouts:
``centred`` (the input grid centred on the camera, as the shipped network) and ``forward`` (pushed
forward by 3/8 of its extent, as in the authors' code). Each arm and layout has its own dataset
folders under ``DIR/data``; the scales are run smallest first and each larger scale continues the
same folders (datagen is deterministic and resumable, so a smaller scale's episodes are a prefix of
a larger one's). Held-out sets: ``--heldout-episodes`` oracle episodes, seed 100, on washington2
(held-out episodes of the training city) and on every evaluation scene
(``l2s_mj.learning.cities.EVALUATION_SCENES``, never in any arm's training data). Efficiency: the
learned utility's final ObsSurf over the oracle's, as a ratio of means over ``--efficiency-starts``
manifest starts of ``--efficiency-steps`` steps per evaluation scene (0 starts: not measured).
``--init CHECKPOINT`` fine-tunes every cell's model from that checkpoint's weights (``l2s train
--init``) instead of training from scratch, and adds a first row per layout: the checkpoint itself,
unchanged, on the same held-out sets and starts (arm ``init``, scale = the new samples, 0), the
baseline a fine-tuned row has to beat. Everything is resumable: a rerun with the same ``--out`` reuses finished datasets, models and oracle
episodes. Each held-out generation and each table cell runs in a fresh process.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

from l2s_mj.executor import Executor, cpu_model
from l2s_mj.learning.cities import TRAINING_CITY

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]

ARMS = ("one_city", "procedural", "procedural_osm")
LAYOUTS = {"centred": 0.0, "forward": 0.375}


def training_folders(arm: str, layout: str, scale: int, args) -> list[Path]:
    """Generate (or continue) the arm's training data up to ``scale`` samples; its dataset folders."""
    from l2s_mj.learning.cities import CitiesConfig, run_cities
    from l2s_mj.learning.datagen import DatagenConfig, run_datagen

    base = Path(args.out) / "data" / layout / arm
    shift = LAYOUTS[layout]
    if arm == "one_city":
        config = DatagenConfig(scene=TRAINING_CITY, samples=scale, steps=args.steps, seed=0, camera=args.camera,
                               forward_shift=shift)
        run_datagen(config, base / TRAINING_CITY, workers=args.workers, progress=False)
        return [base / TRAINING_CITY]
    cities = CitiesConfig.from_toml(args.cities, samples=scale, forward_shift=shift, steps=args.steps,
                                    width=args.camera.width, height=args.camera.height,
                                    **({"osm": ()} if arm == "procedural" else {}))
    run_cities(cities, base, workers=args.workers, progress=False, scenes_dir=Path(args.out) / "scenes")
    return sorted(path for path in (base / "data").iterdir() if (path / "manifest.json").is_file())


def heldout_folders(layout: str, args) -> dict[str, Path]:
    """The held-out sets of one layout, by scene."""
    from l2s_mj.learning.cities import heldout_sets

    return heldout_sets(Path(args.out) / "heldout", args.heldout_episodes, args.heldout_steps, args.camera,
                        args.workers, forward_shift=LAYOUTS[layout])


def call(function, *args):
    """``function(*args)``: the one task kind of the ablation's executor."""
    return function(*args)


def train_model(folders: list[Path], path: Path, args) -> dict:
    """Train (or resume) one model; its training summary."""
    from l2s_mj.learning.train import TrainConfig, train

    config = TrainConfig(max_epochs=args.epochs, patience=args.patience, seed=0, bfloat16=args.bf16,
                         device="cuda" if _cuda() else "cpu", init_checkpoint=args.init)
    started = time.perf_counter()
    result = train(folders, path, config, progress=False)
    return {"epochs": result.epochs, "best_epoch": result.best_epoch, "best_val_loss": result.best_val_loss,
            "seconds": time.perf_counter() - started}


def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()


def rho_per_scene(checkpoint: Path, heldout: dict[str, Path]) -> dict:
    from l2s_mj.learning.evaluate import evaluate_checkpoint

    rows = evaluate_checkpoint(checkpoint, list(heldout.values()))["rows"]
    by_folder = {str(folder): scene for scene, folder in heldout.items()}
    return {by_folder[row["dataset"]]: {"spearman": row["spearman"], "loss": row["loss"], "samples": row["samples"]}
            for row in rows}


def final_obs_surf(scene: str, utility: str, start: int, args, checkpoint: Path | None = None) -> float:
    from l2s_mj.episode import EpisodeConfig, run_episode

    config = EpisodeConfig(scene=scene, utility=utility, steps=args.efficiency_steps, camera=args.camera,
                           start_index=start, checkpoint=str(checkpoint) if checkpoint else None)
    return float(run_episode(config).obs_surf[-1])


def efficiency(checkpoint: Path, args) -> dict:
    """Learned / oracle final ObsSurf (ratio of means over the starts) per evaluation scene; the
    oracle's episodes are kept in ``DIR/oracle_obs_surf.json`` for the other models."""
    from l2s_mj.io import atomic_write_json
    from l2s_mj.learning.cities import EVALUATION_SCENES

    cache = Path(args.out) / "oracle_obs_surf.json"
    oracle = json.loads(cache.read_text()) if cache.is_file() else {}
    ratios = {}
    for scene in EVALUATION_SCENES:
        starts = range(args.efficiency_starts)
        keys = [f"{scene}/{start}/{args.efficiency_steps}/{args.width}x{args.height}" for start in starts]
        for start, key in zip(starts, keys):
            if key not in oracle:
                oracle[key] = final_obs_surf(scene, "oracle", start, args)
                atomic_write_json(cache, oracle)
        learned = sum(final_obs_surf(scene, "learned", start, args, checkpoint) for start in starts)
        reference = sum(oracle[key] for key in keys)
        ratios[scene] = learned / reference if reference > 0 else None
    return ratios


def run_cell(arm: str, layout: str, scale: int, heldout: dict, args) -> dict:
    """One table row: the arm's data at ``scale``, its model, rho per held-out set, efficiency."""
    from l2s_mj.learning.dataset import ShardedDataset

    folders = training_folders(arm, layout, scale, args)
    tag = "-init" if args.init else ""
    model = Path(args.out) / "models" / f"{arm}-{layout}-{scale}{tag}.pt"
    summary = train_model(folders, model, args)
    row = {"arm": arm, "layout": layout, "forward_shift": LAYOUTS[layout], "scale": scale,
           "train_samples": len(ShardedDataset(folders)), "cities": len(folders), "init": args.init, **summary}
    return evaluated(row, model, heldout, args)


def evaluated(row: dict, checkpoint: Path, heldout: dict, args) -> dict:
    """``row`` with the checkpoint's rho per held-out set and, unless switched off, its efficiency."""
    row["rho"] = rho_per_scene(checkpoint, heldout)
    if args.efficiency_starts:
        row["efficiency"] = efficiency(checkpoint, args)
    return row


def init_row(layout: str, heldout: dict, args) -> dict:
    """The ``--init`` checkpoint as it is, on one layout's held-out sets and starts."""
    row = {"arm": "init", "layout": layout, "forward_shift": LAYOUTS[layout], "scale": 0, "train_samples": 0,
           "cities": 0, "init": args.init}
    return evaluated(row, Path(args.init), heldout, args)


def markdown(rows: list[dict], scenes: list[str]) -> str:
    lines = ["| arm | layout | samples | " + " | ".join(f"rho {s}" for s in scenes) + " | efficiency (mean) |",
             "|" + " --- |" * (4 + len(scenes))]
    for row in rows:
        rhos = [row["rho"].get(s, {}).get("spearman") for s in scenes]
        cells = [f"{v:.3f}" if v is not None else "-" for v in rhos]
        ratios = [v for v in row.get("efficiency", {}).values() if v is not None]
        mean = f"{sum(ratios) / len(ratios):.3f}" if ratios else "-"
        lines.append(f"| {row['arm']} | {row['layout']} | {row['train_samples']} | " + " | ".join(cells) + f" | {mean} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    from l2s_mj.geometry import CameraSpec
    from l2s_mj.io import atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="working folder (datasets, held-out sets, models)")
    parser.add_argument("--scales", type=int, nargs="+", default=[200_000, 1_000_000])
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS))
    parser.add_argument("--layouts", nargs="+", choices=tuple(LAYOUTS), default=list(LAYOUTS))
    parser.add_argument("--cities", default=str(ROOT / "eval" / "configs" / "cities_1m.toml"))
    parser.add_argument("--workers", type=int, default=None, help="datagen workers (default: all cores)")
    parser.add_argument("--steps", type=int, default=200, help="training episode length")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--patience", type=int, default=3)
    parser.add_argument("--bf16", action="store_true", help="bfloat16 autocast in training")
    parser.add_argument("--heldout-episodes", type=int, default=4)
    parser.add_argument("--heldout-steps", type=int, default=100)
    parser.add_argument("--efficiency-starts", type=int, default=4)
    parser.add_argument("--efficiency-steps", type=int, default=100)
    parser.add_argument("--init", default=None, metavar="CHECKPOINT",
                        help="fine-tune every model from this checkpoint, and report it unchanged as a first row")
    parser.add_argument("--label", default="full scale", help="what the run is (recorded in the JSON)")
    parser.add_argument("--json", default=None, help="write the JSON here too")
    args = parser.parse_args()
    args.camera = CameraSpec(args.width, args.height, 90.0)

    started = time.perf_counter()
    rows = []
    # each step in a fresh process, so that no step's maps outlive it
    with Executor(call, label="ablation", fresh_process_per_task=True) as executor:
        def in_own_process(function, *arguments):
            executor.submit(function, *arguments)
            return executor.next_result()

        heldout = {layout: in_own_process(heldout_folders, layout, args) for layout in args.layouts}
        if args.init:
            for layout in args.layouts:
                rows.append(in_own_process(init_row, layout, heldout[layout], args))
                print(json.dumps(rows[-1]), file=sys.stderr)
        for scale in sorted(args.scales):
            for layout in args.layouts:
                for arm in args.arms:
                    rows.append(in_own_process(run_cell, arm, layout, scale, heldout[layout], args))
                    print(json.dumps(rows[-1]), file=sys.stderr)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    scenes = list(next(iter(heldout.values())))
    result = {
        "label": args.label,
        "command": "python " + " ".join([Path(__file__).relative_to(ROOT).as_posix(), *sys.argv[1:]]),
        "settings": {k: v for k, v in vars(args).items() if k != "camera"},
        "heldout_scenes": scenes, "rows": rows, "table": markdown(rows, scenes),
        "wall_seconds": time.perf_counter() - started, "cpu_seconds": children.ru_utime + children.ru_stime,
        "cpu": cpu_model(), "cores": os.cpu_count(), "load_average_end": list(os.getloadavg()),
    }
    if args.json:
        atomic_write_json(args.json, result)
    print(json.dumps(result, indent=1))
    sys.stdout.write(result["table"])


if __name__ == "__main__":
    main()
