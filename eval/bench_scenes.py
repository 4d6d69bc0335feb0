"""Scene build benchmark: cold (empty hull cache) and cached build time, parts, hulls, surface voxels;
with --big-mesh, also the import of a ~1M-triangle crop (wall time and peak memory).

Cold builds start from an empty hull cache in a temporary folder (numba's compiled kernels are
cached on disk and reused); cached builds repeat the build with that cache filled.

The big import: no real mesh of about 1 M triangles is reachable from here, so one is made from a
real one: the samurai monastery of the pybullet 3.2.7 wheel (124,542 triangles in 81 parts, Y up),
every triangle split in four at its edge midpoints, twice (the second copy turned 90 degrees and
placed 160 m east), about 1 M triangles in 162 parts. It is imported (`import_scene`, as
`l2s scenes import`) in a fresh process, first with an empty hull cache, then with it filled;
progress lines go to stderr; peak memory is the largest resident set of that process and its
coacd workers (the cached run's peak is given only when it exceeds the cold one's). Fetch the
mesh with
  pip download --no-deps pybullet==3.2.7 -d pb
  unzip -j pb/pybullet-3.2.7-*.whl 'pybullet_data/samurai_monastry.*' -d pb

Usage: python eval/bench_scenes.py [--scenes NAME ...] [--size S] [--big-mesh pb/samurai_monastry.obj];
prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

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
            "hull_parts_by_route": {"coacd": cold_counts["coacd_parts"], "fallback": cold_counts["fallback_hull_parts"],
                                    "extruded_footprint": counts["prism_parts"], "cached": counts["cached_hull_parts"]}}


def big_mesh(samurai: Path, out: Path) -> int:
    """Write the ~1M-triangle GLB described in the module docstring to ``out``; its triangle count."""
    import trimesh

    loaded = trimesh.load(str(samurai), process=False)
    scene, count = trimesh.Scene(), 0
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    for copy, transform in enumerate((np.eye(4), trimesh.transformations.translation_matrix([160.0, 0, 0]) @ turn)):
        for name in sorted(loaded.geometry):
            mesh = loaded.geometry[name]
            vertices, faces = trimesh.remesh.subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces))
            part = trimesh.Trimesh(vertices, faces, process=False)
            part.apply_transform(transform)
            scene.add_geometry(part, node_name=f"copy{copy}_{name}")
            count += len(faces)
    scene.export(str(out))
    return count


IMPORT_SNIPPET = """
import sys, time
from l2s_mj.scenes import import_scene
started = time.perf_counter()
progress = lambda text: print(f"[{time.perf_counter() - started:6.1f} s] {text}", file=sys.stderr, flush=True)
import_scene(sys.argv[1], "city_1m", up="y", out_dir=sys.argv[2], cache_dir=sys.argv[3], progress=progress)
"""


def bench_big_import(samurai: Path, root: Path) -> dict:
    """The ~1M-triangle import in a fresh process with an empty hull cache (cold) and again with
    that cache filled (cached): wall time and peak resident memory of each."""
    path = root / "city_1m.glb"
    triangles = big_mesh(samurai, path)
    environment = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    runs = {}
    for run in ("cold", "cached"):
        command = [sys.executable, "-c", IMPORT_SNIPPET, str(path), str(root / f"city_1m.{run}"), str(root / "city_1m.cache")]
        started = time.perf_counter()
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        result = subprocess.run(command, env=environment, cwd=root)
        peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        runs[run] = {"exit_code": result.returncode, "import_s": round(time.perf_counter() - started, 1),
                     "peak_rss_gib": round(peak_kib / 2**20, 2) if peak_kib > before or run == "cold" else None}
    meta = json.loads((root / "city_1m.cold" / "scene.json").read_text()) if runs["cold"]["exit_code"] == 0 else {}
    counts = meta.get("counts", {})
    return {"source": "pybullet 3.2.7 samurai_monastry.obj, subdivided 1:4, two copies", "input_triangles": triangles,
            **{f"{run}_{key}": value for run, row in runs.items() for key, value in row.items()},
            "parts": counts.get("parts"), "triangles": counts.get("triangles"), "hulls": counts.get("hulls"),
            "coacd_pieces": counts.get("coacd_parts"), "grid_shape": meta.get("grid_shape"),
            "surface_voxels": counts.get("surface_voxels"), "target": "cold <= 300 s and <= 8 GiB on 2 cores"}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="*", default=list(SCENE_NAMES), choices=SCENE_NAMES)
    parser.add_argument("--size", type=float, default=None, help="area side in metres (default: each scene's)")
    parser.add_argument("--big-mesh", type=Path, default=None, help="samurai_monastry.obj: also run the ~1M-triangle import")
    args = parser.parse_args(argv)
    rows, big = [], None
    with tempfile.TemporaryDirectory(prefix="bench_scenes_") as tmp:
        for name in args.scenes:
            rows.append(bench(name, args.size, Path(tmp)))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        if args.big_mesh is not None:
            big = bench_big_import(args.big_mesh, Path(tmp))
            print(json.dumps(big), file=sys.stderr, flush=True)
    header = json.dumps({"benchmark": "scenes", "command": " ".join(["python", "eval/bench_scenes.py", *(argv or sys.argv[1:])]),
                         "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(), "size": args.size,
                         "big_import": big})
    print(header[:-1] + ', "scenes": [\n  ' + ",\n  ".join(json.dumps(row) for row in rows) + "\n]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
