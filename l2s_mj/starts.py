"""Start poses of episodes: the paper's uniform sampling, informative starts and start manifests.

A start is *admissible* when it is collision-free (the rig's box and its 9 neighbours lie in
ground-truth free space, as the paper's sampler asks) and *informative*: the first noise-free
measurement from it, by the reference sensor ``CRITERION_CAMERA`` with the default ray
reduction and the map's 20 m range, observes at least ``MIN_FIRST_VIEW_SURFACE`` ground-truth
surface voxels (50, 8 m^2 at 0.4 m). ``eval/start_admissibility.py`` gives the data behind it:
from starts that see no surface the oracle stalls on plateaus (97 % of a 30-step episode, coverage
0 in 7 of 8 runs), from any start that sees some it does not, and starts seeing fewer than 50
voxels still end with clearly less coverage, while above 50 the first view matters little.

Policies (``START_POLICIES``):
- ``manifest`` (the default): pose ``start_index`` of the scene's committed manifest
  ``<scene>/starts.json``, which lists informative starts with their criterion, seed and the
  digest of the scene contents that decide admissibility. A scene without one gets one made on
  first use (as a catalogue scene is built on first use).
- ``informative``: the first ``start_index + 1`` informative starts of the episode's seed,
  drawn on the fly (datagen: every episode has its own seed).
- ``uniform``: the paper's sampling (uniform over the explorable bounds, collision-free only).

Informative starts are the collision-free uniform draws of the same seed that pass the
criterion, in draw order, so a manifest is reproducible from its seed.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from l2s_mj.errors import L2SError
from l2s_mj.geometry import YAW_STEP_DEG, YAW_STEPS, CameraSpec
from l2s_mj.io import atomic_write_text
from l2s_mj.mapping import (
    DEFAULT_RAY_BIN_DEG,
    DEFAULT_RAY_BIN_STATISTIC,
    Grid,
    SensorModel,
    SurfaceCounter,
    frame_rays,
    kernels,
)
from l2s_mj.planning import NEIGHBOUR_NAMES, PoseLattice, within_bounds
from l2s_mj.scenes import scene_model
from l2s_mj.scenes.folders import START_MANIFEST as MANIFEST_FILE
from l2s_mj.scenes.folders import folder_lock
from l2s_mj.sensor import Sensor

MANIFEST, INFORMATIVE, UNIFORM = "manifest", "informative", "uniform"
START_POLICIES = (MANIFEST, INFORMATIVE, UNIFORM)
DEFAULT_START_POLICY = MANIFEST
MANIFEST_VERSION = 1
MANIFEST_STARTS = 50
MAX_MANIFEST_STARTS = 10_000
MANIFEST_SEED = 0
MIN_FIRST_VIEW_SURFACE = 50
CRITERION_CAMERA = CameraSpec(320, 240, 90.0)
COLLISION_BOX_M = 1.0
MAX_SAMPLES = 200_000
DRAW_BATCH = 1024
CHECKED_MANIFESTS_KEPT = 8  # (manifest text, scene files) pairs a process remembers as checked
_CHECKED_MANIFESTS: OrderedDict = OrderedDict()
# A draw renders one first view per collision-free pose; after PROJECTION_DRAWS of them it stops when
# its rate of informative ones projects past MAX_FIRST_VIEWS renders (the catalogue needs at most ~500
# for 50 starts), instead of rendering for hours in a scene that has next to none.
MAX_FIRST_VIEWS = 2000
PROJECTION_DRAWS = 200


def check_start_policy(policy: str) -> str:
    if policy not in START_POLICIES:
        raise L2SError(f"start policy {policy!r}: unknown (choose from {', '.join(START_POLICIES)})")
    return policy


def _random_poses(rng, scene, count: int) -> np.ndarray:
    low, high = np.asarray(scene.bounds_min, float), np.asarray(scene.bounds_max, float)
    poses = np.zeros((count, 6))
    poses[:, :3] = rng.uniform(low, high, size=(count, 3))
    poses[:, 3] = rng.integers(0, YAW_STEPS, size=count) * float(YAW_STEP_DEG)
    return poses


class GroundTruthOccupancy:
    """Box queries against a scene's solid ground-truth occupancy (``Scene.occupied``)."""

    def __init__(self, scene):
        self.solid = np.ascontiguousarray(scene.occupied, dtype=bool).view(np.uint8)
        self.grid = Grid(tuple(scene.grid_origin), self.solid.shape, float(scene.voxel_size))

    def collides(self, positions, size: float = 1.0) -> np.ndarray:
        """bool [K]: a cube of edge ``size`` centred at each position overlaps an occupied voxel
        (or leaves the grid); the map's box test (``Grid.box_ranges``, ``boxes_collide``)."""
        lo, hi = self.grid.box_ranges(np.atleast_2d(np.asarray(positions, dtype=np.float64)), size)
        return kernels.boxes_collide(lo, hi, self.solid, 0)


