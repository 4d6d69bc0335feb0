"""Collision hulls per part: known convex pieces, the part's own hull when it is convex, the
exact 2D decomposition of an extruded footprint with a flat roof, or, per connected piece, its
convex hull (small pieces), the footprint fallback (open or very large pieces) or coacd's convex
decomposition (closed pieces; bounded by its iteration parameters and seed, never by a clock or
its thread count, and cached by a translation-invariant content hash), so that the same part gives
the same hulls on any CPU with the same versions of ``HULL_LIBRARIES`` (scene.json records them).
manifold3d is pinned in pyproject.toml: its triangulation decides a footprint's convex pieces, and
4.0.0 triangulates otherwise than 3.5.x (osm_munich: 324 hulls instead of 313).

Every hull has volume: a flat part's or coacd's hull thinner than ``MIN_HULL_THICKNESS`` along a
principal axis is thickened to it (a thin box, as MuJoCo asks for flat pieces); the slivers that
a known decomposition leaves are dropped."""

from __future__ import annotations

import hashlib
import importlib.metadata
import io
import multiprocessing
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from scipy.spatial import ConvexHull, QhullError
from shapely.geometry import LineString, Polygon

from l2s_mj.errors import L2SError
from l2s_mj.io import atomic_write_bytes
from l2s_mj.scenes.mesh import Part, face_components
from l2s_mj.scenes.shapes import convex_decomposition

COACD_PARAMS = dict(threshold=0.2, max_convex_hull=-1, preprocess_resolution=20, resolution=500, mcts_nodes=10,
                    mcts_iterations=20, mcts_max_depth=1, merge=False, max_ch_vertex=64, seed=0)
CONVEX_TOLERANCE = 1e-3
CACHE_FORMAT = "deterministic-2"
MIN_HULL_THICKNESS = 0.01
SMALL_PIECE = 2.0
COACD_MAX_FACES = 20_000
HULL_LIBRARIES = ("coacd", "manifold3d", "scipy", "shapely")


@dataclass
class HullReport:
    hulls: list[list[np.ndarray]]
    coacd_parts: int = 0
    prism_parts: int = 0
    cached_parts: int = 0
    fallback_parts: int = 0
    thickened_hulls: int = 0
    dropped_hulls: int = 0


def hull_library_versions() -> dict[str, str]:
    """The installed versions of the libraries whose results decide the hulls."""
    return {name: importlib.metadata.version(name) for name in HULL_LIBRARIES}


def hull_vertices(points: np.ndarray, report: HullReport | None = None, thicken: bool = True) -> np.ndarray | None:
    """Vertices of the convex hull of ``points``, thickened along the principal axes where it is
    thinner than ``MIN_HULL_THICKNESS`` (without ``thicken``: None, for the slivers that a
    decomposition leaves); None for fewer than 3 points or a speck thinner than that in every
    direction (counted in ``report``)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 3:
        if report is not None:
            report.dropped_hulls += 1
        return None
    centred = points - points.mean(axis=0)
    axes = np.linalg.svd(centred, full_matrices=True)[2]
    thin = np.ptp(centred @ axes.T, axis=0) < MIN_HULL_THICKNESS
    if thin.all():
        if report is not None:
            report.dropped_hulls += 1
        return None
    if thin.any() and not thicken:
        return None
    if thin.any():
        offsets = [np.zeros(3)]
        for axis in axes[thin]:
            offsets = [o + sign * 0.5 * MIN_HULL_THICKNESS * axis for o in offsets for sign in (-1.0, 1.0)]
        points = np.concatenate([points + o for o in offsets])
        if report is not None:
            report.thickened_hulls += 1
    hull = _solid_hull(points)
    return None if hull is None else points[np.sort(hull.vertices)]


def _solid_hull(points: np.ndarray) -> ConvexHull | None:
    """The convex hull of ``points``; None where Qhull fails or it has no volume."""
    try:
        hull = ConvexHull(points)
    except QhullError:
        return None
    return None if hull.volume < 1e-9 else hull


def is_convex(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when the part's surface lies on its convex hull (every face on a hull facet plane);
    an open part (no bottom face) counts as convex too, its hull closing it."""
    hull = _solid_hull(vertices)
    if hull is None:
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
    tris = vertices[faces]
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    length = np.linalg.norm(normal, axis=1)
    upward = normal[:, 2] > 0.3 * np.maximum(length, 1e-12)
    shadows = [Polygon(t[:, :2]) for t in tris[upward] if abs(Polygon(t[:, :2]).area) > 1e-6]
    if not shadows:
        shadows = _enclosed_by_walls(tris)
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


