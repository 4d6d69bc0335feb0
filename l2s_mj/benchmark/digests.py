"""Content digests that a benchmark episode's key holds: scene file, start manifest, checkpoint, plugin module."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from l2s_mj.scenes import scene_directory
from l2s_mj.starts import MANIFEST_FILE
from l2s_mj.utilities.learned import DEFAULT_CHECKPOINT
from l2s_mj.utilities.plugins import provenance, resolve_utility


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


def manifest_digest(scene: str) -> str | None:
    """Content hash of the scene's start manifest (None before its first use makes it)."""
    path = scene_directory(scene) / MANIFEST_FILE
    if not path.is_file():
        return None
    return _file_digest(str(path.resolve()), path.stat().st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _file_digest(path: str, mtime_ns: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