def collision_free_draws(scene, seed: int, lattice: PoseLattice | None = None,
                         collision_box_m: float = COLLISION_BOX_M, max_samples: int = MAX_SAMPLES):
    """Yield, in draw order, the uniform lattice poses of ``seed`` whose 9 neighbours are free too."""
    lattice = lattice or PoseLattice()
    truth = GroundTruthOccupancy(scene)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5747]))
    drawn = 0
    while drawn < max_samples:
        poses = lattice.snap(_random_poses(rng, scene, DRAW_BATCH))
        drawn += len(poses)
        keys = lattice.keys(poses)
        everything = np.concatenate([keys[:, None, :], lattice.neighbours(keys)], axis=1)
        all_poses = lattice.poses(everything.reshape(-1, 4))
        ok = within_bounds(all_poses, scene.bounds_min, scene.bounds_max)
        ok &= ~truth.collides(all_poses[:, :3], collision_box_m)
        yield from poses[ok.reshape(len(poses), 1 + len(NEIGHBOUR_NAMES)).all(axis=1)]


def start_poses(scene, count: int, seed: int, lattice: PoseLattice | None = None,
                collision_box_m: float = COLLISION_BOX_M, max_samples: int = MAX_SAMPLES) -> np.ndarray:
    """The paper's starts: ``count`` uniform lattice poses in ground-truth free space whose 9
    neighbours are free too (they depend only on the scene, ``seed`` and ``count``'s prefix)."""
    found = []
    for pose in collision_free_draws(scene, seed, lattice, collision_box_m, max_samples):
        found.append(pose)
        if len(found) == count:
            return np.stack(found)
    raise L2SError(f"seed {seed}: found {len(found)} of {count} collision-free start poses in scene "
                   f"{scene.name!r} after {max_samples} samples")


class FirstView:
    """Counts the ground-truth surface voxels that one noise-free measurement observes."""

    def __init__(self, scene, camera: CameraSpec = CRITERION_CAMERA):
        reduce = partial(frame_rays, bin_deg=DEFAULT_RAY_BIN_DEG, statistic=DEFAULT_RAY_BIN_STATISTIC)
        self.sensor = Sensor(scene_model(scene), camera, reduce=reduce)
        self.counter = SurfaceCounter(Grid.from_scene(scene), scene.surface_flat)

    def surface_voxels(self, pose) -> int:
        return self.counter.count(self.sensor.truth_rays(pose))

    def close(self) -> None:
        self.sensor.close()


@dataclass
class Draw:
    """Informative starts of one seed and what the draw cost."""

    poses: np.ndarray
    first_view: np.ndarray
    collision_free: int
    uninformative: int


def check_min_surface(scene, min_surface: int) -> int:
    """``min_surface`` when one first view could observe that many surface voxels (at most one per
    ray of ``CRITERION_CAMERA``, and no more than the scene has); else an L2SError, before any draw."""
    rays = CRITERION_CAMERA.width * CRITERION_CAMERA.height
    most = min(len(scene.surface_voxels), rays)
    if int(min_surface) != min_surface or not 1 <= min_surface <= most:
        raise L2SError(f"start manifest of scene {scene.name!r}: a start's first view must observe {min_surface} "
                       f"surface voxels, but the scene has {len(scene.surface_voxels):,} (at {scene.voxel_size:g} m) "
                       f"and a view at most {rays:,} rays; make one with a --min-surface between 1 and {most} "
                       "(`l2s starts make`), or use --starts uniform")
    return int(min_surface)


def informative_starts(scene, count: int, seed: int, min_surface: int = MIN_FIRST_VIEW_SURFACE,
                       max_samples: int = MAX_SAMPLES, progress: bool = False) -> Draw:
    """The first ``count`` collision-free draws of ``seed`` whose first view sees >= ``min_surface``
    surface voxels; fewer than ``count``, or a rate that projects past ``MAX_FIRST_VIEWS`` renders,
    -> L2SError. ``progress``: a progress bar on stderr."""
    view = FirstView(scene)
    poses, seen, rejected, tried = [], [], 0, 0
    bar = tqdm(total=count, desc=f"start poses of {scene.name}", unit="start", disable=not progress, leave=False)
    try:
        for pose in collision_free_draws(scene, seed, max_samples=max_samples):
            tried += 1
            surface = view.surface_voxels(pose)
            if surface < min_surface:
                rejected += 1
            else:
                poses.append(pose)
                seen.append(surface)
                bar.update()
                if len(poses) == count:
                    return Draw(np.stack(poses), np.asarray(seen, dtype=np.int64), tried, rejected)
            bar.set_postfix(draws=tried)
            if tried >= PROJECTION_DRAWS and count * tried / max(len(poses), 0.5) > MAX_FIRST_VIEWS:
                break
    finally:
        bar.close()
        view.close()
    raise L2SError(f"scene {scene.name!r}: found {len(poses)} of {count} informative start poses (first view "
                   f">= {min_surface} surface voxels) among {tried} collision-free draws of seed {seed}; the scene "
                   f"has too little surface in view of its free space: lower --min-surface (`l2s starts make`), "
                   f"use --starts uniform, or crop the scene to where its surface is (`l2s scenes import --crop`)")


