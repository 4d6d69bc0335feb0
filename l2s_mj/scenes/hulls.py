"""Collision hulls per part: known convex pieces, the part's own hull when it is convex, the
exact 2D decomposition of an extruded footprint with a flat roof, or coacd's convex decomposition
(time-bounded per part, cached by content hash; on timeout the part is read as an extruded
footprint)."""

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
    prism_parts: int = 0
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


def is_flat_prism(vertices: np.ndarray, faces: np.ndarray, tolerance: float = 1e-3) -> bool:
    """True for an extruded footprint: vertical walls plus horizontal faces only at the lowest and
    the highest height (one flat roof), so that ``extrusion_pieces`` decomposes it exactly."""
    tris = vertices[faces]
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    horizontal = np.abs(normal[:, 2]) > 1.0 - tolerance
    if not np.all(horizontal | (np.abs(normal[:, 2]) < tolerance)) or not horizontal.any():
        return False
    low, high = vertices[:, 2].min(), vertices[:, 2].max()
    scale = max(high - low, 1e-9)
    heights = tris[horizontal][:, :, 2]
    at_top = np.all(np.abs(heights - high) <= tolerance * scale, axis=1)
    at_bottom = np.all(np.abs(heights - low) <= tolerance * scale, axis=1)
    return bool(np.all(at_top | at_bottom) and at_top.any())


def extrusion_pieces(vertices: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """Convex pieces of a building read as an extruded footprint: the union of its upward faces
    projected on the ground, split into convex polygons, each raised from the part's lowest point
    to the highest vertex above it. Empty when the part has no upward faces."""
    import shapely
    from shapely.geometry import Polygon

    from l2s_mj.scenes.shapes import convex_decomposition

    tris = vertices[faces]
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    length = np.linalg.norm(normal, axis=1)
    upward = normal[:, 2] > 0.3 * np.maximum(length, 1e-12)
    shadows = [Polygon(t[:, :2]) for t in tris[upward] if abs(Polygon(t[:, :2]).area) > 1e-6]
    if not shadows:
        return []
    footprint = shapely.unary_union(shadows).buffer(0.05, join_style="mitre").buffer(-0.05, join_style="mitre").simplify(0.1)
    bottom = float(vertices[:, 2].min())
    pieces = []
    for polygon in getattr(footprint, "geoms", [footprint]):
        if not isinstance(polygon, Polygon) or polygon.area < 0.5:
            continue
        for piece in convex_decomposition(polygon):
            corners = np.asarray(piece.exterior.coords)[:-1]
            near = shapely.contains_xy(piece.buffer(0.5), vertices[:, 0], vertices[:, 1])
            top = float(vertices[near, 2].max()) if near.any() else float(vertices[:, 2].max())
            pieces.append(np.concatenate([np.column_stack([corners, np.full(len(corners), z)]) for z in (bottom, top)]))
    return pieces


def _fallback_hulls(vertices: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """Hulls when coacd fails or runs out of time: extruded-footprint pieces, else the convex hull."""
    try:
        pieces = [h for h in (hull_vertices(p) for p in extrusion_pieces(vertices, faces)) if h is not None]
    except (ValueError, RuntimeError):
        pieces = []
    if pieces:
        return pieces
    own = hull_vertices(vertices)
    return [own] if own is not None else []


def _content_key(vertices: np.ndarray, faces: np.ndarray) -> str:
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(np.round(vertices, 5)).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    digest.update(repr(sorted(COACD_PARAMS.items())).encode() + b"timeouts-stored-empty")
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
    seconds is stopped and the part falls back to ``_fallback_hulls``; the cache then records an
    empty entry, so a rebuild takes the fallback again without running coacd."""
    hulls: list[list[np.ndarray] | None] = [None] * len(parts)
    report = HullReport(hulls)
    pending = []
    for index, part in enumerate(parts):
        if part.convex_pieces is not None:
            hulls[index] = [h for h in (hull_vertices(p) for p in part.convex_pieces) if h is not None]
        elif is_convex(part.vertices, part.faces):
            own = hull_vertices(part.vertices)
            hulls[index] = [own] if own is not None else []
        elif is_flat_prism(part.vertices, part.faces):
            hulls[index] = _fallback_hulls(part.vertices, part.faces)
            report.prism_parts += 1
        else:
            key = _content_key(part.vertices, part.faces)
            cached = _load_cache(cache_dir / f"{key}.npz")
            if cached is not None:
                hulls[index] = cached or _fallback_hulls(part.vertices, part.faces)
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
            _save_cache(cache_dir / f"{key}.npz", good)
            if good:
                report.coacd_parts += 1
            else:
                report.timed_out_parts += 1
                good = _fallback_hulls(parts[index].vertices, parts[index].faces)
            hulls[index] = good
    return report
