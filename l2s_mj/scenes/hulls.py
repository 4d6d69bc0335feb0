"""Collision hulls per part: known convex pieces, the part's own hull when it is convex, or
coacd's convex decomposition (time-bounded per part, cached by content hash)."""

from __future__ import annotations

import hashlib
import io
import multiprocessing
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from l2s_mj.io import atomic_write_bytes
from l2s_mj.scenes.mesh import Part

COACD_PARAMS = dict(threshold=0.2, max_convex_hull=-1, preprocess_resolution=20, resolution=500, mcts_nodes=10,
                    mcts_iterations=20, mcts_max_depth=1, merge=False, max_ch_vertex=64, seed=0)
CONVEX_TOLERANCE = 1e-3


@dataclass
class HullReport:
    hulls: list[list[np.ndarray]]
    coacd_parts: int = 0
    cached_parts: int = 0
    timed_out_parts: int = 0


def hull_vertices(points: np.ndarray) -> np.ndarray | None:
    """Vertices of the convex hull of ``points``; None when the hull has no volume."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 4:
        return None
    try:
        hull = ConvexHull(points)
    except QhullError:
        return None
    if hull.volume < 1e-9:
        return None
    return points[np.sort(hull.vertices)]


def is_convex(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when the part's surface lies on its convex hull (every face on a hull facet plane);
    an open part (no bottom face) counts as convex too, its hull closing it."""
    try:
        hull = ConvexHull(vertices)
    except QhullError:
        return False
    if hull.volume < 1e-9:
        return False
    scale = float(np.ptp(vertices, axis=0).max())
    tris = vertices[faces]
    centroids = tris.mean(axis=1)
    distance = centroids @ hull.equations[:, :3].T + hull.equations[:, 3]
    on_surface = np.abs(distance).min(axis=1) <= CONVEX_TOLERANCE * scale
    return bool(on_surface.all())


def _content_key(vertices: np.ndarray, faces: np.ndarray) -> str:
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(np.round(vertices, 5)).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    digest.update(repr(sorted(COACD_PARAMS.items())).encode())
    return digest.hexdigest()[:32]


def _coacd_worker(vertices, faces, connection):
    import coacd

    coacd.set_log_level("off")
    parts = coacd.run_coacd(coacd.Mesh(vertices, faces), **COACD_PARAMS)
    connection.send([np.asarray(v, dtype=np.float64) for v, _ in parts])
    connection.close()


def _save_cache(path: Path, hulls: list[np.ndarray]) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, *hulls)
    atomic_write_bytes(path, buffer.getvalue())


def _load_cache(path: Path) -> list[np.ndarray] | None:
    if not path.is_file():
        return None
    with np.load(path) as data:
        return [data[f"arr_{i}"] for i in range(len(data.files))]


def collision_hulls(parts: list[Part], cache_dir: Path, time_limit: float = 20.0, workers: int = 2) -> HullReport:
    """Hull vertex sets per part. coacd runs in worker processes; one that exceeds ``time_limit``
    seconds is stopped and the part falls back to its convex hull (cached like a coacd result)."""
    hulls: list[list[np.ndarray] | None] = [None] * len(parts)
    report = HullReport(hulls)
    pending = []
    for index, part in enumerate(parts):
        if part.convex_pieces is not None:
            hulls[index] = [h for h in (hull_vertices(p) for p in part.convex_pieces) if h is not None]
        elif is_convex(part.vertices, part.faces):
            own = hull_vertices(part.vertices)
            hulls[index] = [own] if own is not None else []
        else:
            key = _content_key(part.vertices, part.faces)
            cached = _load_cache(cache_dir / f"{key}.npz")
            if cached is not None:
                hulls[index] = cached
                report.cached_parts += 1
            else:
                pending.append((index, key))
    context = multiprocessing.get_context("fork")
    running = {}
    while pending or running:
        while pending and len(running) < max(workers, 1):
            index, key = pending.pop(0)
            receiver, sender = context.Pipe(duplex=False)
            process = context.Process(target=_coacd_worker, args=(parts[index].vertices, parts[index].faces, sender))
            process.start()
            sender.close()
            running[index] = (process, receiver, key, time.monotonic())
        for index in list(running):
            process, receiver, key, started = running[index]
            result = None
            if receiver.poll(0.02):
                try:
                    result = receiver.recv()
                except EOFError:
                    result = []
            elif time.monotonic() - started < time_limit and process.is_alive():
                continue
            process.join(timeout=0 if result is not None else 0.1)
            if process.is_alive():
                process.terminate()
                process.join()
            receiver.close()
            del running[index]
            good = [h for h in (hull_vertices(v) for v in (result or [])) if h is not None]
            if good:
                report.coacd_parts += 1
            else:
                report.timed_out_parts += 1
                own = hull_vertices(parts[index].vertices)
                good = [own] if own is not None else []
            _save_cache(cache_dir / f"{key}.npz", good)
            hulls[index] = good
    return report
