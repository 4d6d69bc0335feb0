"""Mesh generators for procedural parts: extruded footprints (flat or mansard roofs), gabled
houses, trees, shrubs, poles and wires. Each returns vertices, faces, uv and convex pieces."""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d
import numpy as np
import trimesh
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from l2s_mj.scenes.mesh import Part, box_projection_uv
from l2s_mj.scenes.textures import tile_metres


@dataclass
class MeshPiece:
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    convex_pieces: list[np.ndarray]


def merge_pieces(pieces: list[MeshPiece]) -> MeshPiece:
    offsets = np.cumsum([0] + [len(p.vertices) for p in pieces[:-1]])
    return MeshPiece(
        np.concatenate([p.vertices for p in pieces]),
        np.concatenate([p.faces + o for p, o in zip(pieces, offsets)]),
        np.concatenate([p.uv for p in pieces]),
        [c for p in pieces for c in p.convex_pieces],
    )


def make_part(name: str, kind: str, material: str, piece: MeshPiece, **meta) -> Part:
    return Part(name, kind, piece.vertices, piece.faces, material, piece.uv, piece.convex_pieces, dict(meta))


def _rings(polygon: Polygon) -> list[np.ndarray]:
    """Exterior ring counter-clockwise, holes clockwise, without the closing point."""
    polygon = orient(polygon, 1.0)
    return [np.asarray(polygon.exterior.coords)[:-1]] + [np.asarray(r.coords)[:-1] for r in polygon.interiors]


def _mitre_offset(ring: np.ndarray, distance: float) -> np.ndarray:
    """Offset a ring to its left (into the solid for CCW exteriors and CW holes) with mitred corners."""
    incoming = ring - np.roll(ring, 1, axis=0)
    outgoing = np.roll(ring, -1, axis=0) - ring
    incoming /= np.linalg.norm(incoming, axis=1, keepdims=True)
    outgoing /= np.linalg.norm(outgoing, axis=1, keepdims=True)
    n_in = np.stack([-incoming[:, 1], incoming[:, 0]], axis=1)
    n_out = np.stack([-outgoing[:, 1], outgoing[:, 0]], axis=1)
    denom = 1.0 + np.sum(n_in * n_out, axis=1, keepdims=True)
    return ring + distance * (n_in + n_out) / denom


def _cap(rings: list[np.ndarray], z: float, tile: float) -> MeshPiece:
    """Flat upward-facing cap over the rings at height z, planar texture coordinates."""
    points = np.concatenate(rings)
    tris = np.asarray(manifold3d.triangulate([r.astype(np.float64) for r in rings]), dtype=np.int64).reshape(-1, 3)
    corners = points[tris]
    ab, ac = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area2 = ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0]
    vertices = np.column_stack([points, np.full(len(points), z)])
    return MeshPiece(vertices, tris[np.abs(area2) > 1e-9], points / tile, [])


def _band(lower: np.ndarray, upper: np.ndarray, z0: float, z1: float, tile: float) -> MeshPiece:
    """Quads between a ring at z0 and a matching ring at z1 (walls or roof slopes)."""
    n = len(lower)
    nxt = np.roll(np.arange(n), -1)
    a0 = np.column_stack([lower, np.full(n, z0)])
    b0 = a0[nxt]
    a1 = np.column_stack([upper, np.full(n, z1)])
    b1 = a1[nxt]
    vertices = np.stack([a0, b0, b1, a1], axis=1).reshape(-1, 3)
    edge = np.linalg.norm(lower[nxt] - lower, axis=1)
    u0 = np.concatenate([[0.0], np.cumsum(edge)[:-1]])
    slant = float(np.hypot(np.linalg.norm(upper - lower, axis=1).mean(), z1 - z0))
    v0, v1 = z0 / tile, (z0 + slant) / tile
    uv = np.stack(
        [np.column_stack([u0, np.full(n, v0)]), np.column_stack([u0 + edge, np.full(n, v0)]),
         np.column_stack([u0 + edge, np.full(n, v1)]), np.column_stack([u0, np.full(n, v1)])], axis=1
    ).reshape(-1, 2)
    uv[:, 0] /= tile
    base = 4 * np.arange(n)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    return MeshPiece(vertices, faces, uv, [])


