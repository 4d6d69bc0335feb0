"""Import any mesh (OBJ, PLY, STL, OFF, GLB/GLTF, DAE via trimesh; one file or a folder of parts)."""

from __future__ import annotations

import re
import sys
import zlib
from pathlib import Path

import numpy as np
import trimesh

from l2s_mj.errors import L2SError
from l2s_mj.io import relative_path
from l2s_mj.scenes import folders
from l2s_mj.scenes.build import BuildOptions, SceneRecipe, build_recipe
from l2s_mj.scenes.catalogue import SOURCES
from l2s_mj.scenes.folders import check_target
from l2s_mj.scenes.mesh import OBJ_DECIMALS, Part, Repair, face_components, repair_mesh
from l2s_mj.scenes.textures import FACADE_VARIANTS

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf", ".dae")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
MAX_NAME = 100
IMPORT_MARGIN = 5.0
FAR_GAP = 200.0
FAR_ORIGIN = 10_000.0
MIN_HEIGHT = 0.05
# Each separate piece of a part becomes at least one collision hull; many hulls make every episode slow.
# Measured on the 2-core AMD EPYC (shared) with a 20,000-piece import: MuJoCo compiles its scene.xml in
# 3.5 s (each process, at each scene load) and a depth frame renders in 0.13 s instead of 0.07 s.
SLOW_HULLS = 10_000
LOAD_S_PER_HULL = 1.8e-4
RENDER_S_PER_HULL = 3e-6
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


TEXT_FORMATS = (".obj", ".off", ".gltf", ".dae")


