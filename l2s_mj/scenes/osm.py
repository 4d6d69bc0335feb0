"""Real cities: crops of the OpenStreetMap-derived meshes shipped with the sionna-rt wheel."""

from __future__ import annotations

import importlib.util
import re
import xml.etree.ElementTree as ElementTree
import zlib
from pathlib import Path

import numpy as np
import trimesh

from l2s_mj.errors import L2SError
from l2s_mj.scenes.build import MIN_SCENE_SIZE, SceneRecipe
from l2s_mj.scenes.mesh import Part
from l2s_mj.scenes.textures import FACADE_VARIANTS

GROUND_STEMS = ("ground", "plane")
TERRAIN_STEMS = ("terrain",)
OSM_LICENCE = ("Geometry (c) OpenStreetMap contributors, Open Database License (ODbL) 1.0, "
               "https://www.openstreetmap.org/copyright; meshes as distributed in the sionna-rt 2.2.0 wheel "
               "(Apache-2.0), derived by NVIDIA from OpenStreetMap.")
DEFAULT_SIZE = 250.0
# The crops of the catalogue: name -> (city of the sionna-rt mesh set, place).
OSM_SCENES = {
    "osm_munich": ("munich", "Munich (Germany), old town around the Marienplatz"),
    "osm_paris": ("etoile", "Paris (France), around the Place Charles-de-Gaulle (Etoile)"),
    "osm_sanfrancisco": ("san_francisco", "San Francisco (USA), hilly streets with terrain"),
}


def sionna_scene_dir(city: str) -> Path:
    spec = importlib.util.find_spec("sionna")
    if spec is None or not spec.submodule_search_locations:
        raise L2SError("sionna-rt data not installed: run `pip install --no-deps sionna-rt==2.2.0`")
    path = Path(list(spec.submodule_search_locations)[0]) / "rt" / "scenes" / city
    if not (path / f"{city}.xml").is_file():
        raise L2SError(f"sionna-rt scene {city!r} not found under {path.parent}")
    return path


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.load(str(path), process=False)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _building_key(stem: str) -> str:
    return stem.rsplit("-", 1)[0] if "-" in stem else stem


def osm_recipe(name: str, size: float | None = None, centre=None) -> SceneRecipe:
    """A ``size`` x ``size`` m crop (parts whose centre lies inside) of a sionna-rt city."""
    city, place = OSM_SCENES[name]
    size = DEFAULT_SIZE if size is None else float(size)
    if not (np.isfinite(size) and size >= MIN_SCENE_SIZE):
        raise L2SError(f"scene {name}: size must be at least {MIN_SCENE_SIZE:g} m, got {size}")
    folder = sionna_scene_dir(city)
    files = [folder / e.get("value") for e in ElementTree.parse(folder / f"{city}.xml").iter("string")
             if e.get("name") == "filename"]
    meshes = {path.stem: _read_ply(path) for path in sorted(set(files))}
    buildings: dict[str, list] = {}
    ground, terrain = [], []
    for stem, (vertices, faces) in meshes.items():
        lowered = stem.lower()
        if lowered in TERRAIN_STEMS:
            terrain.append((vertices, faces))
        elif lowered in GROUND_STEMS:
            ground.append((vertices, faces))
        elif len(faces):
            buildings.setdefault(_building_key(stem), []).append((vertices, faces))
    all_vertices = np.concatenate([v for parts in buildings.values() for v, _ in parts])
    if centre is None:
        centre = (all_vertices[:, :2].min(axis=0) + all_vertices[:, :2].max(axis=0)) / 2
    centre = np.asarray(centre, dtype=np.float64)
    low, high = centre - size / 2, centre + size / 2
    parts = []
    for key in sorted(buildings):
        pieces = buildings[key]
        offsets = np.cumsum([0] + [len(v) for v, _ in pieces[:-1]])
        vertices = np.concatenate([v for v, _ in pieces])
        faces = np.concatenate([f + o for (_, f), o in zip(pieces, offsets)])
        middle = (vertices[:, :2].min(axis=0) + vertices[:, :2].max(axis=0)) / 2
        if np.all(middle >= low) and np.all(middle <= high):
            safe = re.sub(r"[^A-Za-z0-9_]+", "_", key).strip("_") or "building"
            material = f"facade_{zlib.crc32(key.encode()) % FACADE_VARIANTS}"
            parts.append(Part(safe, "building", vertices - np.array([*centre, 0.0]), faces, material))
    if not parts:
        raise L2SError(f"scene {name}: no building inside the {size:g} m crop around {centre.tolist()}")
    terrain_part, ground_z = None, 0.0
    if terrain:
        vertices, faces = terrain[0]
        centroids = vertices[faces].mean(axis=1)[:, :2]
        margin = 8.0
        keep = np.all((centroids >= low - margin) & (centroids <= high + margin), axis=1)
        terrain_part = Part("terrain", "terrain", vertices - np.array([*centre, 0.0]), faces[keep], "ground")
    elif ground:
        ground_z = float(min(v[:, 2].min() for v, _ in ground))
    part_low = np.min([p.vertices[:, :2].min(axis=0) for p in parts], axis=0)
    part_high = np.max([p.vertices[:, :2].max(axis=0) for p in parts], axis=0)
    area_min = np.minimum(part_low, -size / 2)
    area_max = np.maximum(part_high, size / 2)
    if terrain_part is not None:
        area_min, area_max = np.full(2, -size / 2), np.full(2, size / 2)
    return SceneRecipe(
        name, parts, area_min, area_max, ground_z, terrain_part, 0,
        f"OpenStreetMap via the sionna-rt 2.2.0 wheel: `sionna/rt/scenes/{city}/{city}.xml` and `meshes/*.ply` "
        f"(buildings as wall/roof PLYs in world coordinates, metres, Z up), a {size:g} m x {size:g} m crop "
        f"centred at ({centre[0]:.1f}, {centre[1]:.1f}) of the source frame, shifted to the origin.",
        OSM_LICENCE, f"{place}: real city blocks from OpenStreetMap.",
        {"generator": name, "size": size, "centre": [round(float(c), 3) for c in centre], "city": city})
