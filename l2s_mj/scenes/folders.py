"""Scene folders on disk: which folders a build may replace, and one lock per folder.

A build replaces its output folder whole (``io.atomic_dir``), so it first checks that the folder
is absent, empty, or holds only what this tool writes into a scene folder; anything else is
replaced only with ``force``. The folder's start manifest (``START_MANIFEST``, written by the
episode level's ``l2s starts``) is carried over into the rebuilt folder, never removed: its digest
tells whether it still fits the rebuilt scene. The lock keeps two builds (or a build and an
on-demand load, or a manifest being written) of one folder apart.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
from pathlib import Path

from l2s_mj.errors import L2SError

HOME_VARIABLE = "L2S_MJ_HOME"  # the data folder (scenes in its scenes/), for installed use
CHECKOUT_SCENES = Path(__file__).resolve().parents[2] / "scenes_mjcf"  # a source checkout's scene folder
PACKAGED_CATALOGUE = Path(__file__).resolve().parents[1] / "data" / "catalogue"  # the wheel's copy of its files
CATALOGUE_FILES = ("README.md", "recipe.json", "starts.json")  # committed per catalogue scene (scenes_mjcf/NAME/)


def data_home() -> Path:
    """Where built scenes live outside a checkout: ``$L2S_MJ_HOME``, else the per-user data folder
    (``$XDG_DATA_HOME/l2s-mj``, default ``~/.local/share/l2s-mj``)."""
    if os.environ.get(HOME_VARIABLE):
        return Path(os.environ[HOME_VARIABLE]).expanduser()
    return Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share") / "l2s-mj"


def scenes_root() -> Path:
    """The folder of named scenes: ``$L2S_MJ_HOME/scenes`` when set, else a source checkout's
    ``scenes_mjcf/``, else the per-user data folder's ``scenes/``."""
    if not os.environ.get(HOME_VARIABLE) and (CHECKOUT_SCENES / "README.md").is_file():
        return CHECKOUT_SCENES
    return data_home() / "scenes"


def catalogue_source() -> Path:
    """The committed files of the catalogue scenes (``CATALOGUE_FILES`` in NAME/): the checkout's
    ``scenes_mjcf/``, or the copy an installed wheel carries."""
    return PACKAGED_CATALOGUE if PACKAGED_CATALOGUE.is_dir() else CHECKOUT_SCENES


SCENES_ROOT = scenes_root()  # the built scenes, by name
START_MANIFEST = "starts.json"
OUTPUT_ENTRIES = frozenset({"scene.xml", "assets", "surface_voxels.npz", "scene.json", "README.md", "recipe.json",
                            START_MANIFEST})
MAX_FOLDER_NAME = 200
_HELD: dict[str, int] = {}


def folder_scene(path: Path) -> dict | None:
    """``{"name", "generator"}`` of a folder that holds only this tool's scene output (a built scene,
    or the committed README.md, recipe.json and starts.json of a catalogue scene); None for any other
    folder."""
    entries = {entry.name for entry in path.iterdir()}
    if not entries or not entries <= OUTPUT_ENTRIES:
        return None
    for file, generator_of in (("scene.json", lambda d: d.get("options", {}).get("generator")),
                               ("recipe.json", lambda d: d.get("generator"))):
        if file in entries:
            try:
                data = json.loads((path / file).read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                return None
            if not isinstance(data, dict) or not isinstance(data.get("name"), str):
                return None
            return {"name": data["name"], "generator": generator_of(data)}
    return None


def check_target(out_dir: Path, name: str, generator: str, force: bool = False, replace_same: bool = True) -> None:
    """Refuse (L2SError) to build into ``out_dir`` when that would replace something it should not:
    a file (always), a folder not made by this tool, or another scene (unless ``force``). The same
    scene's earlier output is replaced when ``replace_same``."""
    if len(out_dir.name.encode()) > MAX_FOLDER_NAME:
        raise L2SError(f"scene folder name {out_dir.name[:40]!r}...: longer than {MAX_FOLDER_NAME} bytes")
    if out_dir.is_symlink() or (out_dir.exists() and not out_dir.is_dir()):
        raise L2SError(f"{out_dir}: exists and is not a folder; refusing to replace it")
    if not out_dir.exists():
        return
    try:
        if not any(out_dir.iterdir()):
            return
        owner = folder_scene(out_dir)
    except OSError as error:
        raise L2SError(f"{out_dir}: cannot read ({error.strerror})") from None
    if force:
        return
    if owner is None:
        raise L2SError(f"{out_dir}: exists and is not a scene folder made by l2s; pass --force to replace it")
    if replace_same and owner["name"] == name and owner["generator"] == generator:
        return
    raise L2SError(f"scene {owner['name']!r} already exists at {out_dir}; pass --force to replace it")


def carry_start_manifest(old_dir: Path, new_dir: Path) -> None:
    """Copy ``old_dir``'s start manifest (if any) into the folder about to replace it."""
    manifest = old_dir / START_MANIFEST
    if manifest.is_file():
        (new_dir / START_MANIFEST).write_bytes(manifest.read_bytes())


@contextlib.contextmanager
def folder_lock(out_dir: Path, wait: bool):
    """Hold the lock of ``out_dir`` (lock files live in scenes_mjcf/.cache/locks/; re-entrant within
    a process); without ``wait`` a folder another process is building gives an L2SError at once."""
    key = hashlib.sha256(str(Path(os.path.abspath(out_dir))).encode()).hexdigest()[:24]
    if _HELD.get(key):
        _HELD[key] += 1
        try:
            yield
        finally:
            _HELD[key] -= 1
        return
    locks = SCENES_ROOT / ".cache" / "locks"
    try:
        locks.mkdir(parents=True, exist_ok=True)
        handle = open(locks / f"{key}.lock", "w")
    except OSError as error:
        raise L2SError(f"scene folder {out_dir}: cannot create its lock in {locks} ({error.strerror})") from None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            raise L2SError(f"scene folder {out_dir}: another process is building it now; wait for it to finish") from None
        _HELD[key] = 1
        try:
            yield
        finally:
            del _HELD[key]
