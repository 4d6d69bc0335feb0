"""``l2s sensor check`` on every scene; prints one JSON object {scene: report}.

    python eval/bench_sensor.py [--scenes default,washington2] [--poses 6] [--seed 0]

Each report is the JSON of ``l2s sensor check --scene NAME --json``: rendered vs ray-cast depth
error, depth frame rates at 160x120 / 320x240 / 640x480 against a bare ``mujoco.Renderer`` loop
in the same run, stereo accuracy under 20 m and measured noise statistics, each with its target.
Frame rates are wall-clock on this machine and depend on its load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys


def main(argv=None) -> int:
    import l2s_mj.sensor  # noqa: F401  (picks the GL backend before mujoco is imported)
    from l2s_mj.errors import L2SError
    from l2s_mj.scenes import SCENE_NAMES, load_scene
    from l2s_mj.sensor.check import sensor_check

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default=",".join(SCENE_NAMES), help="comma-separated scene names")
    parser.add_argument("--poses", type=int, default=6, help="random free poses per scene")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        names = [name for name in args.scenes.split(",") if name]
        reports = {name: sensor_check(load_scene(name), n_poses=args.poses, seed=args.seed) for name in names}
    except L2SError as error:
        print(f"bench_sensor: error: {error}", file=sys.stderr)
        return 2
    output = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
              "scenes": reports,
              "targets_met": all(report["targets_met"] for report in reports.values())}
    print(json.dumps(output, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
