"""Moving actors: pedestrians and vehicles walking and driving along a city's street network.

The street network is the scene's free ground: the columns of the ground-truth occupancy with
nothing solid from the ground up to ``STREET_HEADROOM_M``, inside the explorable area, on a
``STREET_CELL_M`` grid; a pedestrian needs ``PEDESTRIAN_CLEARANCE_M`` to the nearest solid
column, a vehicle ``VEHICLE_CLEARANCE_M`` (so vehicles keep to streets, pedestrians also cross
plazas), each kind within the largest connected part of its network. Flat-ground (plane) scenes
only; terrain has no streets.

An actor goes back and forth along its path (a polyline on its network) at constant speed,
starting at a seeded offset: position at scene time t is fixed by (path, speed, offset), so the
same settings and seed give the same trajectories. Without explicit paths, each actor's path is
the shortest route on its network between two seeded cells at least ``MIN_ROUTE_M`` apart.

Actors enter the MuJoCo model as mocap bodies (``with_actors``): a visual geom in group 1 (so the
depth camera, the stereo pair and the segmentation render see it) and a collision twin in the
hull group 3 (so the rig's collision test hits it where it is). They are never part of the
ground-truth surface or occupancy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from l2s_mj.errors import L2SError, check_float, check_int
from l2s_mj.scenes.rig import HULL_GROUP, VISUAL_GROUP

PEDESTRIAN_SPEED_MPS = (1.0, 1.8)
VEHICLE_SPEED_MPS = (5.0, 12.0)
PEDESTRIAN_RADIUS_M = 0.3
PEDESTRIAN_HEIGHT_M = 1.8
VEHICLE_SIZE_M = (4.5, 1.8, 1.5)
PEDESTRIAN_CLEARANCE_M = 0.6
VEHICLE_CLEARANCE_M = 2.5
STREET_HEADROOM_M = 2.4
STREET_CELL_M = 1.0
MIN_ROUTE_M = 20.0
MAX_ACTORS = 64  # per kind
MAX_STEP_SECONDS = 60.0
PATH_CHECK_SPACING_M = 0.25
ACTOR_PREFIX = "actor_"
KINDS = ("pedestrian", "vehicle")
ACTOR_COLOURS = {"pedestrian": (0.85, 0.3, 0.25, 1.0), "vehicle": (0.2, 0.35, 0.8, 1.0)}


@dataclass(frozen=True)
class ActorSettings:
    """How many actors of each kind, their speed ranges, the scene time of one exploration step
    and the seed of their routes; ``paths`` ({"kind", "speed", "waypoints"}) adds actors on given
    routes. Checked on construction (one L2SError line naming the value)."""

    pedestrians: int = 0
    vehicles: int = 0
    step_seconds: float = 1.0
    pedestrian_speed: tuple = PEDESTRIAN_SPEED_MPS
    vehicle_speed: tuple = VEHICLE_SPEED_MPS
    seed: int = 0
    paths: tuple = field(default=())

    def __post_init__(self):
        check_int(self.pedestrians, "actors: pedestrians", 0, MAX_ACTORS)
        check_int(self.vehicles, "actors: vehicles", 0, MAX_ACTORS)
        check_int(self.seed, "actors: seed", 0, 2**32 - 1)
        object.__setattr__(self, "step_seconds", check_float(self.step_seconds, "actors: step_seconds", 0.0, MAX_STEP_SECONDS, open_low=True))
        for kind, allowed in (("pedestrian", PEDESTRIAN_SPEED_MPS), ("vehicle", VEHICLE_SPEED_MPS)):
            object.__setattr__(self, f"{kind}_speed", _speed_range(getattr(self, f"{kind}_speed"), kind, allowed))
        if not isinstance(self.paths, (list, tuple)):
            raise L2SError(f"actors: paths must be a list of {{kind, speed, waypoints}} tables, got {self.paths!r}"[:200])
        object.__setattr__(self, "paths", tuple(_check_path(k, p) for k, p in enumerate(self.paths)))
        if len(self.paths) > 2 * MAX_ACTORS:
            raise L2SError(f"actors: at most {2 * MAX_ACTORS} paths, got {len(self.paths)}")

    @classmethod
    def from_value(cls, value) -> "ActorSettings | None":
        """Settings from an EpisodeConfig value (None, a dict or ActorSettings); None: no actors."""
        if value is None or isinstance(value, ActorSettings):
            return value
        if not isinstance(value, dict):
            raise L2SError(f"actors: must be a table of settings, got {type(value).__name__}")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(value) - known)
        if unknown:
            raise L2SError(f"actors: unknown setting {unknown[0]!r} (known: {', '.join(sorted(known))})")
        return cls(**value)

    @property
    def count(self) -> int:
        return self.pedestrians + self.vehicles + len(self.paths)

    def to_dict(self) -> dict:
        return {"pedestrians": self.pedestrians, "vehicles": self.vehicles, "step_seconds": self.step_seconds,
                "pedestrian_speed": list(self.pedestrian_speed), "vehicle_speed": list(self.vehicle_speed),
                "seed": self.seed, "paths": [dict(p, waypoints=[list(w) for w in p["waypoints"]]) for p in self.paths]}


def _speed_range(value, kind: str, allowed: tuple) -> tuple:
    what = f"actors: {kind}_speed"
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise L2SError(f"{what} must be [low, high] in m/s, got {value!r}"[:200])
    low, high = (check_float(v, what) for v in value)
    if not allowed[0] <= low <= high <= allowed[1]:
        raise L2SError(f"{what} must lie within {allowed[0]:g}-{allowed[1]:g} m/s with low <= high, got [{low:g}, {high:g}]")
    return (low, high)


def _check_path(index: int, path) -> dict:
    what = f"actors: path {index}"
    if not isinstance(path, dict) or set(path) != {"kind", "speed", "waypoints"}:
        raise L2SError(f"{what} must be a table with kind, speed and waypoints, got {path!r}"[:200])
    if path["kind"] not in KINDS:
        raise L2SError(f"{what}: kind must be one of {', '.join(KINDS)}, got {path['kind']!r}")
    allowed = PEDESTRIAN_SPEED_MPS if path["kind"] == "pedestrian" else VEHICLE_SPEED_MPS
    speed = check_float(path["speed"], f"{what}: speed", allowed[0], allowed[1])
    try:
        waypoints = np.asarray(path["waypoints"], dtype=np.float64)
    except (TypeError, ValueError):
        raise L2SError(f"{what}: waypoints must be a list of [x, y] points") from None
    if waypoints.ndim != 2 or waypoints.shape[1] != 2 or len(waypoints) < 2 or not np.isfinite(waypoints).all():
        raise L2SError(f"{what}: waypoints must be at least two finite [x, y] points")
    if np.any(np.linalg.norm(np.diff(waypoints, axis=0), axis=1) == 0):
        raise L2SError(f"{what}: two consecutive waypoints are equal")
    return {"kind": path["kind"], "speed": speed, "waypoints": tuple(map(tuple, waypoints.tolist()))}


class StreetNetwork:
    """The free ground of a flat-ground scene on a ``STREET_CELL_M`` grid, with its clearance."""

    def __init__(self, scene):
        if scene.meta.get("ground") != "plane":
            raise L2SError(f"scene {scene.name!r}: has no street network for actors (its ground is terrain; "
                           "actors need a city on flat ground)")
        r = scene.voxel_size
        ground_z = float(scene.meta["ground_z"])
        layer = int(math.floor((ground_z + 1e-6 - scene.grid_origin[2]) / r))
        top = layer + 1 + int(math.ceil(STREET_HEADROOM_M / r))
        blocked_voxels = scene.occupied[:, :, layer + 1:top].any(axis=2)
        self.ground_z = ground_z
        self.origin = np.asarray(scene.bounds_min[:2], float)
        extent = np.asarray(scene.bounds_max[:2], float) - self.origin
        self.shape = np.maximum(np.floor(extent / STREET_CELL_M).astype(int), 1)
        centres = self.cell_centres(np.indices(self.shape).reshape(2, -1).T)
        voxel = np.floor((centres - scene.grid_origin[:2]) / r).astype(int)
        voxel = np.clip(voxel, 0, np.asarray(blocked_voxels.shape) - 1)
        free_voxels = ~blocked_voxels
        # clearance (m) from each voxel column to the nearest solid column or the grid's edge
        padded = np.pad(free_voxels, 1, constant_values=False)
        clearance = ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * r - r / 2
        self.clearance = clearance[voxel[:, 0], voxel[:, 1]].reshape(tuple(self.shape))
        self._clearance_voxels, self._voxel_origin, self._voxel_size = clearance, scene.grid_origin[:2].copy(), r
        self._components = {}

    def cell_centres(self, cells: np.ndarray) -> np.ndarray:
        return self.origin + (np.asarray(cells, float) + 0.5) * STREET_CELL_M

    def clearance_at(self, points: np.ndarray) -> np.ndarray:
        """Clearance (m) at world (x, y) points (voxel resolution); -1 outside the explorable area."""
        points = np.atleast_2d(points)
        voxel = np.floor((points - self._voxel_origin) / self._voxel_size).astype(int)
        inside = np.all((voxel >= 0) & (voxel < np.asarray(self._clearance_voxels.shape)), axis=1)
        inside &= np.all((points >= self.origin) & (points <= self.origin + self.shape * STREET_CELL_M), axis=1)
        values = np.full(len(points), -1.0)
        values[inside] = self._clearance_voxels[voxel[inside, 0], voxel[inside, 1]]
        return values

    @staticmethod
    def needed_clearance(kind: str) -> float:
        return PEDESTRIAN_CLEARANCE_M if kind == "pedestrian" else VEHICLE_CLEARANCE_M

    def component(self, kind: str):
        """(cells [N, 2] of the largest connected part of the kind's network, its graph)."""
        if kind not in self._components:
            self._components[kind] = self._largest_component(self.clearance >= self.needed_clearance(kind), kind)
        return self._components[kind]

    def _largest_component(self, mask: np.ndarray, kind: str):
        cells = np.argwhere(mask)
        if len(cells) < 2:
            raise L2SError(f"actors: the scene has no street wide enough for a {kind} "
                           f"(needs {self.needed_clearance(kind):g} m clearance)")
        index = -np.ones(mask.shape, dtype=np.int64)
        index[tuple(cells.T)] = np.arange(len(cells))
        rows, cols, weights = [], [], []
        n0, n1 = mask.shape
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            i0, i1, j0, j1 = max(0, -di), n0 - max(0, di), max(0, -dj), n1 - max(0, dj)
            a, b = index[i0:i1, j0:j1], index[i0 + di:i1 + di, j0 + dj:j1 + dj]
            pair = (a >= 0) & (b >= 0)
            # longer paths through narrow parts: vehicles keep to the middle of streets
            centre = 1.0 / np.minimum(self.clearance[tuple(cells[a[pair]].T)], self.clearance[tuple(cells[b[pair]].T)])
            rows.append(a[pair]), cols.append(b[pair])
            weights.append(math.hypot(di, dj) * STREET_CELL_M * (1.0 + centre))
        graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(len(cells), len(cells))).tocsr()
        count, labels = connected_components(graph, directed=False)
        largest = np.argmax(np.bincount(labels))
        keep = np.flatnonzero(labels == largest)
        if len(keep) < 2:
            raise L2SError(f"actors: the scene has no connected street for a {kind}")
        return cells[keep], graph[keep][:, keep]

    def route(self, kind: str, rng: np.random.Generator) -> np.ndarray:
        """A seeded shortest route [K, 2] (world x, y) between two cells of the kind's network."""
        cells, graph = self.component(kind)
        centres = self.cell_centres(cells)
        start = int(rng.integers(len(cells)))
        distances, predecessors = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
        far = np.flatnonzero(np.isfinite(distances) & (np.linalg.norm(centres - centres[start], axis=1) >= MIN_ROUTE_M))
        if not len(far):
            far = np.flatnonzero(np.isfinite(distances) & (distances > 0))
        end = int(far[rng.integers(len(far))])
        nodes = [end]
        while nodes[-1] != start:
            nodes.append(int(predecessors[nodes[-1]]))
        return centres[nodes[::-1]]

    def check_path(self, index: int, kind: str, waypoints: np.ndarray) -> None:
        """Every point of the polyline has the kind's clearance, else one L2SError naming the point."""
        for a, b in zip(waypoints[:-1], waypoints[1:]):
            count = max(2, int(math.ceil(np.linalg.norm(b - a) / PATH_CHECK_SPACING_M)) + 1)
            points = a + np.linspace(0.0, 1.0, count)[:, None] * (b - a)
            bad = np.flatnonzero(self.clearance_at(points) < self.needed_clearance(kind))
            if len(bad):
                x, y = points[bad[0]]
                raise L2SError(f"actors: path {index} ({kind}) leaves the street network at ({x:.1f}, {y:.1f}) "
                               f"(needs {self.needed_clearance(kind):g} m clearance from buildings, inside the area)")


