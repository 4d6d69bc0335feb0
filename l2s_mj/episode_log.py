"""Rerun recording of an exploration run, written straight to a ``.rrd`` file (no viewer).

Timeline ``step``. Entities: ``world/camera`` (Transform3D + Pinhole, RDF), its ``depth`` image
(and ``rgb`` when logged), ``world/map`` (occupied voxels coloured by uncertainty, every k steps,
through the mapping room's ``log_map``), ``world/candidates`` (coloured by score) and
``world/chosen``, ``world/trajectory``, the scalar ``obs_surf``; static ``world/scene`` (the
ground-truth visual mesh: optional, and left out above ``MESH_FACE_LIMIT`` faces).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import camera_rotation

DEPTH_LOG_WIDTH = 160
MESH_FACE_LIMIT = 2_000_000
CAMERA_ENTITY = "world/camera"
ENTITIES = ("world/camera", "world/camera/depth", "world/map", "world/candidates", "world/chosen",
            "world/trajectory", "obs_surf")


def score_colours(scores: np.ndarray) -> np.ndarray:
    """uint8 RGB [K, 3]: viridis of scores normalised to their range; grey where unscored."""
    from matplotlib import colormaps

    scores = np.asarray(scores, dtype=np.float64)
    finite = np.isfinite(scores)
    colours = np.full((len(scores), 3), 128, dtype=np.uint8)
    if finite.any():
        low, high = scores[finite].min(), scores[finite].max()
        scaled = (scores[finite] - low) / (high - low) if high > low else np.ones(finite.sum())
        colours[finite] = (colormaps["viridis"](scaled)[:, :3] * 255).astype(np.uint8)
    return colours


def scene_mesh(model) -> tuple[np.ndarray, np.ndarray]:
    """World vertices [V, 3] and triangles [F, 3] of the model's visual meshes (geom group 1)."""
    import mujoco

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    vertices, faces, offset = [], [], 0
    for geom in range(model.ngeom):
        mesh = int(model.geom_dataid[geom])
        if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_MESH or model.geom_group[geom] != 1 or mesh < 0:
            continue
        first, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        face_first, face_count = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
        local = model.mesh_vert[first:first + count].astype(np.float64)
        rotation = data.geom_xmat[geom].reshape(3, 3)
        vertices.append(local @ rotation.T + data.geom_xpos[geom])
        faces.append(model.mesh_face[face_first:face_first + face_count] + offset)
        offset += count
    if not vertices:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(vertices), np.concatenate(faces)


class RunRecorder:
    """Logs each step of an ``Explorer`` to a rerun file; the file appears whole on ``close()``."""

    def __init__(self, path, world, every: int = 10, mesh: bool = True, application: str = "l2s_mj"):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.world = world
        self.every = max(1, int(every))
        self.stream = rr.RecordingStream(application, recording_id=f"{world.scene.name}-{self.path.stem}")
        self.stream.save(str(self._tmp))
        self.trajectory: list[np.ndarray] = []
        spec = world.config.camera
        self.factor = max(1, int(np.ceil(spec.width / DEPTH_LOG_WIDTH)))
        self._log_static(mesh)

    def _log_static(self, mesh: bool) -> None:
        rr = self.rr
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        spec = self.world.config.camera
        width, height = spec.width // self.factor, spec.height // self.factor
        intrinsics = spec.intrinsics() / self.factor
        intrinsics[2, 2] = 1.0
        self.stream.log(CAMERA_ENTITY, rr.Pinhole(image_from_camera=intrinsics, width=width, height=height,
                                                  camera_xyz=rr.ViewCoordinates.RDF), static=True)
        if mesh:
            vertices, faces = scene_mesh(self.world.model)
            if 0 < len(faces) <= MESH_FACE_LIMIT:
                self.stream.log("world/scene", rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces,
                                                         albedo_factor=[200, 200, 200, 255]), static=True)

    def _downsample(self, image: np.ndarray) -> np.ndarray:
        """Every ``factor``-th pixel from the middle of each block, cropped to the logged Pinhole."""
        spec, f = self.world.config.camera, self.factor
        return image[f // 2::f, f // 2::f][: spec.height // f, : spec.width // f]

    def log_step(self, state) -> None:
        from l2s_mj.mapping import log_map

        rr = self.rr
        stream = self.stream
        stream.set_time("step", sequence=int(state.t))
        pose = np.asarray(state.pose, dtype=np.float64)
        stream.log(CAMERA_ENTITY, rr.Transform3D(translation=pose[:3], mat3x3=camera_rotation(*pose[3:6])))
        if state.frame is not None:
            depth = np.nan_to_num(self._downsample(state.frame.planar), nan=0.0)
            stream.log(f"{CAMERA_ENTITY}/depth",
                       rr.DepthImage(np.clip(depth * 1000.0, 0, 65535).astype(np.uint16), meter=1000.0))
        if state.stereo_pair is not None:
            for side, image in zip(("left", "right"), state.stereo_pair):
                stream.log(f"{CAMERA_ENTITY}/{side}_rgb", rr.Image(self._downsample(image)))
        if state.candidates is not None and len(state.candidates):
            stream.log("world/candidates", rr.Points3D(state.candidates[:, :3], colors=score_colours(state.scores),
                                                       radii=0.3))
        stream.log("world/chosen", rr.Points3D(pose[None, :3], colors=[[255, 40, 40]], radii=0.6))
        self.trajectory.append(pose[:3])
        if len(self.trajectory) > 1:
            stream.log("world/trajectory", rr.LineStrips3D([np.asarray(self.trajectory)], colors=[[255, 140, 0]]))
        stream.log("obs_surf", rr.Scalars(float(state.obs_surf)))
        if state.t % self.every == 0:
            log_map(stream, state.map, "world/map")

    def abort(self) -> None:
        """Stop recording and delete the partial file (a failed run leaves nothing behind)."""
        self.stream.disconnect()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._tmp)

    def close(self) -> None:
        """Flush and move the recording into place."""
        try:
            self.stream.flush()
            self.stream.disconnect()
            os.replace(self._tmp, self.path)
        except OSError as error:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._tmp)
            raise L2SError(f"rerun log {self.path}: cannot write ({error.strerror})") from None
