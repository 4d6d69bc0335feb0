"""The scene contract: ``Scene``, ``load_scene``, ``build_scene`` and the scene catalogue."""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ElementTree
import zipfile
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.io import atomic_write_bytes
from l2s_mj.scenes import folders, voxels
from l2s_mj.scenes.build import BUILDER_VERSION, BuildOptions, build_recipe
from l2s_mj.scenes.catalogue import SOURCES, scene_recipe
from l2s_mj.scenes.folders import folder_lock
from l2s_mj.scenes.hulls import hull_library_versions
from l2s_mj.scenes.importer import read_obj_triangles

MODELS_KEPT = 2  # scene models a process shares (the latest scene files it loaded)
_MODELS: OrderedDict = OrderedDict()


@dataclass
class Scene:
    """A built scene folder: MJCF path, the ground-truth voxel grid and scene.json.

    ``files_stamp``: (path, mtime_ns, size) of the files the grid and bounds were read from, taken
    before reading them (empty for a scene made in memory): it changes when the folder is rebuilt.
    A copy whose grid is changed in memory should leave it empty (``dataclasses.replace(...,
    files_stamp=())``): checks keyed by it take it for the files' contents.
    """

    name: str
    dir: Path
    xml_path: Path
    voxel_size: float
    grid_origin: np.ndarray
    grid_shape: np.ndarray
    bounds_min: np.ndarray
    bounds_max: np.ndarray
    surface_voxels: np.ndarray
    occupied: np.ndarray
    meta: dict
    files_stamp: tuple = ()

    @property
    def surface_flat(self) -> np.ndarray:
        """Flat (C-order) indices of the surface voxels into the grid."""
        return np.ravel_multi_index(tuple(self.surface_voxels.T), tuple(self.grid_shape)).astype(np.int64)

    @property
    def ground_voxels(self) -> np.ndarray:
        """Voxels of the ground or terrain surface (not part of ``surface_voxels`` by default)."""
        with np.load(self.dir / "surface_voxels.npz") as data:
            return data["ground_voxels"]

    def voxel_centres(self, indices: np.ndarray) -> np.ndarray:
        return self.grid_origin + (np.asarray(indices, dtype=np.float64) + 0.5) * self.voxel_size

    def surface_voxels_at(self, voxel_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Surface voxels at another resolution over the same region: (indices, origin, shape)."""
        if not np.isfinite(voxel_size) or voxel_size <= 0:
            raise L2SError(f"scene {self.name}: voxel size must be positive, got {voxel_size}")
        extent = self.grid_shape * self.voxel_size
        shape = np.ceil(extent / voxel_size - 1e-9).astype(np.int64)
        tris = [read_obj_triangles(self.dir / row["mesh"]) for row in self.meta["parts"]]
        grid = voxels.surface_grid(np.concatenate(tris), self.grid_origin, shape, voxel_size)
        if self.meta.get("surface_includes_ground"):
            if self.meta["ground"] == "terrain":
                grid |= voxels.surface_grid(read_obj_triangles(self.dir / "assets" / "terrain.obj"), self.grid_origin, shape, voxel_size)
            else:
                grid[:, :, int(np.floor((self.meta["ground_z"] + voxels.NUDGE - self.grid_origin[2]) / voxel_size))] = True
        return np.argwhere(grid).astype(np.int32), self.grid_origin.copy(), shape


META_KEYS = ("name", "bounds_min", "bounds_max", "parts", "options", "counts")


def rebuild_hint(directory: Path, meta: dict | None = None) -> str:
    """The command that rebuilds the scene folder ``directory`` (from its scene.json where it is readable)."""
    options = (meta or {}).get("options") if isinstance((meta or {}).get("options"), dict) else {}
    name = (meta or {}).get("name") if isinstance((meta or {}).get("name"), str) else directory.name
    out = "" if directory.resolve() == (folders.SCENES_ROOT / name).resolve() else f" --out {directory}"
    if options.get("generator") == "import":
        return f"`l2s scenes import {options.get('source_path', 'MESH')} --name {name}{out} --force`"
    if name in SOURCES:
        return f"`l2s scenes build {name}{out} --force`"
    return f"`l2s scenes build NAME --out {directory} --force` or `l2s scenes import MESH --name {name}{out} --force`"


def _broken(directory: Path, what: str, meta: dict | None = None) -> L2SError:
    return L2SError(f"scene folder {directory}: {what}; rebuild it with {rebuild_hint(directory, meta)}")


def _read_meta(directory: Path) -> dict:
    try:
        meta = json.loads((directory / "scene.json").read_text())
    except UnicodeDecodeError:
        raise _broken(directory, "scene.json is not text (damaged)") from None
    except json.JSONDecodeError as error:
        raise _broken(directory, f"scene.json is truncated or not JSON ({error.msg}, line {error.lineno})") from None
    if not isinstance(meta, dict) or any(key not in meta for key in META_KEYS):
        missing = [key for key in META_KEYS if not isinstance(meta, dict) or key not in meta]
        raise _broken(directory, f"scene.json is not an l2s scene description (no {', '.join(missing)})")
    return meta


def _check_xml(directory: Path, xml_path: Path, meta: dict) -> None:
    """scene.xml parses as MJCF and every mesh and texture file it names exists (MuJoCo would say
    so only when an episode loads it)."""
    if xml_path.stat().st_size == 0:
        raise _broken(directory, "scene.xml is empty", meta)
    try:
        root = ElementTree.parse(xml_path).getroot()
    except (ElementTree.ParseError, UnicodeDecodeError, ValueError) as error:
        raise _broken(directory, f"scene.xml is truncated or not XML ({error})", meta) from None
    if root.tag != "mujoco":
        raise _broken(directory, f"scene.xml is not MJCF (root element <{root.tag}>, not <mujoco>)", meta)
    compiler = root.find("compiler")
    folders = {"mesh": (compiler.get("meshdir", "") if compiler is not None else ""),
               "texture": (compiler.get("texturedir", "") if compiler is not None else "")}
    for kind, folder in folders.items():
        for element in root.iter(kind):
            file = element.get("file")
            if file and not (directory / folder / file).is_file():
                raise _broken(directory, f"scene.xml names the {kind} {Path(folder) / file}, which is missing", meta)


def read_scene(directory) -> Scene:
    """Load a built scene folder, checked at the door: a missing, truncated or foreign scene.json,
    surface_voxels.npz or scene.xml, or a missing mesh or texture, is one L2SError naming the file
    and the command that rebuilds the folder."""
    directory = Path(directory)
    meta_path, npz_path, xml_path = directory / "scene.json", directory / "surface_voxels.npz", directory / "scene.xml"
    for path in (meta_path, npz_path, xml_path):
        if not path.is_file():
            raise _broken(directory, f"missing {path.name}")
    try:
        meta = _read_meta(directory)
        _check_xml(directory, xml_path, meta)
        try:
            with np.load(npz_path) as data:
                shape = data["grid_shape"].astype(np.int64)
                occupied = np.unpackbits(data["occupied_bits"], count=int(np.prod(shape))).astype(bool)
                occupied = occupied.reshape(tuple(shape))
                surface = data["surface_voxels"].astype(np.int32)
                origin = data["grid_origin"].astype(np.float64)
                voxel_size = float(data["voxel_size"])
        except (zipfile.BadZipFile, EOFError, KeyError, ValueError, TypeError) as error:
            raise _broken(directory, f"surface_voxels.npz is truncated or not an l2s voxel grid "
                                     f"({type(error).__name__})", meta) from None
        if surface.ndim != 2 or surface.shape[1:] != (3,) or origin.shape != (3,) or shape.shape != (3,) \
                or not (np.isfinite(voxel_size) and voxel_size > 0):
            raise _broken(directory, "surface_voxels.npz holds arrays of the wrong shape", meta)
        stamp = tuple((str(path.resolve()), path.stat().st_mtime_ns, path.stat().st_size)
                      for path in (meta_path, npz_path))
        return Scene(meta["name"], directory, xml_path, voxel_size, origin, shape,
                     np.asarray(meta["bounds_min"], float), np.asarray(meta["bounds_max"], float), surface, occupied,
                     meta, stamp)
    except OSError as error:
        raise L2SError(f"scene folder {directory}: cannot read {Path(error.filename or '').name or 'a file'} "
                       f"({error.strerror})") from None


def scene_model(scene: Scene):
    """The ``mujoco.MjModel`` of ``scene.xml``, one per process for each of the latest
    ``MODELS_KEPT`` scene files (loaded again when the file changes), so that the episodes of one
    worker share it and its renderer. A user sets what it changes (the rig cameras' field of view)
    before each use and changes nothing else."""
    stat = scene.xml_path.stat()
    key = (str(scene.xml_path.resolve()), stat.st_mtime_ns, stat.st_size)
    model = _MODELS.get(key)
    if model is None:
        try:
            model = mujoco.MjModel.from_xml_path(str(scene.xml_path))
        except ValueError as error:
            detail = " ".join(str(error).split())[:200]
            raise _broken(Path(scene.dir), f"scene.xml does not load in MuJoCo ({detail})", scene.meta) from None
        _MODELS[key] = model
        while len(_MODELS) > MODELS_KEPT:
            _MODELS.popitem(last=False)
    _MODELS.move_to_end(key)
    return model


def build_scene(name: str, out_dir=None, seed: int | None = None, size: float | None = None, options=None,
                cache_dir=None, force: bool = False, progress=None) -> Path:
    """Build a catalogue scene (procedural or OSM) into ``out_dir`` (default scenes_mjcf/NAME), which
    must be absent or this scene's own earlier output unless ``force``."""
    out_dir = Path(out_dir) if out_dir is not None else folders.SCENES_ROOT / name
    if size is not None and np.isfinite(size):
        (options or BuildOptions()).check_area(name, float(size))
    recipe = scene_recipe(name, seed=seed, size=size)
    cache = cache_dir if cache_dir is not None else folders.SCENES_ROOT / ".cache" / "hulls"
    return build_recipe(recipe, out_dir, options, cache, force=force, progress=progress)


def _is_current(directory: Path) -> bool:
    """A built catalogue scene made by this builder version with the installed versions of the
    hull libraries (other builds are rebuilt on load: their collision hulls may differ)."""
    path = directory / "scene.json"
    if not path.is_file():
        return False
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError:
        return False
    return meta.get("builder_version") == BUILDER_VERSION and meta.get("hull_libraries") == hull_library_versions()


def load_scene(name_or_dir) -> Scene:
    """A scene by name (catalogue: built on demand into scenes_mjcf/NAME, rebuilt when it was made
    by an older builder; imported: scenes_mjcf/NAME) or by folder path (see ``scene_directory``)."""
    return read_scene(scene_directory(name_or_dir))


def imported_names() -> list[str]:
    """Names of the built scenes under scenes_mjcf/ that are not catalogue scenes (imports)."""
    if not folders.SCENES_ROOT.is_dir():
        return []
    return sorted(p.parent.name for p in folders.SCENES_ROOT.glob("*/scene.json") if p.parent.name not in SOURCES)


def _is_path(text: str) -> bool:
    return any(sep in text for sep in ("/", os.sep)) or text in (".", "..")


def resolve_scene(name_or_dir) -> tuple[str, Path]:
    """The one name resolution of every entry point, building nothing: ``(kind, folder)`` with kind
    "folder" (a text with a path separator, or a scene folder of that name in the working
    directory), "catalogue" or "imported" (a scene under scenes_mjcf/ that is not in the
    catalogue). An unknown name, or one that names more than one of these, is an L2SError."""
    text = str(name_or_dir)
    path = Path(text)
    if _is_path(text):
        if (path / "scene.json").is_file():
            return "folder", path
        raise L2SError(f"scene folder {path}: no scene.json (not a built scene)")
    stored = folders.SCENES_ROOT / text
    found = {}
    if text in SOURCES:
        found["catalogue"] = f"the catalogue scene {text!r}"
    if (stored / "scene.json").is_file() and (text not in SOURCES or _stored_generator(stored) == "import"):
        found["imported"] = f"the imported scene in {stored}"
    if (path / "scene.json").is_file() and path.resolve() != stored.resolve():
        found["folder"] = f"the folder ./{text}"
    if len(found) > 1:
        raise L2SError(f"scene name {text!r} is ambiguous: {' and '.join(found.values())}; "
                       f"give a folder as a path (e.g. ./{text}) or import under another name")
    if found:
        kind = next(iter(found))
        return kind, path if kind == "folder" else stored
    if path.exists():
        raise L2SError(f"scene folder {path}: no scene.json (not a built scene)")
    raise L2SError(f"unknown scene {text!r}; known scenes: {', '.join(list(SOURCES) + imported_names())}")


def scene_directory(name_or_dir) -> Path:
    """The folder of a scene named as ``resolve_scene`` reads it; a catalogue scene is built (or
    rebuilt, when an older builder made it) there first, one process at a time."""
    kind, directory = resolve_scene(name_or_dir)
    if kind == "catalogue" and not (_is_current(directory) and not _missing_committed(directory)):
        with folder_lock(directory, wait=True):
            _copy_committed(directory)
            if not _is_current(directory):
                build_scene(directory.name, directory)
    return directory


def _missing_committed(directory: Path) -> list[Path]:
    """The committed files (``CATALOGUE_FILES``: start manifest, recipe, README) of a catalogue
    scene that its folder outside the checkout lacks."""
    source = folders.catalogue_source() / directory.name
    if source.resolve() == directory.resolve():
        return []
    return [source / name for name in folders.CATALOGUE_FILES
            if (source / name).is_file() and not (directory / name).is_file()]


def _copy_committed(directory: Path) -> None:
    """Give a catalogue scene folder outside the checkout the committed files it lacks (before the
    build, which keeps the start manifest), so that every copy starts from the same poses."""
    for source in _missing_committed(directory):
        try:
            atomic_write_bytes(directory / source.name, source.read_bytes())
        except OSError as error:
            raise L2SError(f"scene {directory.name}: cannot write {source.name} into {directory} "
                           f"({error.strerror})") from None


def _stored_generator(directory: Path) -> str | None:
    try:
        return json.loads((directory / "scene.json").read_text()).get("options", {}).get("generator")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None