def load_mesh_parts(path: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, vertices, faces) per mesh in a file, scene-graph transforms applied, nothing repaired."""
    if path.suffix.lower() in TEXT_FORMATS:
        with open(path, "rb") as handle:
            head = handle.read(1 << 16)
        if b"\0" in head:
            raise L2SError(f"{path}: binary data in a {path.suffix.lower()} file, which is a text format "
                           "(damaged, or another format under this suffix)")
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


def _check_name(name: str) -> None:
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        shown = name if not isinstance(name, str) or len(name) <= 40 else name[:40] + "..."
        raise L2SError(f"scene name {shown!r}: use letters, digits, '_', '-' or '.', starting with a letter or digit")
    if len(name) > MAX_NAME:
        raise L2SError(f"scene name {name[:40]!r}...: {len(name)} characters, at most {MAX_NAME}")


def _far_parts(parts: list[Part]) -> np.ndarray:
    """Mask of the parts far from the rest: farther from the face-weighted median centre than
    three times the radius that holds half of the faces, and at least ``FAR_GAP`` m beyond it."""
    centres = np.array([p.bounds.mean(axis=0) for p in parts])
    weights = np.array([len(p.faces) for p in parts], dtype=np.float64)
    order = np.argsort(centres, axis=0, kind="stable")
    cumulative = np.cumsum(weights[order], axis=0)
    median = centres[order[np.argmax(cumulative >= cumulative[-1] / 2, axis=0), range(3)], range(3)]
    reach = np.array([np.linalg.norm(np.clip(median, p.bounds[0], p.bounds[1]) - median) for p in parts])
    by_reach = np.argsort(reach, kind="stable")
    radius = reach[by_reach[np.argmax(np.cumsum(weights[by_reach]) >= 0.5 * weights.sum())]]
    return reach > max(3.0 * radius, radius + FAR_GAP)


def _repair_lines(repairs: list[Repair]) -> list[str]:
    """README lines for the repairs of the parts kept."""
    lines = []
    for key, text in (("non_finite_faces", "face(s) touching NaN or inf vertices dropped"),
                      ("degenerate_faces", "zero-area face(s) dropped"), ("duplicate_faces", "repeated face(s) dropped"),
                      ("merged_vertices", "duplicate vertices merged"),
                      ("flipped_faces", "face(s) of closed pieces with inverted normals re-wound outward"),
                      ("double_sided_faces", "face(s) of open pieces made double-sided (no outside to tell)")):
        count = sum(getattr(r, key) for r in repairs)
        if count:
            lines.append(f"{count:,} {text}")
    return lines


def import_recipe(path, name: str, up: str = "z", scale: float = 1.0, crop=None, progress=None) -> SceneRecipe:
    """Parts of a mesh file or folder as a scene recipe (ground plane under the lowest point),
    repaired (``mesh.repair_mesh`` on vertices rounded to the 0.1 mm that the scene's OBJ files
    keep; parts with no usable face and parts far from the rest are dropped) with what was
    repaired listed in ``recipe.repairs``."""
    path = Path(path)
    _check_name(name)
    if up not in ("z", "y"):
        raise L2SError(f"--up: expected 'z' or 'y', got {up!r}")
    if not (np.isfinite(scale) and scale > 0):
        raise L2SError(f"--scale: must be a positive number, got {scale}")
    parts, unusable, reasons = [], [], []
    files = _mesh_files(path)
    for number, file in enumerate(files, 1):
        for part_name, vertices, faces in load_mesh_parts(file):
            faces = np.asarray(faces)
            if faces.ndim != 2 or faces.shape[1] != 3:
                raise L2SError(f"{file}: faces must be triangles, got shape {faces.shape}")
            vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3) * scale
            if up == "y":
                vertices = vertices @ Y_UP_TO_Z_UP.T
            vertices, faces, double, repair = repair_mesh(np.round(vertices, OBJ_DECIMALS), faces)
            if not len(faces):
                unusable.append(part_name)
                reasons.append(repair)
                continue
            material = f"facade_{zlib.crc32(part_name.encode()) % FACADE_VARIANTS}"
            parts.append(Part(part_name, "part", vertices, faces, material, double_sided=double, meta={"repair": repair}))
        if progress is not None and (number % 500 == 0 or number == len(files)):
            progress(f"read {number:,}/{len(files):,} file(s): {len(parts):,} parts")
    if not parts:
        nan = sum(r.non_finite_faces for r in reasons)
        flat = sum(r.degenerate_faces + r.duplicate_faces for r in reasons)
        raise L2SError(f"{path}: no usable face ({nan} touch NaN or inf vertices, {flat} are degenerate (zero area) or repeated)")
    if crop is not None:
        xmin, ymin, xmax, ymax = (float(c) for c in crop)
        if not (xmin < xmax and ymin < ymax):
            raise L2SError(f"--crop: expected xmin < xmax and ymin < ymax, got {crop}")
        centres = [p.bounds.mean(axis=0) for p in parts]
        parts = [p for p, c in zip(parts, centres) if xmin <= c[0] <= xmax and ymin <= c[1] <= ymax]
        if not parts:
            raise L2SError(f"{path}: no part has its centre inside --crop {crop}")
    far = _far_parts(parts)
    repairs = _repair_lines([p.meta.pop("repair") for p, f in zip(parts, far) if not f])
    if unusable:
        repairs.append(f"{len(unusable)} part(s) with no usable face dropped: {', '.join(unusable[:5])}"
                       + (", ..." if len(unusable) > 5 else ""))
    if far.any():
        dropped = [p for p, f in zip(parts, far) if f]
        repairs.append(f"{len(dropped)} part(s) far from the rest dropped ({sum(len(p.faces) for p in dropped):,} faces): "
                       + ", ".join(p.name for p in dropped[:5]) + (", ..." if len(dropped) > 5 else ""))
        parts = [p for p, f in zip(parts, far) if not f]
    low = np.min([p.bounds[0] for p in parts], axis=0)
    high = np.max([p.bounds[1] for p in parts], axis=0)
    if high[2] - low[2] < MIN_HEIGHT:
        raise L2SError(f"{path}: zero volume: every part lies at height {low[2]:g} (nothing rises above the ground)")
    if np.abs(np.concatenate([low[:2], high[:2]])).max() > FAR_ORIGIN:
        shift = np.round([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, 0.0])
        for part in parts:
            part.vertices = part.vertices + shift
        low, high = low + shift, high + shift
        repairs.append(f"shifted by ({shift[0]:.1f}, {shift[1]:.1f}) m to the origin (far coordinates lose precision)")
    return SceneRecipe(name, parts, low[:2] - IMPORT_MARGIN, high[:2] + IMPORT_MARGIN, float(low[2]), None, 0,
                       f"Imported from `{path.name}` with `l2s scenes import` (up {up}, scale {scale:g}).",
                       "That of the imported file (supplied by the user).",
                       f"Scene imported from {path.name}: {len(parts)} part(s).",
                       {"generator": "import", "source_path": relative_path(path), "up": up, "scale": scale,
                        "crop": list(crop) if crop is not None else None}, repairs)


def slow_scene_warning(name: str, parts: list[Part]) -> str | None:
    """A warning when the parts' separate pieces will make ``SLOW_HULLS`` or more collision hulls:
    the counts, the estimated costs and the options that help (None below that)."""
    pieces = sum(int(face_components(p.faces, len(p.vertices)).max()) + 1 for p in parts if len(p.faces))
    if pieces < SLOW_HULLS:
        return None
    triangles = sum(len(p.faces) for p in parts)
    return (f"l2s scenes: warning: scene {name}: {triangles:,} triangles in {pieces:,} separate pieces make at least "
            f"{pieces:,} collision hulls, so episodes will be slow: about {pieces * LOAD_S_PER_HULL:.0f} s to load "
            f"the scene in each process and {pieces * RENDER_S_PER_HULL:.2f} s more per depth frame, several "
            f"frames a step (2-core AMD EPYC); import a smaller area with --crop XMIN YMIN XMAX YMAX, or join "
            f"the loose triangles into closed solids before importing")


def import_scene(path, name: str, up: str = "z", scale: float = 1.0, crop=None, out_dir=None,
                 options: BuildOptions | None = None, cache_dir=None, force: bool = False, progress=None) -> Path:
    """Import a mesh file or folder into a scene folder (default scenes_mjcf/NAME). An existing
    scene or other folder there is kept unless ``force``; a catalogue name needs ``out_dir``."""
    _check_name(name)
    if name in SOURCES and out_dir is None:
        raise L2SError(f"scene name {name!r} is a catalogue scene; choose another --name")
    out_dir = Path(out_dir) if out_dir is not None else folders.SCENES_ROOT / name
    check_target(out_dir, name, "import", force, replace_same=False)
    recipe = import_recipe(path, name, up, scale, crop, progress)
    warning = slow_scene_warning(name, recipe.parts)
    if warning is not None:
        print(warning, file=sys.stderr, flush=True)
    cache = cache_dir if cache_dir is not None else folders.SCENES_ROOT / ".cache" / "hulls"
    return build_recipe(recipe, out_dir, options, cache, force=force, replace_same=False, progress=progress)