def _enclosed_by_walls(tris: np.ndarray) -> list:
    """The ground regions that a part of walls only (no upward face) encloses: its triangles' edges
    projected on the ground, snapped to 1 cm, polygonised (empty when the walls enclose nothing)."""
    edges = np.round(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])[:, :, :2], 2)
    edges = edges[np.any(edges[:, 0] != edges[:, 1], axis=1)]
    if len(edges) == 0:
        return []
    lines = shapely.unary_union([LineString(edge) for edge in np.unique(edges, axis=0)])
    return [polygon for polygon in shapely.polygonize(getattr(lines, "geoms", [lines])).geoms if polygon.area > 1e-6]


def _fallback_hulls(vertices: np.ndarray, faces: np.ndarray, report: HullReport) -> list[np.ndarray]:
    """Hulls when coacd is not used or gives none: extruded-footprint pieces, else the convex hull."""
    try:
        pieces = [h for h in (hull_vertices(p, thicken=False) for p in extrusion_pieces(vertices, faces)) if h is not None]
    except (ValueError, RuntimeError):
        pieces = []
    if pieces:
        return pieces
    own = hull_vertices(vertices, report)
    return [own] if own is not None else []


def _content_key(vertices: np.ndarray, faces: np.ndarray) -> str:
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(np.round(vertices, 5)).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    digest.update(repr(sorted(COACD_PARAMS.items())).encode() + CACHE_FORMAT.encode())
    return digest.hexdigest()[:32]


def _coacd_worker(vertices, faces, connection):
    import coacd  # coacd: only when a hull is decomposed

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