def scene_fingerprint(scene) -> str:
    """Short hash of a scene's grid and ground-truth surface (tells traces of another scene apart)."""
    digest = hashlib.sha256()
    digest.update(np.asarray(scene.grid_shape, dtype=np.int64).tobytes())
    digest.update(np.round(np.asarray(scene.grid_origin, dtype=np.float64), 6).tobytes())
    digest.update(np.float64(scene.voxel_size).tobytes())
    digest.update(np.ascontiguousarray(scene.surface_voxels, dtype=np.int32).tobytes())
    return digest.hexdigest()[:16]


def scene_contents_digest(scene) -> str:
    """Hash of what decides a start's admissibility: the fingerprint, the explorable bounds and the
    solid occupancy."""
    digest = hashlib.sha256(scene_fingerprint(scene).encode())
    digest.update(np.round(np.concatenate([scene.bounds_min, scene.bounds_max]).astype(np.float64), 6).tobytes())
    digest.update(np.packbits(np.asarray(scene.occupied, dtype=bool).reshape(-1)).tobytes())
    return digest.hexdigest()[:16]


def criterion(min_surface: int) -> dict:
    """The admissibility criterion as a manifest records it."""
    return {
        "collision_box_m": COLLISION_BOX_M,
        "neighbours_free": True,
        "min_first_view_surface_voxels": int(min_surface),
        "camera": {"width": CRITERION_CAMERA.width, "height": CRITERION_CAMERA.height,
                   "hfov_deg": CRITERION_CAMERA.hfov_deg},
        "ray_bin_deg": DEFAULT_RAY_BIN_DEG,
        "ray_bin_statistic": DEFAULT_RAY_BIN_STATISTIC,
        "max_range_m": SensorModel().max_range,
    }


@dataclass
class StartManifest:
    """Informative start poses of one scene version, shared by every method that runs on it."""

    scene: str
    scene_digest: str
    seed: int
    min_surface: int
    poses: np.ndarray
    first_view: np.ndarray
    collision_free: int
    uninformative: int

    def __len__(self) -> int:
        return len(self.poses)

    def pose(self, index: int) -> np.ndarray:
        if not 0 <= index < len(self.poses):
            raise L2SError(f"start manifest of scene {self.scene!r}: start index {index} is past its end "
                           f"({len(self.poses)} starts; make a longer one with `l2s starts make --count`)")
        return self.poses[index].copy()

    def to_json(self) -> str:
        return json.dumps({
            "version": MANIFEST_VERSION, "scene": self.scene, "scene_digest": self.scene_digest,
            "seed": self.seed, "count": len(self.poses), "criterion": criterion(self.min_surface),
            "draws": {"collision_free": self.collision_free, "uninformative": self.uninformative},
            "poses": self.poses.tolist(), "first_view_surface_voxels": self.first_view.tolist(),
        }, indent=1)

    @classmethod
    def from_json(cls, text: str, source: str) -> "StartManifest":
        try:
            data = json.loads(text)
            if data["version"] != MANIFEST_VERSION:
                raise ValueError(f"version {data['version']}, expected {MANIFEST_VERSION}")
            manifest = cls(
                scene=str(data["scene"]), scene_digest=str(data["scene_digest"]), seed=int(data["seed"]),
                min_surface=int(data["criterion"]["min_first_view_surface_voxels"]),
                poses=np.asarray(data["poses"], dtype=np.float64),
                first_view=np.asarray(data["first_view_surface_voxels"], dtype=np.int64),
                collision_free=int(data["draws"]["collision_free"]),
                uninformative=int(data["draws"]["uninformative"]))
        except (ValueError, KeyError, TypeError, AttributeError) as error:
            raise L2SError(f"start manifest {source}: corrupt ({type(error).__name__}: {error})") from None
        if (manifest.poses.ndim != 2 or manifest.poses.shape[1] != 6 or len(manifest.poses) == 0
                or manifest.first_view.shape != (len(manifest.poses),) or not np.all(np.isfinite(manifest.poses))):
            raise L2SError(f"start manifest {source}: corrupt (poses must be a non-empty finite [N, 6] list "
                           "with one first-view count each)")
        return manifest

    def check_scene(self, scene, source: str) -> None:
        """The manifest was made on this version of ``scene`` (else L2SError naming both digests), and
        each start lies in the scene's bounds with the rig's collision box in free space (else
        L2SError naming the first start that does not)."""
        digest = scene_contents_digest(scene)
        remake = f"remake it with `l2s starts make --scene {scene.dir} --force`"
        if digest != self.scene_digest:
            raise L2SError(f"start manifest {source}: made for another version of scene {self.scene!r} "
                           f"(digest {self.scene_digest}, the scene now {digest}); {remake}")
        inside = within_bounds(self.poses, scene.bounds_min, scene.bounds_max)
        bad = ~inside | GroundTruthOccupancy(scene).collides(self.poses[:, :3], COLLISION_BOX_M)
        if bad.any():
            index = int(np.argmax(bad))
            where = "outside the scene's bounds" if not inside[index] else "in collision with the scene (inside a solid)"
            raise L2SError(f"start manifest {source}: start {index} at ({', '.join(f'{v:.1f}' for v in self.poses[index, :3])}) "
                           f"is {where}; {int(bad.sum())} of {len(self.poses)} starts are; {remake}")


