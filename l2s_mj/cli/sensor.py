"""``l2s sensor check``: depth accuracy, frame rate, stereo and noise statistics of the sensor."""

from __future__ import annotations

import json
import sys

from l2s_mj.cli.groups import command_group
from l2s_mj.episode import MAX_IMAGE_SIDE, MAX_SEED
from l2s_mj.errors import L2SError, check_float, check_int
from l2s_mj.geometry import Pose
from l2s_mj.scenes import load_scene
from l2s_mj.sensor.check import DEFAULT_RESOLUTIONS, parse_resolution, sensor_check
from l2s_mj.sensor.gl import select_gl_backend
from l2s_mj.sensor.noises import NOISE_LEVELS

MAX_POSES = 1000


def register(subparsers) -> None:
    commands = command_group(subparsers, "sensor", "depth sensor tools")
    check = commands.add_parser("check", help="render a scene from several poses and measure the sensor")
    check.add_argument("--scene", default="default", help="scene name or folder (default: default)")
    check.add_argument("--json", action="store_true", help="print the full report as JSON")
    check.add_argument("--pose", action="append", nargs="+", type=float, metavar="V",
                       help="a pose X Y Z [YAW [PITCH ROLL]] to render (repeatable); default: random free poses")
    check.add_argument("--poses", type=int, default=6, help="number of random poses (default 6)")
    check.add_argument("--seed", type=int, default=0, help="seed of the poses and the noise")
    check.add_argument("--resolution", action="append", metavar="WxH",
                       help="frame-rate resolution (repeatable; default 160x120 320x240 640x480)")
    check.add_argument("--noise", action="append", metavar="LEVEL",
                       help="noise level to measure (repeatable; default all)")
    check.set_defaults(func=run_check)


def _metres(value) -> str:
    """A depth error for the summary (n/a: no pixel within range to measure it on)."""
    return "n/a" if value is None else f"{value:.2e} m"


def _summary(report: dict) -> str:
    depth, stereo = report["depth_vs_raycast"], report["stereo"]
    lines = [f"scene {report['scene']}: backend {report['backend']}, GL renderer {report['gl_renderer']!r}",
             f"rendered vs ray-cast (< {depth['max_range_m']:.0f} m): max {_metres(depth['max_abs_error_m'])}, "
             f"median {_metres(depth['median_abs_error_m'])}  [{'ok' if depth['ok'] else 'MISSED'}]"]
    for name, entry in report["fps"].items():
        lines.append(f"fps {name}: ours {entry['ours_fps']:.1f}, bare renderer {entry['bare_renderer_fps']:.1f}, "
                     f"ratio {entry['ratio']:.2f}  [{'ok' if entry['ok'] else 'MISSED'}]")
    median, valid = stereo["median_abs_error_m"], stereo["valid_fraction"]
    lines.append(f"stereo (< 20 m): median error {'n/a' if median is None else f'{median:.3f} m'}, valid "
                 f"{'n/a' if valid is None else f'{valid:.3f}'}  [{'ok' if stereo['ok'] else 'MISSED'}]")
    for level, entry in report["noise"].items():
        lines.append(f"noise {level}: dropout {entry['measured_dropout']:.4f} (set {entry['dropout']}), "
                     f"sigma {entry['measured_sigma_m']:.4f} m (set {entry['sigma_m']})  "
                     f"[{'ok' if entry['ok'] else 'MISSED'}]")
    lines.append("all targets met" if report["targets_met"] else "some targets MISSED")
    return "\n".join(lines)


def run_check(args) -> int:
    select_gl_backend()

    check_int(args.poses, "--poses", 1, MAX_POSES)
    check_int(args.seed, "--seed", 0, MAX_SEED)
    for values in args.pose or ():
        if len(values) not in (3, 4, 6):
            raise L2SError(f"--pose takes X Y Z [YAW [PITCH ROLL]] (3, 4 or 6 numbers), got {len(values)}")
        for value in values:
            check_float(value, "--pose value")
    resolutions = [parse_resolution(text) for text in args.resolution] if args.resolution else DEFAULT_RESOLUTIONS
    for width, height in resolutions:
        check_int(width, "--resolution width", 1, MAX_IMAGE_SIDE)
        check_int(height, "--resolution height", 1, MAX_IMAGE_SIDE)
    scene = load_scene(args.scene)
    poses = [Pose.from_array(values) for values in args.pose] if args.pose else None
    report = sensor_check(scene, poses=poses, n_poses=args.poses, seed=args.seed, resolutions=resolutions,
                          noise_levels=args.noise or tuple(NOISE_LEVELS))
    print(json.dumps(report, indent=1) if args.json else _summary(report))
    if report["pose_problems"]:
        print(f"l2s sensor: error: {'; '.join(report['pose_problems'])} (rendered anyway)", file=sys.stderr)
        return 2
    return 0
