"""Natural terrain, the paper's untested "rock formations and other natural landscapes".

Rolling ground (a terrain mesh, a height field for collision) with cliffs (escarpments of rock
slabs along a curved line), rock formations (tors: stacked rocks; outcrops: clusters of large
rocks) and boulders. Every rock is a convex piece cut flat just below the ground under it; a
feature's visual mesh is the union of its pieces (no hidden inner faces in the surface voxels)
and its collision hulls are the pieces themselves. Deterministic from (seed, size); the area is a
square of ``size`` metres centred on the origin. The ground is not surface (as in the cities):
the rocks and cliffs are what is explored.
"""

from __future__ import annotations

import cv2
import manifold3d
import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.scenes.build import SceneRecipe
from l2s_mj.scenes.mesh import Part
from l2s_mj.scenes.procedural import PROCEDURAL_LICENCE

TERRAIN_CELL = 1.0  # terrain mesh spacing (m)
TERRAIN_MARGIN = 4.0  # the terrain mesh reaches this far past the area (the grid's margin is 2 m)
ROCK_EMBED = 0.3  # rocks are cut flat this far below the lowest ground under them
FEATURE_GAP = 3.0  # free space kept between features (the 1 m rig passes between them)
HECTARE = 10_000.0
MAX_PLACEMENT_TRIES = 200


def _ground_heights(rng: np.random.Generator, xs: np.ndarray, ys: np.ndarray, relief: float) -> np.ndarray:
    """Heights [len(xs), len(ys)]: three octaves of smooth noise, peak-to-peak about ``relief``."""
    nx, ny = len(xs), len(ys)
    heights = np.zeros((nx, ny), dtype=np.float64)
    for cells, weight in ((3, 1.0), (7, 0.35), (15, 0.12)):
        coarse = rng.uniform(-1.0, 1.0, (cells + 1, cells + 1)).astype(np.float32)
        heights += weight * cv2.resize(coarse, (ny, nx), interpolation=cv2.INTER_CUBIC).astype(np.float64)
    span = np.ptp(heights)
    return (heights - heights.mean()) * (relief / span if span > 0 else 0.0)


class Ground:
    """The terrain's height grid and bilinear heights at any (x, y) inside it."""

    def __init__(self, xs: np.ndarray, ys: np.ndarray, heights: np.ndarray):
        self.xs, self.ys, self.heights = xs, ys, heights

    def at(self, points: np.ndarray) -> np.ndarray:
        points = np.atleast_2d(points)
        fx = np.clip((points[:, 0] - self.xs[0]) / TERRAIN_CELL, 0, len(self.xs) - 1.001)
        fy = np.clip((points[:, 1] - self.ys[0]) / TERRAIN_CELL, 0, len(self.ys) - 1.001)
        i, j = fx.astype(int), fy.astype(int)
        a, b = fx - i, fy - j
        h = self.heights
        return ((1 - a) * (1 - b) * h[i, j] + a * (1 - b) * h[i + 1, j] + (1 - a) * b * h[i, j + 1]
                + a * b * h[i + 1, j + 1])

    def part(self) -> Part:
        """The terrain mesh (triangles facing up)."""
        gx, gy = np.meshgrid(self.xs, self.ys, indexing="ij")
        vertices = np.column_stack([gx.ravel(), gy.ravel(), self.heights.ravel()])
        ny = len(self.ys)
        i, j = np.meshgrid(np.arange(len(self.xs) - 1), np.arange(ny - 1), indexing="ij")
        a = (i * ny + j).ravel()
        b, c, d = a + ny, a + ny + 1, a + 1
        faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
        return Part("terrain", "terrain", vertices, faces, "ground")


