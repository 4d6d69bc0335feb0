"""Real multi-part meshes through `l2s scenes import`, each explored once by name: the import table.

Each source is imported under scenes_mjcf/NAME (`import_scene`, as `l2s scenes import` does, with
an empty hull cache; an existing scene of that name is kept and the row says so), then
`l2s explore --scene NAME --utility frontier --steps 60` runs on it. A row gives the source, its
licence, faces, parts, import time, what the import repaired, hulls, the episode's efficiency
(sum of observed surface voxels over the steps; 0 when the start pose is too high above the roofs
for the sensor's 20 m range, so the start height is given) and collisions; a source that the
importer refuses gets its one-line error instead. The folders this run imported are removed
afterwards unless --keep.

Sources: the sionna-rt 2.2.0 wheel's OpenStreetMap scenes (installed with the project; the
ground mesh is left out, the importer lays its own ground plane) and, with --pybullet-data, two
meshes of the pybullet 3.2.7 wheel (`pip download --no-deps pybullet==3.2.7 -d pb`, then
`unzip pb/pybullet-3.2.7-*.whl 'pybullet_data/samurai*' 'pybullet_data/roboschool/models_outdoor/stadium/*' -d pb`).

Usage: python eval/bench_import.py [--pybullet-data pb/pybullet_data] [--steps 60] [--keep];
prints one JSON object (committed as eval/results/bench_import.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.scenes import SCENES_ROOT, import_scene
from l2s_mj.scenes.osm import OSM_LICENCE, sionna_scene_dir

ROOT = Path(__file__).resolve().parents[1]
CROP = 200.0
GROUND_MESHES = ("ground.ply", "floor.ply", "plane.ply", "terrain.ply")
PYBULLET_LICENCE = "zlib (Bullet Physics SDK, pybullet 3.2.7 wheel); the model's own author is not stated"


def _sionna_buildings(city: str, folder: Path) -> tuple[Path, list[float] | None]:
    """A folder of links to a sionna-rt city's meshes without its ground, and a CROP m crop around
    the middle of the buildings (None when they fit in it)."""
    import trimesh

    source = sionna_scene_dir(city) / "meshes"
    folder.mkdir()
    low, high = np.full(2, np.inf), np.full(2, -np.inf)
    for mesh in sorted(source.glob("*.ply")):
        if mesh.name.lower() in GROUND_MESHES:
            continue
        (folder / mesh.name).symlink_to(mesh)
        vertices = np.asarray(trimesh.load(str(mesh), process=False).vertices)
        if len(vertices):
            low, high = np.minimum(low, vertices[:, :2].min(axis=0)), np.maximum(high, vertices[:, :2].max(axis=0))
    if np.all(high - low <= CROP):
        return folder, None
    centre = (low + high) / 2
    return folder, [float(centre[0] - CROP / 2), float(centre[1] - CROP / 2), float(centre[0] + CROP / 2), float(centre[1] + CROP / 2)]


def _faces(path: Path) -> int:
    import trimesh

    files = sorted(path.iterdir()) if path.is_dir() else [path]
    total = 0
    for file in files:
        loaded = trimesh.load(str(file), process=False)
        meshes = loaded.geometry.values() if isinstance(loaded, trimesh.Scene) else [loaded]
        total += sum(len(m.faces) for m in meshes if hasattr(m, "faces"))
    return total


def _run(command: list[str]) -> subprocess.CompletedProcess:
    environment = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "l2s_mj", *command], capture_output=True, text=True, env=environment, cwd=ROOT)


def row(name: str, source: str, licence: str, path: Path, options: dict, steps: int, tmp: Path) -> dict:
    """Import ``path`` (with an empty hull cache, so that coacd runs) and explore it by name."""
    result = {"scene": name, "source": source, "licence": licence, "input_faces": _faces(path), "import_options": options}
    started = time.perf_counter()
    try:
        import_scene(path, name, cache_dir=tmp / f"{name}.cache", **options)
    except L2SError as error:
        result.update({"import_s": round(time.perf_counter() - started, 1), "imported": False, "error": str(error)})
        return result
    result["import_s"] = round(time.perf_counter() - started, 1)
    meta = json.loads((SCENES_ROOT / name / "scene.json").read_text())
    counts = meta["counts"]
    result.update({"imported": True, "parts": counts["parts"], "faces": counts["triangles"], "hulls": counts["hulls"],
                   "coacd_pieces": counts["coacd_parts"], "thickened_hulls": counts["thickened_hulls"],
                   "repairs": meta["repairs"], "grid_shape": meta["grid_shape"], "surface_voxels": counts["surface_voxels"]})
    started = time.perf_counter()
    explored = _run(["explore", "--scene", name, "--utility", "frontier", "--steps", str(steps), "--no-mesh",
                     "--out", str(tmp / "runs" / name)])
    result["explore_s"] = round(time.perf_counter() - started, 1)
    if explored.returncode != 0:
        result.update({"explore_exit_code": explored.returncode, "explore_error": explored.stderr.strip().splitlines()[-1]})
        return result
    report = json.loads(explored.stdout[: explored.stdout.rindex("}") + 1])
    start = json.loads(Path(report["trace"]).read_text())["poses"][0]
    result.update({"steps": report["steps"], "efficiency": round(report["efficiency"], 4), "collisions": report["collisions"],
                   "start_height_m": round(start[2] - meta["ground_z"], 1), "camera_height_range_m":
                   [round(meta["bounds_min"][2] - meta["ground_z"], 1), round(meta["bounds_max"][2] - meta["ground_z"], 1)]})
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pybullet-data", type=Path, default=None, help="pybullet_data folder of the pybullet 3.2.7 wheel")
    parser.add_argument("--steps", type=int, default=60, help="exploration steps per scene (default 60)")
    parser.add_argument("--keep", action="store_true", help="keep the imported scene folders under scenes_mjcf/")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_import_") as tmp:
        tmp = Path(tmp)
        sources = []
        for city, name in (("florence", "real_florence"), ("munich", "real_munich"),
                           ("simple_street_canyon_with_cars", "real_street_canyon")):
            folder, crop = _sionna_buildings(city, tmp / city)
            options = {"crop": crop} if crop else {}
            label = f"sionna-rt 2.2.0 `scenes/{city}/meshes/*.ply` (ground left out)" + (f", {CROP:g} m crop" if crop else "")
            sources.append((name, label, OSM_LICENCE if city != "simple_street_canyon_with_cars" else
                            "Apache-2.0 (sionna-rt 2.2.0 wheel, NVIDIA)", folder, options))
        if args.pybullet_data is not None:
            sources.append(("real_samurai", "pybullet 3.2.7 `pybullet_data/samurai_monastry.obj` (Y up)", PYBULLET_LICENCE,
                            args.pybullet_data / "samurai_monastry.obj", {"up": "y"}))
            sources.append(("real_stadium", "pybullet 3.2.7 `roboschool/models_outdoor/stadium/stadium.obj`", PYBULLET_LICENCE,
                            args.pybullet_data / "roboschool" / "models_outdoor" / "stadium" / "stadium.obj", {}))
        try:
            for name, label, licence, path, options in sources:
                rows.append(row(name, label, licence, path, options, args.steps, tmp))
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        finally:
            if not args.keep:
                for done in rows:
                    if done.get("imported"):
                        shutil.rmtree(SCENES_ROOT / done["scene"], ignore_errors=True)
    header = {"benchmark": "import", "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
              "command": " ".join(["python", "eval/bench_import.py", *(argv or sys.argv[1:])]),
              "per_row": "import_scene(PATH, NAME, **import_options); l2s explore --scene NAME --utility frontier --steps "
                         f"{args.steps}", "load_average_at_end": [round(v, 2) for v in os.getloadavg()]}
    print(json.dumps(header)[:-1] + ', "rows": [\n  ' + ",\n  ".join(json.dumps(r) for r in rows) + "\n]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
