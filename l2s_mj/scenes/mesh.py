"""Scene parts: triangle meshes with optional texture coordinates and known convex pieces."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from l2s_mj.errors import L2SError

OBJ_DECIMALS = 4
PART_KINDS = ("building", "tree", "shrub", "pole", "wire", "part", "terrain")


@dataclass
class Part:
    """One scene part: the visual triangles (world frame, metres) and how to collide with it.

    ``uv`` holds one texture coordinate per vertex (or None: box projection is applied).
    ``convex_pieces`` lists point sets whose convex hulls are the collision geoms; None lets the
    builder decide (the part's own hull when it is convex, otherwise coacd).
    ``double_sided`` marks faces (bool per face, or None for none) that the visual mesh also carries
    with the opposite winding, so that renderers culling back faces see them from both sides.
    """

    name: str
    kind: str
    vertices: np.ndarray
    faces: np.ndarray
    material: str = "facade_0"
    uv: np.ndarray | None = None
    convex_pieces: list[np.ndarray] | None = None
    meta: dict = field(default_factory=dict)
    double_sided: np.ndarray | None = None

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.uv is not None:
            self.uv = np.asarray(self.uv, dtype=np.float64).reshape(-1, 2)
        if self.double_sided is not None:
            self.double_sided = np.asarray(self.double_sided, dtype=bool).reshape(-1)

    @property
    def triangles(self) -> np.ndarray:
        return self.vertices[self.faces]

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


def validate_mesh(label: str, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check a raw mesh; return (vertices, faces without degenerate ones, mask of the faces kept)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0 or faces.size == 0:
        raise L2SError(f"{label}: empty mesh (no vertices or no faces)")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise L2SError(f"{label}: faces must be triangles, got shape {faces.shape}")
    if not np.all(np.isfinite(vertices)):
        raise L2SError(f"{label}: vertices contain NaN or inf")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise L2SError(f"{label}: face indices out of range [0, {len(vertices)})")
    tris = vertices[faces]
    area2 = np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-12)
    keep = area2 > 1e-12 * scale * scale
    if not keep.any():
        raise L2SError(f"{label}: all {len(faces)} faces are degenerate (zero area)")
    return vertices, faces[keep], keep


@dataclass
class Repair:
    """What ``repair_mesh`` changed in one mesh (face counts)."""

    non_finite_faces: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    merged_vertices: int = 0
    flipped_faces: int = 0
    double_sided_faces: int = 0


def face_components(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Connected component label per face (faces sharing a vertex are connected)."""
    rows = np.repeat(np.arange(len(faces)), 3)
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, faces.reshape(-1) + len(faces))),
                       shape=(len(faces) + n_vertices,) * 2)
    return connected_components(graph, directed=False)[1][: len(faces)]


def orient_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Outward winding where it is knowable: (faces, double-sided mask, number of faces flipped).

    A connected piece that is closed and consistently wound (every directed edge once, its reverse
    once) is flipped whole when its signed volume is negative (inverted normals); any other piece
    is marked double-sided, since its outside cannot be told from its inside."""
    labels = face_components(faces, len(vertices))
    n = int(labels.max()) + 1 if len(labels) else 0
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    keys = directed[:, 0] * len(vertices) + directed[:, 1]
    reverse = directed[:, 1] * len(vertices) + directed[:, 0]
    unique_keys, counts = np.unique(keys, return_counts=True)
    once = counts[np.searchsorted(unique_keys, keys)] == 1
    good_edge = (once & np.isin(reverse, unique_keys)).reshape(-1, 3).all(axis=1)
    closed = np.bincount(labels, weights=~good_edge, minlength=n) == 0
    tris = vertices[faces]
    signed = np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])) / 6.0
    volume = np.bincount(labels, weights=signed, minlength=n)
    flip = (closed & (volume < 0))[labels]
    faces = np.where(flip[:, None], faces[:, ::-1], faces)
    return faces, ~closed[labels], int(flip.sum())


def repair_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, Repair]:
    """An imported mesh made safe to build: faces touching NaN/inf vertices, zero-area and repeated
    faces dropped, duplicate vertices merged, outward winding (see ``orient_faces``).
    Returns (vertices, faces, double-sided mask, what was repaired); faces may end up empty."""
    repair = Repair()
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    faces = faces[np.all((faces >= 0) & (faces < len(vertices)), axis=1)]
    finite = np.isfinite(vertices).all(axis=1)
    keep = finite[faces].all(axis=1)
    repair.non_finite_faces = int((~keep).sum())
    faces = faces[keep]
    if not len(faces):
        return np.zeros((0, 3)), faces, np.zeros(0, dtype=bool), repair
    used, inverse = np.unique(faces.reshape(-1), return_inverse=True)
    merged, index = np.unique(vertices[used], axis=0, return_inverse=True)
    repair.merged_vertices = int(len(used) - len(merged))
    vertices, faces = merged, index.reshape(-1)[inverse].reshape(-1, 3)
    tris = vertices[faces]
    area2 = np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-12)
    keep = area2 > 1e-12 * scale * scale
    repair.degenerate_faces = int((~keep).sum())
    faces = faces[keep]
    if len(faces):
        _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
        repair.duplicate_faces = int(len(faces) - len(first))
        faces = faces[np.sort(first)]
    if not len(faces):
        return vertices, faces, np.zeros(0, dtype=bool), repair
    faces, double, repair.flipped_faces = orient_faces(vertices, faces)
    repair.double_sided_faces = int(double.sum())
    return vertices, faces, double, repair


def unshare_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One vertex per face corner, so that every face can carry its own texture coordinates."""
    flat = vertices[faces].reshape(-1, 3)
    return flat, np.arange(len(flat), dtype=np.int64).reshape(-1, 3)


def box_projection_uv(vertices: np.ndarray, faces: np.ndarray, tile: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Texture coordinates by projecting each face on the plane its normal faces most.

    Walls (normal mostly horizontal) map (horizontal, z); roofs and ground map (x, y).
    Returns unshared (vertices, faces, uv).
    """
    tris = vertices[faces]
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    axis = np.argmax(np.abs(normal), axis=1)
    flat, new_faces = unshare_vertices(vertices, faces)
    corner_axis = np.repeat(axis, 3)
    u = np.where(corner_axis == 0, flat[:, 1], flat[:, 0])
    v = np.where(corner_axis == 2, flat[:, 1], flat[:, 2])
    return flat, new_faces, np.stack([u, v], axis=1) / tile


def _format_rows(template: str, rows: np.ndarray, chunk: int = 65536) -> str:
    """``template`` (one line with a trailing newline) filled with each row of ``rows``, in chunks
    (one %-format call per chunk: the same text as per-row f-strings, far faster)."""
    parts = []
    for start in range(0, len(rows), chunk):
        block = rows[start:start + chunk]
        parts.append((template * len(block)) % tuple(block.reshape(-1).tolist()))
    return "".join(parts)


def obj_text(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None) -> str:
    """Wavefront OBJ text (1-based indices; with ``vt`` lines when uv is given)."""
    d = OBJ_DECIMALS
    text = _format_rows(f"v %.{d}f %.{d}f %.{d}f\n", np.asarray(vertices, dtype=np.float64))
    one = np.asarray(faces, dtype=np.int64) + 1
    if uv is not None:
        text += _format_rows("vt %.5f %.5f\n", np.asarray(uv, dtype=np.float64))
        text += _format_rows("f %d/%d %d/%d %d/%d\n", np.repeat(one, 2, axis=1))
    else:
        text += _format_rows("f %d %d %d\n", one)
    return text
