"""``World``: a scene, its sensor (with the noise kind), the map and the rig collision check."""

from __future__ import annotations

import time
from collections import OrderedDict
from functools import partial

import mujoco
import numpy as np

from l2s_mj.episode.config import EpisodeConfig
from l2s_mj.episode.dynamics import Dynamics, wrongly_occupied
from l2s_mj.errors import L2SError
from l2s_mj.mapping import Grid, ObsSurfTracker, VoxelMap, frame_rays
from l2s_mj.planning import sample_path
from l2s_mj.scenes import load_scene, scene_model
from l2s_mj.scenes.rig import HULL_GROUP, RIG_GEOM, RIG_JOINT, place_rig
from l2s_mj.sensor import Sensor
from l2s_mj.sensor.measurement import as_pose
from l2s_mj.sensor.noises import NOISE_FREE
from l2s_mj.starts import GroundTruthOccupancy

GROUND_TRUTH_CACHE = 1024
GROUND_TRUTH_FRAMES = 16  # noise-free frames kept for a measurement at a pose just rendered as a candidate


class RigCollision:
    """MuJoCo contact test of the rig's box against the scene's collision hulls (geom group 3)."""

    def __init__(self, model):
        self._mujoco = mujoco
        self.model = model
        self.data = mujoco.MjData(model)
        box = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, RIG_GEOM)
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, RIG_JOINT)
        if box < 0 or joint < 0:
            raise L2SError(f"scene model: no {RIG_GEOM!r} geom or {RIG_JOINT!r} joint")
        self.box = box
        self.qpos_address = int(model.jnt_qposadr[joint])
        self.hulls = np.asarray(model.geom_group) == HULL_GROUP

    def place(self, data, pose) -> None:
        """Set the rig's free joint to ``pose`` (the rig body frame is the RDF camera frame)."""
        place_rig(data.qpos, self.qpos_address, as_pose(pose))

    def contacts(self, pose) -> int:
        """Number of penetrating contacts between the rig box and a hull at ``pose``."""
        self.place(self.data, pose)
        self._mujoco.mj_forward(self.model, self.data)
        count = 0
        for contact in self.data.contact[:self.data.ncon]:
            pair = (int(contact.geom1), int(contact.geom2))
            if self.box in pair and contact.dist < 0:
                other = pair[1] if pair[0] == self.box else pair[0]
                count += bool(self.hulls[other])
        return count