@dataclass
class Actor:
    """One actor on its polyline: back and forth at ``speed`` from arc length ``offset`` at t = 0."""

    kind: str
    path: np.ndarray
    speed: float
    offset: float

    def __post_init__(self):
        self._lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.path, axis=0), axis=1))])

    @property
    def length(self) -> float:
        return float(self._lengths[-1])

    def state(self, time_s: float) -> tuple[np.ndarray, float]:
        """(x, y) and heading (rad, the direction of travel) at scene time ``time_s``."""
        s = (self.offset + self.speed * time_s) % (2.0 * self.length)
        forward = s <= self.length
        s = s if forward else 2.0 * self.length - s
        k = int(np.clip(np.searchsorted(self._lengths, s, side="right") - 1, 0, len(self.path) - 2))
        a, b = self.path[k], self.path[k + 1]
        fraction = (s - self._lengths[k]) / max(self._lengths[k + 1] - self._lengths[k], 1e-12)
        direction = (b - a) if forward else (a - b)
        return a + fraction * (b - a), math.atan2(direction[1], direction[0])


class ActorSet:
    """Every actor of a scene under ``ActorSettings``: poses at a scene time (or an exploration step)."""

    def __init__(self, scene, settings: ActorSettings):
        self.settings = settings
        network = StreetNetwork(scene)
        self.ground_z = network.ground_z
        self.actors: list[Actor] = []
        for kind, count, speeds in (("pedestrian", settings.pedestrians, settings.pedestrian_speed),
                                    ("vehicle", settings.vehicles, settings.vehicle_speed)):
            for k in range(count):
                rng = np.random.default_rng([settings.seed, KINDS.index(kind), k])
                path = network.route(kind, rng)
                actor = Actor(kind, path, float(rng.uniform(*speeds)), 0.0)
                actor.offset = float(rng.uniform(0.0, 2.0 * actor.length))
                self.actors.append(actor)
        for index, spec in enumerate(settings.paths):
            waypoints = np.asarray(spec["waypoints"], float)
            network.check_path(index, spec["kind"], waypoints)
            self.actors.append(Actor(spec["kind"], waypoints, spec["speed"], 0.0))

    def __len__(self) -> int:
        return len(self.actors)

    def time_of_step(self, step: int) -> float:
        return step * self.settings.step_seconds

    def poses(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Body positions [N, 3] (centres) and quaternions [N, 4] (w, x, y, z; yaw only) at ``time_s``."""
        positions, quats = np.zeros((len(self), 3)), np.zeros((len(self), 4))
        for k, actor in enumerate(self.actors):
            xy, heading = actor.state(time_s)
            half_height = PEDESTRIAN_HEIGHT_M / 2 if actor.kind == "pedestrian" else VEHICLE_SIZE_M[2] / 2
            positions[k] = (*xy, self.ground_z + half_height)
            quats[k] = (math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2))
        return positions, quats

    def half_sizes(self) -> np.ndarray:
        """Half extents [N, 3] of each actor's bounding box in its own frame."""
        pedestrian = (PEDESTRIAN_RADIUS_M, PEDESTRIAN_RADIUS_M, PEDESTRIAN_HEIGHT_M / 2)
        return np.array([pedestrian if a.kind == "pedestrian" else np.asarray(VEHICLE_SIZE_M) / 2 for a in self.actors])


def with_actors(xml_path, actors: ActorSet):
    """The scene's MuJoCo model with one mocap body per actor (names ``actor_NNN``): a visual geom
    (group 1) and a collision twin (hull group 3, contype 1, conaffinity 2)."""
    spec = mujoco.MjSpec.from_file(str(xml_path))
    positions, quats = actors.poses(0.0)
    for k, actor in enumerate(actors.actors):
        body = spec.worldbody.add_body(name=f"{ACTOR_PREFIX}{k:03d}", mocap=True, pos=positions[k], quat=quats[k])
        if actor.kind == "pedestrian":
            shape = dict(type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                         size=[PEDESTRIAN_RADIUS_M, PEDESTRIAN_HEIGHT_M / 2 - PEDESTRIAN_RADIUS_M, 0.0])
        else:
            shape = dict(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(np.asarray(VEHICLE_SIZE_M) / 2))
        body.add_geom(name=f"{ACTOR_PREFIX}{k:03d}", group=VISUAL_GROUP, contype=0, conaffinity=0,
                      rgba=list(ACTOR_COLOURS[actor.kind]), **shape)
        body.add_geom(name=f"{ACTOR_PREFIX}{k:03d}_hull", group=HULL_GROUP, contype=1, conaffinity=2,
                      rgba=[0.4, 0.5, 0.9, 0.3], **shape)
    return spec.compile()


def actor_bodies(model, count: int) -> np.ndarray:
    """Body ids of ``actor_000`` .. in actor order."""
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{ACTOR_PREFIX}{k:03d}") for k in range(count)],
                    dtype=np.int64)


def actor_geom_ids(model, count: int) -> np.ndarray:
    """Ids of every actor geom (visual and collision): the geoms of the actors' bodies."""
    return np.flatnonzero(np.isin(model.geom_bodyid, actor_bodies(model, count))).astype(np.int64)


def actor_mocap_ids(model, count: int) -> np.ndarray:
    """Mocap indices of bodies ``actor_000`` .. in actor order."""
    return np.asarray(model.body_mocapid[actor_bodies(model, count)], dtype=np.int64)