def is_closed(faces: np.ndarray) -> bool:
    """Whether every edge of the mesh (vertices merged by position) is shared by exactly two faces."""
    edges = np.sort(np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    return bool(np.all(np.unique(edges, axis=0, return_counts=True)[1] == 2))


def _pieces(vertices: np.ndarray, faces: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The connected pieces of a mesh (faces sharing a vertex position), each with its own vertices
    merged by position."""
    merged, index = np.unique(vertices, axis=0, return_inverse=True)
    faces = index.reshape(-1)[faces]
    labels = face_components(faces, len(merged))
    pieces = []
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(labels.max() + 2))
    for a, b in zip(bounds[:-1], bounds[1:]):
        piece = faces[order[a:b]]
        used, inverse = np.unique(piece.reshape(-1), return_inverse=True)
        pieces.append((merged[used], inverse.reshape(-1, 3)))
    return pieces


@dataclass
class _Job:
    """One piece for coacd: its vertices in the world and relative to ``origin`` (its rounded
    min corner), so that equal pieces anywhere share one run and one cache entry."""

    part: int
    piece: int
    vertices: np.ndarray
    faces: np.ndarray
    origin: np.ndarray
    key: str

    @classmethod
    def of(cls, part: int, piece: int, vertices: np.ndarray, faces: np.ndarray) -> "_Job":
        origin = np.round(vertices.min(axis=0), 3)
        return cls(part, piece, vertices, faces, origin, _content_key(vertices - origin, faces))


def collision_hulls(parts: list[Part], cache_dir: Path, workers: int = 2, time_limit: float | None = None,
                    progress=None) -> HullReport:
    """Hull vertex sets per part. Parts that are no known convex set, convex or extruded footprint
    are split into connected pieces; a piece smaller than ``SMALL_PIECE`` m or thinner than a
    hull takes its convex hull, an open piece (coacd makes a shell of many slivers of it, slowly)
    or one with more than ``COACD_MAX_FACES`` faces the fallback, any other (closed) piece
    coacd's decomposition (in worker processes, cached by content; an empty entry records
    that coacd gave no usable hull, so the fallback is taken again). ``time_limit`` (s) stops the
    build with an error instead of ever changing its result; ``progress(text)`` reports on the way."""
    hulls: list[list] = [[] for _ in parts]
    report = HullReport(hulls)
    jobs: list[_Job] = []
    for index, part in enumerate(parts):
        if part.convex_pieces is not None:
            hulls[index] = [[h for h in (hull_vertices(p, thicken=False) for p in part.convex_pieces) if h is not None]]
            continue
        if is_convex(part.vertices, part.faces):
            own = hull_vertices(part.vertices, report)
            hulls[index] = [[own] if own is not None else []]
            continue
        if is_flat_prism(part.vertices, part.faces):
            hulls[index] = [_fallback_hulls(part.vertices, part.faces, report)]
            report.prism_parts += 1
            continue
        pieces = _pieces(part.vertices, part.faces)
        hulls[index] = [None] * len(pieces)
        for k, (vertices, faces) in enumerate(pieces):
            small = float(np.ptp(vertices, axis=0).max()) < SMALL_PIECE
            if small or len(faces) < 4 or is_convex(vertices, faces) or len(vertices) < 4:
                own = hull_vertices(vertices, report)
                hulls[index][k] = [own] if own is not None else []
            elif len(faces) > COACD_MAX_FACES or not is_closed(faces):
                hulls[index][k] = _fallback_hulls(vertices, faces, report)
                report.fallback_parts += 1
            else:
                jobs.append(_Job.of(index, k, vertices, faces))
    by_key: dict[str, list[_Job]] = {}
    for job in jobs:
        by_key.setdefault(job.key, []).append(job)
    pending = []
    for key, same in by_key.items():
        cached = _load_cache(cache_dir / f"{key}.npz")
        if cached is None:
            pending.append(same[0])
            continue
        report.cached_parts += len(same)
        for job in same:
            hulls[job.part][job.piece] = _accept(cached, job, report)
    todo = len(pending)
    if progress is not None and pending:
        progress(f"hulls: coacd on {todo} piece(s) ({len(jobs)} with repeats), {len(jobs) - sum(len(by_key[j.key]) for j in pending)} cached")
    deadline = None if time_limit is None else time.monotonic() + time_limit
    context = multiprocessing.get_context("fork")
    running: dict[int, tuple] = {}
    done = 0
    try:
        while pending or running:
            while pending and len(running) < max(workers, 1):
                job = pending.pop(0)
                receiver, sender = context.Pipe(duplex=False)
                process = context.Process(target=_coacd_worker, args=(job.vertices - job.origin, job.faces, sender))
                process.start()
                sender.close()
                running[id(job)] = (process, receiver, job)
            if deadline is not None and time.monotonic() > deadline:
                raise L2SError(f"collision hulls: coacd still running after the {time_limit:g} s time limit "
                               f"({done} of {todo} pieces done); raise --hull-time-limit")
            for handle in list(running):
                process, receiver, job = running[handle]
                if not receiver.poll(0.02):
                    if process.is_alive():
                        continue
                    result = []
                else:
                    try:
                        result = receiver.recv()
                    except EOFError:
                        result = []
                process.join()
                receiver.close()
                del running[handle]
                raw = [np.asarray(v, dtype=np.float64) for v in result if len(v) >= 3]
                _save_cache(cache_dir / f"{job.key}.npz", raw)
                for same in by_key[job.key]:
                    hulls[same.part][same.piece] = _accept(raw, same, report)
                done += 1
                if progress is not None and (done % 25 == 0 or done == todo):
                    progress(f"hulls: coacd {done}/{todo}")
    finally:
        for process, receiver, _ in running.values():
            process.terminate()
            process.join()
            receiver.close()
    report.hulls = [[h for piece in part for h in piece] for part in hulls]
    return report


def _accept(raw: list[np.ndarray], job: _Job, report: HullReport) -> list[np.ndarray]:
    """coacd's hulls of one piece (relative to its origin; thickened where thin), or the fallback
    when it gave none."""
    good = [h for h in (hull_vertices(v + job.origin, report) for v in raw) if h is not None]
    if good:
        report.coacd_parts += 1
        return good
    report.fallback_parts += 1
    return _fallback_hulls(job.vertices, job.faces, report)
