"""``World``: a scene, its depth camera (with the noise level), the map and the rig collision check."""

from __future__ import annotations

import time
from collections import OrderedDict

import numpy as np

from l2s_mj.episode.config import EpisodeConfig
from l2s_mj.errors import L2SError
from l2s_mj.geometry import Pose

RIG_GEOM = "rig_box"
RIG_JOINT = "rig_joint"
HULL_GROUP = 3
GROUND_TRUTH_CACHE = 1024
GROUND_TRUTH_FRAMES = 16  # noise-free frames kept for a measurement at a pose just rendered as a candidate


class RigCollision:
    """MuJoCo contact test of the rig's box against the scene's collision hulls (geom group 3)."""

    def __init__(self, model):
        import mujoco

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
        pose = Pose.from_array(pose)
        quat = np.zeros(4)
        self._mujoco.mju_mat2Quat(quat, pose.rotation().reshape(-1))
        data.qpos[self.qpos_address:self.qpos_address + 3] = pose.position
        data.qpos[self.qpos_address + 3:self.qpos_address + 7] = quat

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
    """A scene, its depth camera (with the noise level), the map and the rig collision check.

    ``map`` exists after ``reset_map(start_pose)``.
    """

    def __init__(self, config: EpisodeConfig, model=None):
        import mujoco

        from l2s_mj.mapping import Grid
        from l2s_mj.scenes import load_scene
        from l2s_mj.sensor import DepthCamera, StereoDepth

        self.config = config
        self.scene = load_scene(config.scene)
        self.model = model if model is not None else mujoco.MjModel.from_xml_path(str(self.scene.xml_path))
        backend = "render" if config.noise == "stereo" else config.render_backend
        self.camera = DepthCamera(self.model, config.camera, backend=backend)
        self.stereo = StereoDepth(self.camera) if config.noise == "stereo" else None
        self.stereo_pair = None
        self.rig = RigCollision(self.model)
        self.grid = Grid.from_scene(self.scene)
        self.surface_flat = self.scene.surface_flat
        self.map = None
        self._ground_truth_cache: OrderedDict[bytes, object] = OrderedDict()
        self._ground_truth_frames: OrderedDict[bytes, object] = OrderedDict()
        self._truth_states = None

    def reset_map(self, start_pose) -> None:
        from l2s_mj.mapping import VoxelMap

        self.map = VoxelMap(self.grid)
        self.map.clear_box(np.asarray(start_pose[:3], float), self.config.clear_box_m)

    def measure(self, pose, step: int, noise: str | None = None):
        """Render depth at ``pose`` (with noise), reduce it to rays; returns (frame, rays, seconds)."""
        from l2s_mj.sensor import apply_noise

        noise = self.config.noise if noise is None else noise
        start = time.perf_counter()
        self.stereo_pair = None
        if noise == "stereo":
            self.stereo_pair = self.camera.render_stereo(Pose.from_array(pose))
            frame = self.stereo.depth_from_pair(*self.stereo_pair, Pose.from_array(pose))
        else:
            frame = self._noise_free_frame(Pose.from_array(pose))
        if noise not in ("none", "stereo"):
            rng = np.random.default_rng([self.config.seed, self.config.start_index, step])
            frame = apply_noise(frame, noise, seed=rng)
        rays = self.reduce(frame)
        return frame, rays, time.perf_counter() - start

    def reduce(self, frame):
        """The rays a depth frame inserts into the map (the configured ray reduction)."""
        from l2s_mj.mapping import frame_rays

        return frame_rays(frame, self.config.ray_bin_deg, self.config.ray_bin_statistic)

    def ground_truth_rays(self, pose):
        """Noise-free rays measured at ``pose`` (a Pose or [6]; the oracle's and datagen's ray source).

        The scene is static, so a pose's rays never change: the last ``GROUND_TRUTH_CACHE`` poses'
        rays are kept, and the oracle's repeated (lazy) evaluations render each pose once.
        """
        pose = pose if isinstance(pose, Pose) else Pose.from_array(pose)
        key = pose.as_array().tobytes()
        rays = self._ground_truth_cache.get(key)
        if rays is None:
            rays = self.reduce(self._noise_free_frame(pose))
            self._ground_truth_cache[key] = rays
            if len(self._ground_truth_cache) > GROUND_TRUTH_CACHE:
                self._ground_truth_cache.popitem(last=False)
        else:
            self._ground_truth_cache.move_to_end(key)
        return rays

    def _noise_free_frame(self, pose: Pose):
        """The depth frame at ``pose``; the latest ``GROUND_TRUTH_FRAMES`` renders are reused (the
        scene is static), so measuring at a candidate the oracle just rendered renders nothing."""
        key = pose.as_array().tobytes()
        frame = self._ground_truth_frames.get(key)
        if frame is None:
            frame = self.camera.render(pose)
            self._ground_truth_frames[key] = frame
            if len(self._ground_truth_frames) > GROUND_TRUTH_FRAMES:
                self._ground_truth_frames.popitem(last=False)
        else:
            self._ground_truth_frames.move_to_end(key)
        return frame

    def integrate(self, rays) -> float:
        start = time.perf_counter()
        self.map.integrate(rays)
        return time.perf_counter() - start

    def obs_surf(self) -> float:
        from l2s_mj.mapping import obs_surf

        return float(obs_surf(self.map, self.surface_flat))

    def path_collides(self, points, yaw_deg: float) -> bool:
        """Whether the rig, moved along the polyline ``points`` [P, 3] at heading ``yaw_deg`` (sampled
        every half voxel), touches the scene: the MuJoCo contact test of the rig box against the
        collision hulls (as for poses), run where the box touches a ground-truth occupied voxel."""
        from l2s_mj.mapping import kernels
        from l2s_mj.planning import sample_path

        if self._truth_states is None:
            self._truth_states = np.where(self.scene.occupied, kernels.OCCUPIED, kernels.FREE).astype(np.int8)
        samples = sample_path(points, 0.5 * self.grid.resolution)
        half = 0.5 * self.config.collision_box_m
        lo = np.floor((samples - half - self.grid.origin_array) / self.grid.resolution).astype(np.int64)
        hi = np.ceil((samples + half - self.grid.origin_array) / self.grid.resolution).astype(np.int64) - 1
        near = samples[kernels.boxes_collide(lo, hi, self._truth_states)]
        return any(self.rig.contacts(np.array([*position, yaw_deg, 0.0, 0.0])) > 0 for position in near)

    def map_collides(self, positions) -> np.ndarray:
        return self.map.collides(np.asarray(positions, float), size=self.config.collision_box_m)

    def close(self) -> None:
        self.camera.close()
