"""Import any mesh (OBJ, PLY, STL, OFF, GLB/GLTF, DAE via trimesh; one file or a folder of parts)."""

from __future__ import annotations

import re
import zlib
from pathlib import Path

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.scenes.build import BuildOptions, SceneRecipe, build_recipe
from l2s_mj.scenes.mesh import Part, validate_mesh
from l2s_mj.scenes.textures import FACADE_VARIANTS

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf", ".dae")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def read_obj_triangles(path) -> np.ndarray:
    """Triangles [T, 3, 3] of an OBJ written by the scene builder (``v`` and ``f`` lines)."""
    vertices, faces = [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            vertices.append(line[2:].split())
        elif line.startswith("f "):
            faces.append([token.split("/")[0] for token in line[2:].split()])
    return np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64) - 1]


def _mesh_files(path: Path) -> list[Path]:
    if not path.exists():
        raise L2SError(f"{path}: no such file or folder")
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise L2SError(f"{path}: folder holds no mesh files ({', '.join(MESH_SUFFIXES)})")
        return files
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise L2SError(f"{path}: unknown mesh format {path.suffix or '(no suffix)'!r} (supported: {', '.join(MESH_SUFFIXES)})")
    return [path]


def load_mesh_parts(path: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, vertices, faces) per mesh in a file, scene-graph transforms applied, nothing repaired."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as error:  # trimesh raises many types for unreadable files
        raise L2SError(f"{path}: cannot read mesh ({type(error).__name__}: {str(error).splitlines()[0] if str(error) else 'no detail'})") from None
    meshes = []
    if isinstance(loaded, trimesh.Scene):
        for node in sorted(loaded.graph.nodes_geometry):
            transform, geometry_name = loaded.graph[node]
            geometry = loaded.geometry[geometry_name]
            if isinstance(geometry, trimesh.Trimesh):
                vertices = np.asarray(geometry.vertices, np.float64) @ transform[:3, :3].T + transform[:3, 3]
                meshes.append((f"{path.stem}_{node}", vertices, np.asarray(geometry.faces)))
    elif isinstance(loaded, trimesh.Trimesh):
        meshes.append((path.stem, np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces)))
    if not meshes:
        raise L2SError(f"{path}: empty mesh (no triangles)")
    return meshes


def import_recipe(path, name: str, up: str = "z", scale: float = 1.0, crop=None) -> SceneRecipe:
    """Parts of a mesh file or folder as a scene recipe (ground plane under the lowest point)."""
    path = Path(path)
    if not NAME_PATTERN.match(name or ""):
        raise L2SError(f"scene name {name!r}: use letters, digits, '_', '-' or '.' (no '/')")
    if up not in ("z", "y"):
        raise L2SError(f"--up: expected 'z' or 'y', got {up!r}")
    if not (np.isfinite(scale) and scale > 0):
        raise L2SError(f"--scale: must be a positive number, got {scale}")
    parts = []
    for file in _mesh_files(path):
        for part_name, vertices, faces in load_mesh_parts(file):
            label = f"{file}: part {part_name}" if part_name != file.stem else str(file)
            vertices, faces, _ = validate_mesh(label, vertices, faces)
            if up == "y":
                vertices = vertices @ Y_UP_TO_Z_UP.T
            material = f"facade_{zlib.crc32(part_name.encode()) % FACADE_VARIANTS}"
            parts.append(Part(part_name, "part", vertices * scale, faces, material))
    if crop is not None:
        xmin, ymin, xmax, ymax = (float(c) for c in crop)
        if not (xmin < xmax and ymin < ymax):
            raise L2SError(f"--crop: expected xmin < xmax and ymin < ymax, got {crop}")
        centres = [p.bounds.mean(axis=0) for p in parts]
        parts = [p for p, c in zip(parts, centres) if xmin <= c[0] <= xmax and ymin <= c[1] <= ymax]
        if not parts:
            raise L2SError(f"{path}: no part has its centre inside --crop {crop}")
    low = np.min([p.bounds[0] for p in parts], axis=0)
    high = np.max([p.bounds[1] for p in parts], axis=0)
    return SceneRecipe(name, parts, low[:2], high[:2], float(low[2]), None, 0,
                       f"Imported from `{path.name}` with `l2s scenes import` (up {up}, scale {scale:g}).",
                       "That of the imported file (supplied by the user).",
                       f"Scene imported from {path.name}: {len(parts)} part(s).",
                       {"generator": "import", "source_path": str(path), "up": up, "scale": scale,
                        "crop": list(crop) if crop is not None else None})


def import_scene(path, name: str, up: str = "z", scale: float = 1.0, crop=None, out_dir=None,
                 options: BuildOptions | None = None, cache_dir=None) -> Path:
    """Import a mesh file or folder into a scene folder (default scenes_mjcf/NAME)."""
    from l2s_mj.scenes.scene import SCENE_NAMES, SCENES_ROOT

    if name in SCENE_NAMES and out_dir is None:
        raise L2SError(f"scene name {name!r} is a catalogue scene; choose another --name")
    recipe = import_recipe(path, name, up, scale, crop)
    out_dir = Path(out_dir) if out_dir is not None else SCENES_ROOT / name
    cache = cache_dir if cache_dir is not None else SCENES_ROOT / ".cache" / "hulls"
    return build_recipe(recipe, out_dir, options, cache)
