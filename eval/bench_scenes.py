"""Scene build benchmark: cold (empty hull cache) and cached build time, parts, hulls, surface voxels.

Cold builds start from an empty hull cache in a temporary folder (numba's compiled kernels are
cached on disk and reused); cached builds repeat the build with that cache filled.

Usage: python eval/bench_scenes.py [--scenes NAME ...] [--size S]; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

from l2s_mj.scenes import SCENE_NAMES, build_scene, load_scene


def bench(name: str, size: float | None, root: Path) -> dict:
    cache = root / f"{name}.cache"
    started = time.perf_counter()
    build_scene(name, root / f"{name}.cold", size=size, cache_dir=cache)
    cold = time.perf_counter() - started
    cold_counts = load_scene(root / f"{name}.cold").meta["counts"]
    started = time.perf_counter()
    path = build_scene(name, root / f"{name}.cached", size=size, cache_dir=cache)
    cached = time.perf_counter() - started
    scene = load_scene(path)
    counts = scene.meta["counts"]
    return {"scene": name, "build_cold_s": round(cold, 2), "build_cached_s": round(cached, 2),
            "parts": counts["parts"], "hulls": counts["hulls"], "triangles": counts["triangles"],
            "surface_voxels": counts["surface_voxels"], "grid_shape": scene.meta["grid_shape"],
            "hull_parts_by_route": {"coacd": cold_counts["coacd_parts"], "coacd_timeout": cold_counts["coacd_timeouts"],
                                    "extruded_footprint": counts["prism_parts"], "cached": counts["cached_hull_parts"]}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(SCENE_NAMES), choices=SCENE_NAMES)
    parser.add_argument("--size", type=float, default=None, help="area side in metres (default: each scene's)")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_scenes_") as tmp:
        for name in args.scenes:
            rows.append(bench(name, args.size, Path(tmp)))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    header = json.dumps({"benchmark": "scenes", "machine": platform.processor() or platform.machine(), "size": args.size})
    print(header[:-1] + ', "scenes": [\n  ' + ",\n  ".join(json.dumps(row) for row in rows) + "\n]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