def convex_decomposition(polygon: Polygon) -> list[Polygon]:
    """Convex pieces of a polygon (with holes): triangulation merged greedily (Hertel-Mehlhorn); the
    pieces follow manifold3d's triangulation, so its version is pinned."""
    rings = _rings(polygon)
    points = np.concatenate(rings)
    tris = np.asarray(manifold3d.triangulate(rings), dtype=np.int64).reshape(-1, 3)
    polys = {i: list(t) for i, t in enumerate(tris)}
    edge_owner = {}
    for pid, tri in polys.items():
        for k in range(3):
            edge_owner[(tri[k], tri[(k + 1) % 3])] = pid

    def convex(loop):
        p = points[loop]
        d1 = np.roll(p, -1, axis=0) - p
        d2 = np.roll(d1, -1, axis=0)
        return bool(np.all(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > -1e-9))

    diagonals = sorted(
        {(a, b) for (a, b) in edge_owner if (b, a) in edge_owner and a < b},
        key=lambda e: -np.linalg.norm(points[e[0]] - points[e[1]]),
    )
    for a, b in diagonals:
        p1, p2 = edge_owner.get((a, b)), edge_owner.get((b, a))
        if p1 is None or p2 is None or p1 == p2:
            continue
        l1, l2 = polys[p1], polys[p2]
        i1, i2 = l1.index(b), l2.index(a)
        merged = l1[i1:] + l1[:i1]
        merged = merged[:-1] + (l2[i2:] + l2[:i2])[:-1]
        if not convex(merged):
            continue
        polys[p1] = merged
        del polys[p2]
        for k in range(len(merged)):
            edge_owner[(merged[k], merged[(k + 1) % len(merged)])] = p1
        edge_owner.pop((a, b), None)
        edge_owner.pop((b, a), None)
    return [Polygon(points[loop]) for _, loop in sorted(polys.items())]


def prism(footprint: Polygon, z0: float, z1: float, roof: str = "flat", mansard_height: float = 3.5,
          mansard_inset: float = 2.0, roof_exclude: Polygon | None = None) -> MeshPiece:
    """Walls of a footprint from z0 to z1 and its roof; no bottom face (it stands on something).

    ``roof="mansard"`` slopes the roof inward by ``mansard_inset`` over ``mansard_height``;
    ``roof_exclude`` leaves that area of a flat roof open (a tower standing on a podium).
    """
    tile = tile_metres("facade")
    footprint = footprint.simplify(1e-6)
    rings = _rings(footprint)
    pieces = [_band(r, r, z0, z1, tile) for r in rings]
    top_z, top_polygon = z1, footprint
    if roof == "mansard":
        inset = [_mitre_offset(r, mansard_inset) for r in rings]
        inset_polygon = Polygon(inset[0], inset[1:])
        if inset_polygon.is_valid and inset_polygon.area > 0.2 * footprint.area:
            pieces += [_band(r, i, z1, z1 + mansard_height, tile) for r, i in zip(rings, inset)]
            top_z, top_polygon, rings = z1 + mansard_height, inset_polygon, inset
    if roof_exclude is not None:
        top_polygon = top_polygon.difference(roof_exclude)
        for poly in getattr(top_polygon, "geoms", [top_polygon]):
            if poly.area > 1e-6:
                pieces.append(_cap(_rings(poly), top_z, tile))
    else:
        pieces.append(_cap(rings, top_z, tile))
    mesh = merge_pieces(pieces)
    for convex_piece in convex_decomposition(footprint):
        corners = np.asarray(convex_piece.exterior.coords)[:-1]
        points = [np.column_stack([corners, np.full(len(corners), z)]) for z in (z0, z1)]
        if top_z > z1:
            top = convex_piece.intersection(top_polygon)
            for poly in getattr(top, "geoms", [top]):
                if isinstance(poly, Polygon) and poly.area > 1e-6:
                    ring = np.asarray(poly.exterior.coords)[:-1]
                    points.append(np.column_stack([ring, np.full(len(ring), top_z)]))
        mesh.convex_pieces.append(np.concatenate(points))
    return mesh


def _local_piece(mesh: trimesh.Trimesh, material: str, transform: np.ndarray, convex: bool = True) -> MeshPiece:
    vertices, faces, uv = box_projection_uv(np.asarray(mesh.vertices), np.asarray(mesh.faces), tile_metres(material))
    vertices = vertices @ transform[:3, :3].T + transform[:3, 3]
    return MeshPiece(vertices, faces, uv, [vertices.copy()] if convex else [])


def _placement(x: float, y: float, z: float = 0.0, angle: float = 0.0) -> np.ndarray:
    transform = trimesh.transformations.rotation_matrix(angle, [0, 0, 1])
    transform[:3, 3] = [x, y, z]
    return transform


def gabled_house(x: float, y: float, angle: float, length: float, width: float, wall: float, ridge: float) -> MeshPiece:
    """Box with a gable roof, ridge along the local x axis: one convex piece."""
    hl, hw = length / 2, width / 2
    vertices = np.array(
        [[-hl, -hw, 0], [hl, -hw, 0], [hl, hw, 0], [-hl, hw, 0],
         [-hl, -hw, wall], [hl, -hw, wall], [hl, hw, wall], [-hl, hw, wall],
         [-hl, 0, wall + ridge], [hl, 0, wall + ridge]], dtype=np.float64)
    faces = np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7],
                      [4, 5, 9], [4, 9, 8], [6, 7, 8], [6, 8, 9], [5, 6, 9], [7, 4, 8]])
    return _local_piece(trimesh.Trimesh(vertices, faces, process=False), "facade", _placement(x, y, 0.0, angle))


