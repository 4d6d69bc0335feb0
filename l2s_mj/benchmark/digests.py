"""What a benchmark episode's key holds beside its settings: the key version and the content digests
of its scene file, start manifest, checkpoint and plugin module, and the scene's voxel size."""

from __future__ import annotations

import functools
import json
from pathlib import Path

from l2s_mj.io import file_sha256
from l2s_mj.scenes import scene_directory
from l2s_mj.starts import MANIFEST_FILE
from l2s_mj.utilities.learned import DEFAULT_CHECKPOINT
from l2s_mj.utilities.plugins import provenance, resolve_utility

KEY_VERSION = 2  # bumped when what a key holds changes (an older results folder then reruns, never mixes)


def checkpoint_digest(checkpoint: str | None) -> str | None:
    """Content hash of the learned utility's checkpoint (the shipped one when None)."""
    path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
    if not path.is_file():
        return None
    return _file_digest(str(path.resolve()), path.stat().st_mtime_ns)


def utility_provenance(utility: str) -> dict:
    """Where a utility's code comes from: distribution, version, module file and its SHA-256."""
    return provenance(resolve_utility(utility))


def scene_digest(scene: str) -> str:
    """Content hash of the scene's built ``scene.xml`` (a rebuilt scene invalidates its episodes)."""
    path = scene_directory(scene) / "scene.xml"
    return _file_digest(str(path.resolve()), path.stat().st_mtime_ns)


def scene_voxel_size(scene: str) -> float:
    """The voxel size the scene (and so its map) was built with, from its ``scene.json``."""
    path = scene_directory(scene) / "scene.json"
    return _voxel_size(str(path.resolve()), path.stat().st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _voxel_size(path: str, mtime_ns: int) -> float:
    return float(json.loads(Path(path).read_text())["voxel_size"])


def manifest_digest(scene: str) -> str | None:
    """Content hash of the scene's start manifest (None before its first use makes it)."""
    path = scene_directory(scene) / MANIFEST_FILE
    if not path.is_file():
        return None
    return _file_digest(str(path.resolve()), path.stat().st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _file_digest(path: str, mtime_ns: int) -> str:
    return file_sha256(path)
