"""``l2s datagen``, ``l2s train``, ``l2s learn`` and ``l2s eval-model``: the learning room's commands."""

from __future__ import annotations

import json
import sys

from l2s_mj.cli.planner_options import add_planner_arguments, changed_planner_options
from l2s_mj.episode import MAX_SEED
from l2s_mj.errors import L2SError, check_float, check_int
from l2s_mj.geometry import CameraSpec
from l2s_mj.io import output_file
from l2s_mj.learning.cities import CitiesConfig, run_cities
from l2s_mj.learning.datagen import DatagenConfig, run_datagen
from l2s_mj.utilities.learned import BFLOAT16, check_device, resolve_inference_dtype


def register(subparsers) -> None:
    datagen = subparsers.add_parser("datagen", help="generate oracle-labelled samples (x(M, p), s(M, p))")
    datagen.add_argument("--scene", required=True, help="scene name or folder")
    datagen.add_argument("--samples", type=int, required=True, help="stop once the dataset holds this many")
    datagen.add_argument("--out", required=True, help="dataset folder (created, or continued when it exists)")
    datagen.add_argument("--force", action="store_true",
                         help="write into a non-empty --out that is not a dataset (its files are kept)")
    parallel = datagen.add_mutually_exclusive_group()
    parallel.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    parallel.add_argument("--ray", default=None, metavar="ADDRESS",
                          help="run episodes as Ray tasks: a cluster address, or 'local' (all cores)")
    datagen.add_argument("--seed", type=int, help="base seed; episode i gets its own seed from it (default 0)")
    datagen.add_argument("--steps", type=int, help="episode length t_e (default: DatagenConfig's, the paper's)")
    datagen.add_argument("--episodes", type=int, default=None, help="stop after this many episodes in total")
    datagen.add_argument("--width", type=int, help="depth image width (default: CameraSpec's)")
    datagen.add_argument("--height", type=int, help="depth image height (default: CameraSpec's)")
    datagen.add_argument("--hfov", type=float, help="horizontal field of view in degrees (default: CameraSpec's)")
    datagen.add_argument("--ray-bin-deg", type=float, default=None,
                         help="bin depth rays on a yaw/pitch grid of this many degrees (default: the map's)")
    datagen.add_argument("--ray-bin-statistic", default=None,
                         help="the ray kept per bin: median range (default) or minimum range (the authors')")
    datagen.add_argument("--policy", help="utility that drives the episodes: oracle (default) "
                         "(the paper's) or learned (DAgger-style on-policy states; needs --checkpoint)")
    datagen.add_argument("--checkpoint", default=None, help="weights of the learned policy")
    datagen.add_argument("--inference-dtype", help="the learned policy's precision: auto (default: bfloat16 on a CPU "
                         "with AMX or AVX512-BF16, else float32), float32 or bfloat16")
    datagen.add_argument("--starts",
                         help="start policy: informative (default; each episode's seed draws its start) or uniform")
    datagen.add_argument("--input-forward-shift", type=float,
                         help="push the network's input grid forward by this fraction of its extent (default 0: "
                         "centred on the camera; the authors' code: 0.375)")
    datagen.add_argument("--quiet", action="store_true", help="no progress bar")
    add_planner_arguments(datagen)
    datagen.set_defaults(func=run_datagen_command)

    cities = subparsers.add_parser("datagen-cities", help="datagen over many cities: new procedural layouts "
                                   "of every style plus catalogue and OSM scenes, evaluation scenes kept out")
    cities.add_argument("--config", required=True, help="cities TOML (e.g. eval/configs/cities_1m.toml)")
    cities.add_argument("--out", required=True, help="output folder: scenes/NAME and data/NAME per city")
    cities.add_argument("--samples", type=int, default=None, help="total samples (overrides the config's)")
    cities_parallel = cities.add_mutually_exclusive_group()
    cities_parallel.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    cities_parallel.add_argument("--ray", default=None, metavar="ADDRESS", help="run episodes as Ray tasks")
    cities.add_argument("--quiet", action="store_true", help="no progress bar")
    cities.set_defaults(func=run_cities_command)

    train = subparsers.add_parser("train", help="train the ScoreNet on datagen folders")
    train.add_argument("--data", nargs="+", required=True, help="dataset folder(s)")
    train.add_argument("--out", required=True, help="checkpoint path (.pt); logs and plot go beside it")
    train.add_argument("--epochs", type=int, help="maximum epochs (default: TrainConfig's, the paper's)")
    train.add_argument("--patience", type=int, help="early-stopping patience in epochs")
    train.add_argument("--lr", type=float, help="Adam learning rate")
    train.add_argument("--batch-size", type=int, help="mini-batch size")
    train.add_argument("--weight-reg", type=float, help="L2 weight regularisation lambda")
    train.add_argument("--seed", type=int, help="seed of the split, init and batch order")
    train.add_argument("--device", default="auto", help="torch device; auto (default): cuda when present, else cpu")
    train.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    train.add_argument("--fresh", action="store_true", help="ignore a resumable state beside --out")
    train.add_argument("--force", action="store_true",
                       help="replace an existing --out (and the files beside it) that an earlier l2s train did not write")
    train.add_argument("--init", default=None, metavar="CHECKPOINT",
                       help="fine-tune: start from this checkpoint's weights and target normalisation")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.add_argument("--precision", default="auto", help="forward and backward passes: auto (default: bfloat16 "
                       "autocast on a CPU with AMX or AVX512-BF16, else float32), float32 or bfloat16 "
                       "(float32 weights, optimiser state and loss either way)")
    train.add_argument("--bf16", action="store_true", help="the same as --precision bfloat16")
    train.add_argument("--allow-evaluation-scenes", action="store_true",
                       help="train on datasets of the declared evaluation scenes too (refused by default)")
    train.add_argument("--blocks", type=int, help="convolutional blocks N_c (default: NetConfig's, the paper's)")
    train.add_argument("--units", type=int, help="units per block N_u")
    train.add_argument("--features", type=int, help="feature maps added per conv N_f")
    train.set_defaults(func=run_train_command)

    learn = subparsers.add_parser("learn", help="one slice of a training campaign: fresh oracle samples trained on "
                                  "as they arrive, within a wall-clock budget; leaves a committable state")
    learn.add_argument("campaign", help="campaign file (TOML, e.g. campaigns/scorenet.toml)")
    learn.add_argument("--budget", default="2h", help="wall-clock budget of this slice: 2h (default), 90m, 600s")
    learn.add_argument("--rounds", type=int, default=None, help="stop after this many rounds (a replay: the ledger's)")
    learn.add_argument("--state", default=None, help="state folder (default: the campaign file's path without .toml)")
    learn.add_argument("--work", default=None, help="folder for built layouts and the development set "
                       "(default build/campaigns/NAME; regenerable, not committed)")
    learn_parallel = learn.add_mutually_exclusive_group()
    learn_parallel.add_argument("--workers", type=int, default=1,
                                help="datagen worker processes beside the trainer (default 1)")
    learn_parallel.add_argument("--ray", default=None, metavar="ADDRESS", help="run datagen episodes as Ray tasks")
    learn.add_argument("--threads", type=int, default=None, help="torch CPU threads of the trainer")
    learn.add_argument("--device", default="auto", help="torch device; auto (default): cuda when present, else cpu")
    learn.add_argument("--quiet", action="store_true", help="no progress bar")
    learn.add_argument("--new-phase", action="store_true", help="continue the state under the campaign file's "
                       "changed settings (same seed and init); the ledger keeps every phase's settings")
    learn.add_argument("--replay", default=None, metavar="LEDGER", help="replay that ledger's lineage, every phase "
                       "with its own settings, into a new --state")
    learn.add_argument("--export", default=None, metavar="OUT.pt", help="run nothing: write the state's best "
                       "development checkpoint to OUT.pt with OUT.README.md beside it (ledger, selection, hardware)")
    learn.add_argument("--force", action="store_true", help="with --export: replace existing files of those names")
    learn.set_defaults(func=run_learn_command)

    evaluate = subparsers.add_parser("eval-model", help="Spearman's rho and loss of a checkpoint per dataset")
    evaluate.add_argument("checkpoint", help="checkpoint (.pt) written by l2s train")
    evaluate.add_argument("--data", nargs="+", required=True, help="dataset folder(s), one row per scene")
    evaluate.add_argument("--json", default=None, help="write the results JSON here")
    evaluate.add_argument("--markdown", default=None, help="write the Table-1 style markdown table here")
    evaluate.add_argument("--force", action="store_true",
                          help="replace an existing --json/--markdown file that an earlier l2s eval-model did not write")
    evaluate.add_argument("--device", default="auto", help="torch device; auto (default): cuda when present, else cpu")
    evaluate.add_argument("--inference-dtype", default="auto", help="precision of the forward pass: auto (default: "
                          "bfloat16 on a CPU with AMX or AVX512-BF16, else float32), float32 or bfloat16")
    evaluate.set_defaults(func=run_eval_command)


