"""Scene parts: triangle meshes with optional texture coordinates and known convex pieces."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from l2s_mj.errors import L2SError

PART_KINDS = ("building", "tree", "shrub", "pole", "wire", "part", "terrain")


@dataclass
class Part:
    """One scene part: the visual triangles (world frame, metres) and how to collide with it.

    ``uv`` holds one texture coordinate per vertex (or None: box projection is applied).
    ``convex_pieces`` lists point sets whose convex hulls are the collision geoms; None lets the
    builder decide (the part's own hull when it is convex, otherwise coacd).
    """

    name: str
    kind: str
    vertices: np.ndarray
    faces: np.ndarray
    material: str = "facade_0"
    uv: np.ndarray | None = None
    convex_pieces: list[np.ndarray] | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.uv is not None:
            self.uv = np.asarray(self.uv, dtype=np.float64).reshape(-1, 2)

    @property
    def triangles(self) -> np.ndarray:
        return self.vertices[self.faces]

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


def validate_mesh(label: str, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Check a raw mesh; return (vertices, faces without degenerate ones, number dropped)."""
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
    return vertices, faces[keep], int((~keep).sum())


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


def obj_text(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None) -> str:
    """Wavefront OBJ text (1-based indices; with ``vt`` lines when uv is given)."""
    lines = ["\n".join(f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in vertices)]
    one = faces + 1
    if uv is not None:
        lines.append("\n".join(f"vt {u:.5f} {v:.5f}" for u, v in uv))
        lines.append("\n".join(f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in one))
    else:
        lines.append("\n".join(f"f {a} {b} {c}" for a, b, c in one))
    return "\n".join(lines) + "\n"