class World:
    """A scene, its sensor (with the noise kind), the map and the rig collision check.

    ``map`` exists after ``reset_map(start_pose)``.
    """

    def __init__(self, config: EpisodeConfig, model=None):
        self.config = config
        self.scene = load_scene(config.scene)
        self.dynamics = Dynamics.of(self.scene, config.actors, model)
        model = self.dynamics.model if self.dynamics is not None else model
        self.model = model if model is not None else scene_model(self.scene)
        reduce = partial(frame_rays, bin_deg=config.ray_bin_deg, statistic=config.ray_bin_statistic)
        self.sensor = Sensor(self.model, config.camera, config.render_backend, config.noise, reduce)
        self.stereo_pair = None
        self.rig = RigCollision(self.model)
        if self.dynamics is not None:
            self.dynamics.bind(self.sensor.camera.data, self.rig.data)
        self.grid = Grid.from_scene(self.scene)
        self.surface_flat = self.scene.surface_flat
        self.map = None
        self._obs_surf = None
        self._ground_truth_cache: OrderedDict[bytes, object] = OrderedDict()
        self._ground_truth_frames: OrderedDict[bytes, object] = OrderedDict()
        self._truth = None  # the scene's ground-truth occupancy, for swept paths

    def set_step(self, step: int) -> None:
        """Scene time of exploration step ``step`` for the next measurement and collision test."""
        if self.dynamics is not None:
            self.dynamics.set_step(step)
            self._ground_truth_cache.clear()
            self._ground_truth_frames.clear()

    def reset_map(self, start_pose) -> None:
        self.map = VoxelMap(self.grid)
        self.map.clear_box(np.asarray(start_pose[:3], float), self.config.clear_box_m)

    def measure(self, pose, step: int):
        """Measure at ``pose`` (noise seeded by episode seed, start index and ``step``) and reduce
        the frame to rays; returns (frame, rays, seconds). A noise-free, unmasked measurement's rays
        are the ground-truth rays of the pose (reduced once, when the oracle scored it)."""
        start = time.perf_counter()
        if self.sensor.noise == NOISE_FREE:
            frame = self._noise_free_frame(as_pose(pose))
        else:
            frame = self.sensor.frame(pose, [self.config.seed, self.config.start_index, step])
        self.stereo_pair = frame.stereo_pair
        masked = self.config.mask_dynamic and self.dynamics is not None
        if masked:
            frame = self.dynamics.mask(frame, self.sensor.camera, pose)
        if self.sensor.noise == NOISE_FREE and not masked:
            rays = self.ground_truth_rays(pose)
        else:
            rays = self.sensor.reduce(frame)
        return frame, rays, time.perf_counter() - start

    def ground_truth_rays(self, pose):
        """Noise-free rays measured at ``pose`` (a Pose or [6]; the oracle's and datagen's ray source).

        Between actor moves (``set_step``) a pose's rays never change: the last ``GROUND_TRUTH_CACHE`` poses'
        rays are kept, and the oracle's repeated (lazy) evaluations render each pose once.
        """
        pose = as_pose(pose)
        return _kept(self._ground_truth_cache, pose, GROUND_TRUTH_CACHE,
                     lambda: self.sensor.reduce(self._noise_free_frame(pose)))

    def _noise_free_frame(self, pose):
        """The noise-free depth frame at ``pose``; the latest ``GROUND_TRUTH_FRAMES`` renders are
        reused (between actor moves the scene is static), so a noise-free measurement at a candidate
        the oracle just rendered renders nothing."""
        return _kept(self._ground_truth_frames, pose, GROUND_TRUTH_FRAMES, lambda: self.sensor.truth(pose))

    def integrate(self, rays) -> float:
        start = time.perf_counter()
        self._tracker().integrate(rays)
        return time.perf_counter() - start

    def obs_surf(self) -> float:
        return self._tracker().value()

    def _tracker(self) -> ObsSurfTracker:
        """The map's ObsSurf, followed through ``integrate`` (a new one for a new map)."""
        if self._obs_surf is None or self._obs_surf.map is not self.map:
            self._obs_surf = ObsSurfTracker(self.map, self.surface_flat)
        return self._obs_surf

    def wrongly_occupied(self) -> dict:
        return wrongly_occupied(self.scene, self.map)

    def path_collides(self, points, yaw_deg: float) -> bool:
        """Whether the rig, moved along the polyline ``points`` [P, 3] at heading ``yaw_deg`` (sampled
        every half voxel), touches the scene: the MuJoCo contact test of the rig box against the
        collision hulls (as for poses), run where the box touches a ground-truth occupied voxel."""
        if self._truth is None:
            self._truth = GroundTruthOccupancy(self.scene)
        samples = sample_path(points, 0.5 * self.grid.resolution)
        near = samples[self._truth.collides(samples, self.config.collision_box_m)]
        return any(self.rig.contacts(np.array([*position, yaw_deg, 0.0, 0.0])) > 0 for position in near)

    def map_collides(self, positions) -> np.ndarray:
        return self.map.collides(np.asarray(positions, float), size=self.config.collision_box_m)

    def close(self) -> None:
        self.sensor.close()


def _kept(cache: OrderedDict, pose, size: int, make):
    """``cache[pose]``, made by ``make()`` when missing; the ``size`` most recently used are kept."""
    key = pose.as_array().tobytes()
    value = cache.get(key)
    if value is None:
        value = make()
        cache[key] = value
        if len(cache) > size:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return value