def run_datagen_command(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise L2SError(f"datagen: --workers must be >= 1, got {args.workers}")
    camera = {key: value for key, value in (("width", args.width), ("height", args.height), ("hfov_deg", args.hfov))
              if value is not None}
    config = DatagenConfig(scene=args.scene, samples=args.samples, camera=CameraSpec(**camera),
                           max_episodes=args.episodes, ray_bin_deg=args.ray_bin_deg,
                           ray_bin_statistic=args.ray_bin_statistic, checkpoint=args.checkpoint,
                           planner=changed_planner_options(args),
                           **_given(args, steps="steps", seed="seed", policy="policy", starts="starts",
                                    forward_shift="input_forward_shift",
                                    inference_dtype="inference_dtype"))
    result = run_datagen(config, args.out, workers=args.workers, ray_address=args.ray, progress=not args.quiet,
                         force=args.force)
    print(json.dumps({
        "out": str(result.out), "samples": result.samples, "episodes": result.episodes,
        "new_samples": result.new_samples, "seconds": round(result.seconds, 3),
        "samples_per_second": round(result.samples_per_second, 3),
        "samples_per_second_per_core": round(result.samples_per_second_per_core, 3),
        "cores": result.cores, "bytes_per_sample": round(result.bytes_per_sample, 1),
    }))
    return 0


def run_cities_command(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise L2SError(f"datagen-cities: --workers must be >= 1, got {args.workers}")
    config = CitiesConfig.from_toml(args.config, samples=args.samples)
    print(json.dumps(run_cities(config, args.out, workers=args.workers, ray_address=args.ray,
                                progress=not args.quiet)))
    return 0


def run_train_command(args) -> int:
    import torch  # torch loads in ~0.6 s: only where a network runs

    from l2s_mj.learning.train import TrainConfig, train, train_output_paths  # imports torch: only where a network runs
    from l2s_mj.scorenet import NetConfig  # imports torch: only where a network runs

    for name, low, high in (("blocks", 1, 4), ("units", 1, 16), ("features", 1, 256), ("epochs", 1, 100_000),
                            ("patience", 1, 100_000), ("batch_size", 1, 65_536), ("seed", 0, MAX_SEED)):
        if getattr(args, name) is not None:
            check_int(getattr(args, name), f"--{name.replace('_', '-')}", low, high)
    if args.lr is not None:
        check_float(args.lr, "--lr", 0.0, 1.0, open_low=True)
    if args.weight_reg is not None:
        check_float(args.weight_reg, "--weight-reg", 0.0)
    if args.threads is not None:
        torch.set_num_threads(check_int(args.threads, "--threads", 1, 1024))
    net = NetConfig(**_given(args, blocks="blocks", units="units", features="features"))
    device = _check_device(args.device)
    config = TrainConfig(bfloat16=_training_bfloat16("bfloat16" if args.bf16 else args.precision, device),
                         init_checkpoint=args.init, net=net, device=device,
                         allow_evaluation_scenes=args.allow_evaluation_scenes,
                         **_given(args, lr="lr", batch_size="batch_size", weight_reg="weight_reg",
                                  max_epochs="epochs", patience="patience", seed="seed"))
    for path in (args.out, *train_output_paths(args.out).values()):
        output_file(path, "train: --out" if path == args.out else "train: --out's companion", "train", args.force)
    result = train(args.data, args.out, config, resume=not args.fresh, progress=not args.quiet)
    print(json.dumps({"checkpoint": str(result.checkpoint), "epochs": result.epochs,
                      "best_epoch": result.best_epoch, "best_val_loss": result.best_val_loss,
                      "stopped_early": result.stopped_early}))
    return 0


def run_learn_command(args) -> int:
    from l2s_mj.learning.campaign import (  # imports torch: only where a network runs
        export_best,
        parse_budget,
        replay,
        run_slice,
    )

    if args.export:
        checkpoint, readme = export_best(args.campaign, args.export, state=args.state, force=args.force)
        print(json.dumps({"checkpoint": str(checkpoint), "readme": str(readme)}))
        return 0
    budget = parse_budget(args.budget)
    if args.rounds is not None:
        check_int(args.rounds, "learn: --rounds", 1, 10**9)
    check_int(args.workers, "learn: --workers", 1, 1024)
    if args.threads is not None:
        check_int(args.threads, "learn: --threads", 1, 1024)
    if args.replay:
        if not args.state:
            raise L2SError("learn: --replay needs --state NEW (the replay's own state folder)")
        result = replay(args.campaign, args.replay, args.state, work=args.work, workers=args.workers,
                        ray_address=args.ray, threads=args.threads, device=_check_device(args.device),
                        progress=not args.quiet)
    else:
        result = run_slice(args.campaign, state=args.state, work=args.work, budget=budget, max_rounds=args.rounds,
                           workers=args.workers, ray_address=args.ray, threads=args.threads,
                           device=_check_device(args.device), progress=not args.quiet, new_phase=args.new_phase)
    print(json.dumps({"state": str(result.state), "rounds": result.rounds, "new_rounds": result.new_rounds,
                      "samples": result.samples, "new_samples": result.new_samples,
                      "seconds": round(result.seconds, 1), "best": result.best,
                      "development": result.development and result.development["all"]}))
    return 0


def run_eval_command(args) -> int:
    import torch  # torch loads in ~0.6 s: only where a network runs

    from l2s_mj.learning.evaluate import (  # imports torch: only where a network runs
        check_report_paths,
        evaluate_checkpoint,
        markdown_table,
        write_report,
    )

    device = _check_device(args.device)
    check_report_paths(args.json, args.markdown, force=args.force)
    dtype = resolve_inference_dtype(args.inference_dtype, device)
    result = evaluate_checkpoint(args.checkpoint, args.data, device=device,
                                 autocast_dtype=torch.bfloat16 if dtype == BFLOAT16 else None)
    write_report(result, args.json, args.markdown)
    sys.stdout.write(markdown_table(result))
    print(json.dumps(result))
    return 0


def _training_bfloat16(precision: str, device: str) -> bool:
    """Whether training runs under bfloat16 autocast for ``--precision`` on ``device``."""
    try:
        resolved = resolve_inference_dtype(precision, device)
    except L2SError as error:
        raise L2SError(f"train: --precision: {error}") from None
    return resolved == BFLOAT16


def _given(args, **fields) -> dict:
    """The config fields (field name -> option name) the command line gave; the rest keep the defaults."""
    return {field: getattr(args, option) for field, option in fields.items() if getattr(args, option) is not None}


def _check_device(device: str) -> str:
    """The torch device named by ``--device`` (auto: cuda when present, else cpu)."""

    try:
        return str(check_device(device))
    except L2SError as error:
        raise L2SError(f"--{error}") from None