def make_manifest(scene, count: int = MANIFEST_STARTS, seed: int = MANIFEST_SEED,
                  min_surface: int = MIN_FIRST_VIEW_SURFACE, progress: bool = False) -> StartManifest:
    if int(count) != count or not 1 <= count <= MAX_MANIFEST_STARTS:
        raise L2SError(f"start manifest: count must be an integer between 1 and {MAX_MANIFEST_STARTS}, got {count}")
    if int(seed) != seed or seed < 0:
        raise L2SError(f"start manifest: seed must be a non-negative integer, got {seed}")
    check_min_surface(scene, min_surface)
    draw = informative_starts(scene, int(count), int(seed), int(min_surface), progress=progress)
    return StartManifest(scene.name, scene_contents_digest(scene), int(seed), int(min_surface), draw.poses,
                         draw.first_view, draw.collision_free, draw.uninformative)


def manifest_path(scene) -> Path:
    return Path(scene.dir) / MANIFEST_FILE


def _manifest_text(path: Path) -> str:
    try:
        return path.read_text()
    except OSError as error:
        raise L2SError(f"start manifest {path}: cannot read ({error.strerror})") from None


def read_manifest(path) -> StartManifest:
    path = Path(path)
    return StartManifest.from_json(_manifest_text(path), str(path))


def scene_manifest(scene) -> StartManifest:
    """The scene's start manifest, checked against the scene; made and saved on first use (under the
    scene folder's lock, so no build replaces the folder meanwhile).

    The check hashes the scene's voxels (``scene_contents_digest``); a process keeps the pairs
    (manifest text, ``scene.files_stamp``) it has checked, so the next episode on the same scene
    files and the same manifest content skips it, and a changed manifest or rebuilt scene is
    checked again.
    """
    path = manifest_path(scene)
    if not path.exists():
        try:
            with folder_lock(Path(scene.dir), wait=True):
                if not path.exists():
                    atomic_write_text(path, make_manifest(scene, progress=True).to_json())
        except OSError as error:
            raise L2SError(f"scene {scene.name!r}: has no start manifest and cannot save one in {path.parent} "
                           f"({error.strerror}); make one with `l2s starts make --scene {scene.name}`") from None
    text = _manifest_text(path)
    manifest = StartManifest.from_json(text, str(path))
    key = (text, scene.files_stamp)
    if not scene.files_stamp or key not in _CHECKED_MANIFESTS:
        manifest.check_scene(scene, str(path))
        if scene.files_stamp:
            _CHECKED_MANIFESTS[key] = True
            while len(_CHECKED_MANIFESTS) > CHECKED_MANIFESTS_KEPT:
                _CHECKED_MANIFESTS.popitem(last=False)
    return manifest


def start_pose(scene, policy: str, index: int, seed: int, collision_box_m: float = COLLISION_BOX_M) -> np.ndarray:
    """The start pose ``index`` of ``scene`` under ``policy`` (seed: the episode's; the collision
    box applies to the uniform policy, the others use the criterion's)."""
    check_start_policy(policy)
    if policy == MANIFEST:
        return scene_manifest(scene).pose(index)
    if policy == INFORMATIVE:
        return informative_starts(scene, index + 1, seed).poses[index]
    return start_poses(scene, index + 1, seed, collision_box_m=collision_box_m)[index]