def _rock_points(rng: np.random.Generator, centre, radii, count: int = 28) -> np.ndarray:
    """Points of a rough ellipsoidal rock: random directions, radii jittered, turned about z."""
    directions = rng.standard_normal((count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = directions * np.asarray(radii) * rng.uniform(0.8, 1.0, (count, 1))
    angle = rng.uniform(0, 2 * np.pi)
    turn = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    return points @ turn.T + np.asarray(centre)


def _cut_piece(ground: Ground, points: np.ndarray):
    """The convex hull of ``points`` cut flat ROCK_EMBED below the lowest ground under it."""
    floor = float(ground.at(np.vstack([points[:, :2], points[:, :2].mean(axis=0)])).min()) - ROCK_EMBED
    return manifold3d.Manifold.hull_points(points).trim_by_plane((0.0, 0.0, 1.0), floor)


def _feature(name: str, kind: str, pieces: list) -> Part | None:
    """A part from convex manifolds: the union as its mesh, each piece as a collision hull."""
    pieces = [p for p in pieces if not p.is_empty() and p.volume() > 1e-3]
    if not pieces:
        return None
    mesh = manifold3d.Manifold.batch_boolean(pieces, manifold3d.OpType.Add).to_mesh64()
    hulls = [np.asarray(p.to_mesh64().vert_properties[:, :3], dtype=np.float64) for p in pieces]
    return Part(name, kind, np.asarray(mesh.vert_properties[:, :3]), np.asarray(mesh.tri_verts, dtype=np.int64),
                "rock", convex_pieces=hulls)


def _boulder(rng, ground: Ground, centre_xy, radius: float):
    height = radius * rng.uniform(0.6, 1.0)
    z = float(ground.at(centre_xy)[0]) + height * rng.uniform(0.2, 0.5)
    radii = (radius, radius * rng.uniform(0.6, 1.0), height)
    return [_cut_piece(ground, _rock_points(rng, (*centre_xy, z), radii))]


def _tor(rng, ground: Ground, centre_xy, radius: float):
    """A stack of 2-4 rocks, each smaller and off-centre on the one below."""
    pieces, xy, z = [], np.asarray(centre_xy, float), float(ground.at(centre_xy)[0]) - ROCK_EMBED
    for level in range(int(rng.integers(2, 5))):
        r = radius * 0.78 ** level
        h = r * rng.uniform(0.7, 1.3)
        centre = (*xy, z + h * 0.8)
        pieces.append(_cut_piece(ground, _rock_points(rng, centre, (r, r * rng.uniform(0.7, 1.0), h))))
        z += h * 1.45
        xy = xy + rng.uniform(-0.2, 0.2, 2) * r
    return pieces


def _outcrop(rng, ground: Ground, centre_xy, radius: float):
    """A cluster of 3-6 large rocks leaning together."""
    pieces = []
    for _ in range(int(rng.integers(3, 7))):
        offset = rng.uniform(-0.55, 0.55, 2) * radius
        r = radius * rng.uniform(0.35, 0.55)
        h = r * rng.uniform(1.0, 2.2)
        z = float(ground.at(centre_xy + offset)[0]) + h * rng.uniform(0.2, 0.6)
        pieces.append(_cut_piece(ground, _rock_points(rng, (*(centre_xy + offset), z), (r, r * rng.uniform(0.7, 1.0), h))))
    return pieces


def _cliff_line(rng, centre_xy, length: float) -> np.ndarray:
    """Points every ~6 m along a gently curved line through ``centre_xy``."""
    count = max(3, int(round(length / 6.0)))
    angle = rng.uniform(0, np.pi)
    bend = rng.uniform(-0.5, 0.5)
    s = np.linspace(-0.5, 0.5, count) * length
    heading = angle + bend * s / length
    direction = np.column_stack([np.cos(heading), np.sin(heading)])
    return np.asarray(centre_xy) + np.cumsum(np.vstack([[0, 0], np.diff(s)[:, None] * direction[1:]]), axis=0) \
        - 0.5 * length * np.array([np.cos(angle), np.sin(angle)])


def _cliff(rng, ground: Ground, line: np.ndarray, height: float):
    """An escarpment: one tapered slab of rock per segment of ``line``, tallest in the middle."""
    pieces = []
    for k, (a, b) in enumerate(zip(line[:-1], line[1:])):
        along = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        across = np.array([-along[1], along[0]])
        thickness = rng.uniform(7.0, 11.0)
        profile = 0.65 + 0.35 * np.sin(np.pi * (k + 0.5) / (len(line) - 1))
        top = height * profile * rng.uniform(0.85, 1.1)
        base = float(ground.at(np.vstack([a, b])).min()) - ROCK_EMBED - 0.5
        ends = [a - 0.6 * along, b + 0.6 * along]
        corners = []
        for end in ends:
            for side in (-1.0, 1.0):
                corners.append([*(end + side * 0.5 * thickness * across), base])
                inset = rng.uniform(0.3, 0.48) * thickness
                corners.append([*(end + side * (0.5 * thickness - inset) * across + rng.uniform(-0.5, 0.5, 2)),
                                base + top + rng.uniform(-1.0, 1.0)])
        corners = np.asarray(corners)
        rough = corners[rng.integers(0, len(corners), 6)] * 0.5 + corners.mean(axis=0) * 0.5 + rng.uniform(-0.8, 0.8, (6, 3))
        pieces.append(_cut_piece(ground, np.vstack([corners, rough])))
    return pieces


def _place(rng, half: float, radius: float, taken: list, extent: np.ndarray | None = None):
    """A centre for a feature of ``radius`` (or the points ``extent`` around it) inside the area,
    FEATURE_GAP clear of every feature in ``taken`` ([(points [K, 2], radius)]); None when none fits."""
    for _ in range(MAX_PLACEMENT_TRIES):
        centre = rng.uniform(-half + radius, half - radius, 2)
        points = centre[None] if extent is None else extent + centre
        if np.any(np.abs(points) > half - radius):
            continue
        if all(np.min(np.linalg.norm(points[:, None] - other[None], axis=2)) > radius + r + FEATURE_GAP
               for other, r in taken):
            taken.append((points, radius))
            return centre
    return None


def natural_terrain(name: str, seed: int, size: float, relief: float, cliffs_per_ha: float, formations_per_ha: float,
                    boulders_per_ha: float, cliff_height: tuple, description: str) -> SceneRecipe:
    """Rolling ground of peak-to-peak ``relief`` metres with cliffs, rock formations and boulders
    (counts per hectare of the area; each at least one when its density is positive)."""
    for label, value in (("relief", relief), ("cliffs_per_ha", cliffs_per_ha), ("formations_per_ha", formations_per_ha),
                         ("boulders_per_ha", boulders_per_ha)):
        if not (np.isfinite(value) and 0 <= value <= 100):
            raise L2SError(f"terrain {name}: {label} must be between 0 and 100, got {value}")
    rng = np.random.default_rng(seed)
    half = size / 2
    reach = half + TERRAIN_MARGIN
    xs = np.arange(-reach, reach + 1e-9, TERRAIN_CELL)
    ground = Ground(xs, xs.copy(), _ground_heights(rng, xs, xs, relief))
    area = size * size / HECTARE

    def count(density):
        return 0 if density == 0 else max(1, int(round(density * area)))

    parts, taken = [], []
    for k in range(count(cliffs_per_ha)):
        length = rng.uniform(0.3, 0.45) * size
        line = _cliff_line(rng, (0.0, 0.0), length)
        centre = _place(rng, half, 4.0, taken, line)
        if centre is not None:
            parts.append(_feature(f"cliff_{k:03d}", "cliff", _cliff(rng, ground, line + centre, rng.uniform(*cliff_height))))
    for k in range(count(formations_per_ha)):
        radius = rng.uniform(3.0, 6.0)
        centre = _place(rng, half, radius, taken)
        if centre is not None:
            shape = _tor if rng.random() < 0.5 else _outcrop
            parts.append(_feature(f"{shape.__name__[1:]}_{k:03d}", "rock", shape(rng, ground, centre, radius)))
    for k in range(count(boulders_per_ha)):
        radius = rng.uniform(0.6, 2.0)
        centre = _place(rng, half, radius, taken)
        if centre is not None:
            parts.append(_feature(f"boulder_{k:03d}", "boulder", _boulder(rng, ground, centre, radius)))
    parts = [p for p in parts if p is not None]
    if not parts:
        raise L2SError(f"terrain {name}: its parameters leave no admissible start (no cliff, rock formation or "
                       f"boulder fits a {size:g} m area, so no first view can see any surface)")
    return SceneRecipe(name, parts, np.array([-half, -half]), np.array([half, half]), 0.0, ground.part(), seed,
                       "Procedural (l2s_mj.scenes.terrain), deterministic from the seed.", PROCEDURAL_LICENCE,
                       description, {"generator": name, "size": size, "relief": relief, "cliffs_per_ha": cliffs_per_ha,
                                     "formations_per_ha": formations_per_ha, "boulders_per_ha": boulders_per_ha,
                                     "cliff_height": list(cliff_height)})


def terrain_small(seed: int = 6, size: float = 80.0, **parameters) -> SceneRecipe:
    values = dict(relief=4.0, cliffs_per_ha=1.0, formations_per_ha=5.0, boulders_per_ha=20.0, cliff_height=(8.0, 14.0))
    return natural_terrain("terrain_small", seed, size, **(values | parameters),
                           description="Natural terrain, 80 m: rolling ground (4 m relief) with a cliff, tors and "
                                       "rock outcrops and boulders; no streets, no buildings.")


def terrain_medium(seed: int = 7, size: float = 200.0, **parameters) -> SceneRecipe:
    values = dict(relief=10.0, cliffs_per_ha=0.75, formations_per_ha=4.0, boulders_per_ha=15.0, cliff_height=(10.0, 20.0))
    return natural_terrain("terrain_medium", seed, size, **(values | parameters),
                           description="Natural terrain, 200 m: hills (10 m relief) with escarpments up to 20 m, "
                                       "tors, rock outcrops and boulders; no streets, no buildings.")