def tree(rng: np.random.Generator, x: float, y: float) -> tuple[MeshPiece, MeshPiece]:
    """Trunk and crown (ellipsoid, cone, spindle or column), each convex: (trunk, crown)."""
    height = rng.uniform(5.0, 14.0)
    shape = rng.choice(["ellipsoid", "cone", "spindle", "column"])
    crown_base = height * rng.uniform(0.25, 0.45)
    crown_h = height - crown_base
    radius = crown_h * rng.uniform(0.3, 0.55)
    if shape == "ellipsoid":
        crown = trimesh.creation.icosphere(subdivisions=2)
        crown.apply_scale([radius, radius, crown_h / 2])
        crown.apply_translation([0, 0, crown_base + crown_h / 2])
    elif shape == "cone":
        crown = trimesh.creation.cone(radius=radius, height=crown_h, sections=12)
        crown.apply_translation([0, 0, crown_base])
    elif shape == "spindle":
        lower = trimesh.creation.cone(radius=radius, height=crown_h * 0.3, sections=12)
        lower.apply_transform(trimesh.transformations.rotation_matrix(np.pi, [1, 0, 0]))
        lower.apply_translation([0, 0, crown_base + crown_h * 0.3])
        upper = trimesh.creation.cone(radius=radius, height=crown_h * 0.7, sections=12)
        upper.apply_translation([0, 0, crown_base + crown_h * 0.3])
        crown = trimesh.convex.convex_hull(np.concatenate([lower.vertices, upper.vertices]))
    else:
        crown = trimesh.creation.cylinder(radius=radius * 0.7, height=crown_h, sections=12)
        crown.apply_translation([0, 0, crown_base + crown_h / 2])
    trunk_r = rng.uniform(0.12, 0.3)
    trunk_top = crown_base + (0.02 if shape in ("ellipsoid", "spindle") else 0.0) * crown_h
    trunk = trimesh.creation.cylinder(radius=trunk_r, height=trunk_top, sections=8)
    trunk.apply_translation([0, 0, trunk_top / 2])
    place = _placement(x, y, 0.0, rng.uniform(0, 2 * np.pi))
    return _local_piece(trunk, "bark", place), _local_piece(crown, "foliage", place)


def shrub(rng: np.random.Generator, x: float, y: float) -> MeshPiece:
    ball = trimesh.creation.icosphere(subdivisions=1)
    r = rng.uniform(0.5, 1.3)
    ball.apply_scale([r, r * rng.uniform(0.7, 1.0), r * rng.uniform(0.6, 0.9)])
    ball.apply_translation([0, 0, r * 0.6])
    return _local_piece(ball, "foliage", _placement(x, y, 0.0, rng.uniform(0, np.pi)))


def utility_pole(x: float, y: float, angle: float, height: float = 9.0) -> MeshPiece:
    """Pole with a cross-arm; wires attach at the arm ends (see ``pole_arm_ends``)."""
    pole = trimesh.creation.cylinder(radius=0.14, height=height, sections=8)
    pole.apply_translation([0, 0, height / 2])
    arm = trimesh.creation.box([0.15, 2.0, 0.15])
    arm.apply_translation([0, 0, height - 0.6])
    place = _placement(x, y, 0.0, angle)
    return merge_pieces([_local_piece(pole, "metal", place), _local_piece(arm, "metal", place)])


def pole_arm_ends(x: float, y: float, angle: float, height: float = 9.0) -> np.ndarray:
    side = np.array([-np.sin(angle), np.cos(angle), 0.0]) * 0.9
    top = np.array([x, y, height - 0.5])
    return np.stack([top - side, top + side])


def wire(start: np.ndarray, end: np.ndarray, sag: float = 0.6, segments: int = 6, radius: float = 0.02) -> MeshPiece:
    """A sagging wire as thin boxes along a parabola, each box convex."""
    t = np.linspace(0.0, 1.0, segments + 1)
    points = start[None] + (end - start)[None] * t[:, None]
    points[:, 2] -= sag * 4.0 * t * (1.0 - t)
    pieces = []
    for a, b in zip(points[:-1], points[1:]):
        length = float(np.linalg.norm(b - a))
        box = trimesh.creation.box([length, 2 * radius, 2 * radius])
        direction = (b - a) / length
        transform = trimesh.geometry.align_vectors([1, 0, 0], direction)
        transform[:3, 3] = (a + b) / 2
        pieces.append(_local_piece(box, "metal", transform))
    return merge_pieces(pieces)

