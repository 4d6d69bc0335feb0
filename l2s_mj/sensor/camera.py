"""The depth camera of the rig: metric planar depth by MuJoCo's renderer or by ray casting.

Camera frame (binding, see ``l2s_mj.geometry``): RDF, x right, y down, z forward. The rig body's
frame is this camera frame, so its world quaternion is the one of ``Pose.rotation()``; the
cameras of the rig contract (``l2s_mj.scenes.rig``: the depth camera at the rig origin, the stereo
pair half the baseline either side of it) look along the rig's +z. Pixel (u, v) = (column, row) has its centre at (u + 0.5, v + 0.5); a
point (X, Y, Z) in the camera frame projects to u = fx X / Z + cx, v = fy Y / Z + cy with the
``CameraSpec`` intrinsics (cx = W / 2, cy = H / 2, fx = fy).

Planar depth is Z of the surface point seen through each pixel centre. Pixels that hit nothing
within 99 % of the far clipping plane are ``no_return`` (sky) and NaN, never the far value.

Depth precision: MuJoCo 4's ``Renderer`` draws into a float32 depth buffer with reversed Z
(``readDepthMap = mjDEPTH_ZEROFAR``: 1 at the near plane, 0 at the far plane) and linearises it
in float64 with the same float32 projection coefficients the GL frustum uses, then casts to
float32. A wall facing the camera reads back exactly from 0.5 m to 250 m (near 0.1 m, far
300-400 m), so no re-linearisation is needed. What remains is the rasteriser's float32 geometry:
at grazing incidence, where planar depth changes by ~30 m per pixel (ground 60-100 m away seen
from 1 m up), a 1e-5 px sample offset is 0.3-1.2 mm; from the scenes' lowest camera height
(1.5 m) it stays under 0.5 mm within 100 m. ``l2s sensor check`` measures it against ray casting.
"""

from __future__ import annotations

import atexit
import functools
import importlib
import os
from dataclasses import dataclass

import mujoco
import numpy as np
from numba import njit

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose, Rays
from l2s_mj.scenes.rig import DEPTH_CAMERA, LEFT_CAMERA, RIG_BODY, RIG_JOINT, RIGHT_CAMERA, place_rig
from l2s_mj.sensor.gl import INSTALL_HINT, colour_mask, select_gl_backend
from l2s_mj.sensor.raycast import SENSED_GEOM_GROUPS, RayCaster

BACKENDS = ("render", "raycast")
IDLE_RENDERERS_KEPT = 2  # renderers kept open with no camera holding them (the next episode's)
# Depth at or beyond this fraction of the far plane cannot be told from the background.
FAR_FRACTION = 0.99


@dataclass
class DepthFrame:
    """One depth image with its pose.

    planar: [H, W] float32 metres, NaN where invalid. no_return: [H, W] bool, the pixel saw
    nothing (sky). dropped: [H, W] bool, the pixel was lost (noise dropout, no disparity).
    A pixel is valid when it is neither no_return nor dropped. stereo_pair: the left and right
    RGB images a stereo depth frame was matched from (None for other frames).
    """

    planar: np.ndarray
    no_return: np.ndarray
    dropped: np.ndarray
    pose: Pose
    spec: CameraSpec
    stereo_pair: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def valid(self) -> np.ndarray:
        return ~(self.no_return | self.dropped)

    def ranges(self) -> np.ndarray:
        """Distance along each pixel's ray [H, W] float32 (NaN where invalid)."""
        norms = np.linalg.norm(self.spec.pixel_directions(), axis=-1)
        return (self.planar * norms).astype(np.float32)

    def points_camera(self) -> np.ndarray:
        """Surface points in the camera frame [H, W, 3] float64 (NaN where invalid)."""
        return self.planar[..., None].astype(np.float64) * self.spec.pixel_directions()

    def points_world(self) -> np.ndarray:
        """Surface points in the world frame [H, W, 3] float64 (NaN where invalid)."""
        return self.points_camera() @ self.pose.rotation().T + self.pose.position

    def to_rays(self, stride: int = 1) -> Rays:
        """The strided pixel grid as a ``Rays`` bundle.

        Dropped pixels get range NaN (skipped by the map); no_return pixels get range +inf and
        ``no_return`` True (free space up to the map's maximum range).
        """
        if int(stride) < 1:
            raise L2SError(f"to_rays: stride must be a positive integer, got {stride}")
        stride = int(stride)
        rows = slice(stride // 2, None, stride)
        unit_dirs, norms = _unit_pixel_directions(self.spec, stride)
        ranges = self.planar[rows, rows].reshape(-1) * norms
        no_return = self.no_return[rows, rows].reshape(-1) & ~self.dropped[rows, rows].reshape(-1)
        ranges[no_return] = np.inf
        directions = unit_dirs @ self.pose.rotation().T.astype(np.float32)
        return Rays(self.pose.position, directions, ranges, no_return)


@functools.lru_cache(maxsize=16)
def _unit_pixel_directions(spec: CameraSpec, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame unit ray directions [N, 3] float32 and the planar-to-range factors [N] float32."""
    camera_dirs = spec.pixel_directions(stride).reshape(-1, 3)
    norms = np.linalg.norm(camera_dirs, axis=1)
    return (camera_dirs / norms[:, None]).astype(np.float32), norms.astype(np.float32)


def _depth_coefficients(model: mujoco.MjModel) -> tuple[float, float]:
    """(c, d) of reversed-Z planar depth = d / (buffer + c), in float32 as ``mujoco.Renderer``
    computes them (MuJoCo 4: the float32 projection coefficients of the GL frustum)."""
    extent = model.stat.extent
    zfar = np.float32(model.vis.map.zfar * extent)
    znear = np.float32(model.vis.map.znear * extent)
    c_coef = -(zfar + znear) / (zfar - znear)
    d_coef = -(np.float32(2) * zfar * znear) / (zfar - znear)
    return float(np.float32(-0.5) * c_coef - np.float32(0.5)), float(np.float32(-0.5) * d_coef)


@njit(cache=True, error_model="numpy")
def _linear_depth(buffer, c_coef, d_coef, limit):
    """Planar depth [H, W] float32 from the reversed-Z depth buffer (GL rows bottom up;
    ``mujoco.Renderer``'s float64 linearisation, cast to float32, IEEE division as NumPy's) and the
    no-return mask (depth not below ``limit``; NaN there)."""
    height = buffer.shape[0]
    planar = np.empty(buffer.shape, np.float32)
    no_return = np.empty(buffer.shape, np.bool_)
    nan = np.float32(np.nan)
    for i in range(height):
        source, depths, far = buffer[height - 1 - i], planar[i], no_return[i]
        for j in range(buffer.shape[1]):
            depth = np.float32(d_coef / (np.float64(source[j]) + c_coef))
            beyond = not depth < limit
            far[j] = beyond
            depths[j] = nan if beyond else depth
    return planar, no_return


def _name_id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    index = mujoco.mj_name2id(model, kind, name)
    if index < 0:
        raise L2SError(f"scene model: no {kind.name[6:].lower()} named {name!r} (the rig contract "
                       f"of docs/ARCHITECTURE.md needs body {RIG_BODY}, freejoint {RIG_JOINT}, cameras "
                       f"{DEPTH_CAMERA}/{LEFT_CAMERA}/{RIGHT_CAMERA})")
    return index


def far_plane(model: mujoco.MjModel) -> float:
    """The far clipping distance (m) MuJoCo renders with."""
    return float(model.vis.map.zfar * model.stat.extent)


def coarse_planes(scene: mujoco.MjvScene) -> None:
    """Draw the plane geoms of ``scene`` (as ``update_scene`` filled it) as MuJoCo's default plane.

    A finite plane's own display list is a grid of quads twice its third size wide (the catalogue
    grounds: 2 m, so 152 x 152 quads on washington2's 304 m ground), made for per-vertex lighting;
    a geom without a data id takes the default list instead, ``vis.quality.numquads``^2 quads (16
    by default) scaled to the same half-sizes. The plane covers the same rectangle, so depth moves
    only by the rasteriser's float32 rounding (on ground pixels within 0.1 mm of ray casting, where
    the grid gave 0.25 mm; ``l2s sensor check``), and a software (llvmpipe) frame of washington2
    costs about half the CPU time. RGB keeps the texture; its per-vertex shading moves by 0.03 grey
    levels on average (up to 26 on a few pixels).
    """
    for index in range(scene.ngeom):
        geom = scene.geoms[index]
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
            geom.dataid = -1


def configure_cameras(model: mujoco.MjModel, spec: CameraSpec) -> list[int]:
    """Set the rig cameras' ``cam_fovy`` from ``spec`` and check the pixels come out square."""
    ids = [_name_id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
           for name in (DEPTH_CAMERA, LEFT_CAMERA, RIGHT_CAMERA)]
    if hasattr(model, "cam_sensorsize") and np.any(model.cam_sensorsize[ids] != 0):
        raise L2SError("scene model: rig cameras must not set sensorsize/focal (the FOV comes "
                       "from the CameraSpec)")
    if hasattr(model, "cam_projection") and np.any(model.cam_projection[ids] != 0):
        raise L2SError("scene model: rig cameras must use a perspective projection")
    model.cam_fovy[ids] = spec.vfov_deg
    focal_from_fovy = 0.5 * spec.height / np.tan(np.radians(model.cam_fovy[ids[0]]) / 2.0)
    assert abs(spec.fx - spec.fy) < 1e-9 and abs(focal_from_fovy - spec.fx) < 1e-6 * spec.fx
    return ids


def _bind_gl_context(backend: str) -> None:
    """Make ``mujoco.Renderer`` use ``backend`` even if mujoco was imported before it was chosen.

    MuJoCo picks its GL context class when it is first imported; imported with ``MUJOCO_GL``
    unset it takes GLFW, which needs a display. ``Renderer`` looks the class up in
    ``mujoco.rendering.classic.gl_context`` at construction, so pointing that name at the chosen
    headless backend's class fixes the order of imports.
    """
    if backend not in ("egl", "osmesa"):
        return
    from mujoco.rendering.classic import (
        gl_context,  # reads MUJOCO_GL when imported: only after the GL backend is chosen
    )

    if getattr(gl_context, "GLContext", None) is None or gl_context.GLContext.__module__ != f"mujoco.{backend}":
        gl_context.GLContext = importlib.import_module(f"mujoco.{backend}").GLContext


class _RendererPool:
    """One ``mujoco.Renderer`` per (model, resolution, multisampling) in the process, shared and reused.

    A renderer no camera holds any more stays open for the next camera on the same model (the
    episodes of one worker share the scene model, ``scenes.scene_model``): the latest
    ``IDLE_RENDERERS_KEPT`` idle ones are kept, older ones closed. A forked child forgets the
    parent's renderers (their GL contexts belong to the parent) without closing them.

    Depth frames come from a renderer without multisampling (``multisample=False``): the model's
    4x MSAA costs half the CPU time of a software (llvmpipe) depth frame and changes no depth value
    there (``eval/bench_datagen.py``); RGB (stereo) and segmentation keep the model's setting. Each
    renderer's offscreen buffer is its own resolution, not the model's ``offwidth`` x ``offheight``
    (at least twice the camera's, for other viewers): the whole buffer is cleared every frame, and
    a 640x480 depth frame in a 1280x960 buffer costs about 10 % more CPU time, with the same pixels.
    """

    def __init__(self):
        self._entries: dict[tuple[int, int, int, bool], list] = {}
        self._atexit = False
        os.register_at_fork(after_in_child=self._entries.clear)

    def acquire(self, model: mujoco.MjModel, width: int, height: int, multisample: bool = True) -> mujoco.Renderer:
        key = (id(model), width, height, multisample)
        entry = self._entries.get(key)
        if entry is not None and entry[0] is model:
            entry[2] += 1
            self._entries[key] = self._entries.pop(key)
            return entry[1]
        buffer = (model.vis.global_.offwidth, model.vis.global_.offheight)
        if width > buffer[0] or height > buffer[1]:
            raise L2SError(f"camera: {width}x{height} exceeds the model's offscreen buffer "
                           f"offwidth/offheight = {buffer[0]}x{buffer[1]} (<visual><global>)")
        backend = select_gl_backend()
        _bind_gl_context(backend)
        samples = model.vis.quality.offsamples
        try:
            model.vis.quality.offsamples = samples if multisample else 0
            model.vis.global_.offwidth, model.vis.global_.offheight = width, height
            renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as error:  # GL context creation fails in many library-specific ways
            message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise L2SError(f"cannot create a MuJoCo renderer with MUJOCO_GL={backend} ({message}); "
                           f"{INSTALL_HINT}") from error
        finally:
            model.vis.quality.offsamples = samples
            model.vis.global_.offwidth, model.vis.global_.offheight = buffer
        flags = renderer.scene.flags
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_FOG,
                     mujoco.mjtRndFlag.mjRND_HAZE):
            flags[flag] = False
        self._entries[key] = [model, renderer, 1]
        if not self._atexit:
            atexit.register(self.close_all)
            self._atexit = True
        return renderer

    def release(self, renderer: mujoco.Renderer) -> None:
        for entry in self._entries.values():
            if entry[1] is renderer:
                entry[2] -= 1
                break
        idle = [key for key, entry in self._entries.items() if entry[2] <= 0]
        for key in idle[:max(len(idle) - IDLE_RENDERERS_KEPT, 0)]:
            self._entries.pop(key)[1].close()

    def close_all(self) -> None:
        for entry in self._entries.values():
            entry[1].close()
        self._entries.clear()


RENDERERS = _RendererPool()


class DepthCamera:
    """The rig's depth camera bound to a scene model.

    backend "render": MuJoCo's off-screen renderer (one shared ``mujoco.Renderer`` per model
    and resolution, reused across frames); "raycast": ``mj_multiRay``, no GL needed. Both see
    geom groups 0 and 1 only. The camera sets ``model.cam_fovy`` of the rig cameras from
    ``spec``.
    """

    def __init__(self, model: mujoco.MjModel, spec: CameraSpec = CameraSpec(), backend: str = "render"):
        if backend not in BACKENDS:
            raise L2SError(f"camera: unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        self.model = model
        self.spec = spec
        self.backend = backend
        self._data = mujoco.MjData(model)
        joint = _name_id(model, mujoco.mjtObj.mjOBJ_JOINT, RIG_JOINT)
        if model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_FREE:
            raise L2SError(f"scene model: joint {RIG_JOINT!r} must be a free joint")
        self._qpos = int(model.jnt_qposadr[joint])
        self.rig_body = _name_id(model, mujoco.mjtObj.mjOBJ_BODY, RIG_BODY)
        self.camera_ids = configure_cameras(model, spec)
        self.far = far_plane(model)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = SENSED_GEOM_GROUPS
        self._renderer = None
        self._colour_renderer = None
        self._raycaster = None
        if backend == "render":
            self._renderer = RENDERERS.acquire(model, spec.width, spec.height, multisample=False)
            if self._renderer._mjr_context.readDepthMap != mujoco.mjtDepthMap.mjDEPTH_ZEROFAR:
                raise L2SError("camera: the render backend needs MuJoCo 4's reversed-Z depth readback "
                               "(mujoco.Renderer with readDepthMap = mjDEPTH_ZEROFAR)")
            self._depth_buffer = np.empty((spec.height, spec.width), np.float32)
            self._depth_coefficients = _depth_coefficients(model)
            self._colour_mask = colour_mask(select_gl_backend())
        else:
            self._raycaster = RayCaster(model, self.rig_body, cutoff=self.far)
        directions = spec.pixel_directions().reshape(-1, 3)
        self._ray_norms = np.linalg.norm(directions, axis=1)
        self._unit_directions = directions / self._ray_norms[:, None]

    @property
    def renderer(self) -> mujoco.Renderer | None:
        return self._renderer

    @property
    def data(self) -> mujoco.MjData:
        return self._data

    def set_pose(self, pose: Pose) -> None:
        """Move the rig to ``pose`` and update kinematics and camera poses."""
        self.model.cam_fovy[self.camera_ids] = self.spec.vfov_deg
        place_rig(self._data.qpos, self._qpos, pose)
        mujoco.mj_kinematics(self.model, self._data)
        mujoco.mj_camlight(self.model, self._data)

    def render(self, pose: Pose) -> DepthFrame:
        """A noise-free metric depth frame from ``pose``."""
        self.set_pose(pose)
        if self._renderer is not None:
            planar, no_return = self._render_depth()
        else:
            rotation = pose.rotation()
            distances, _ = self._raycaster.cast(pose.position, self._unit_directions @ rotation.T)
            planar = (distances / self._ray_norms).astype(np.float32).reshape(self.spec.height, self.spec.width)
            no_return = ~(planar < FAR_FRACTION * self.far)
            planar[no_return] = np.nan
        return DepthFrame(planar, no_return, np.zeros_like(no_return), pose, self.spec)

    def _render_depth(self) -> tuple[np.ndarray, np.ndarray]:
        """Planar depth and no-return mask of the rig's depth camera as placed by ``set_pose``.

        What ``mujoco.Renderer.render()`` does in depth mode (segmentation colours, no lighting),
        with colour writes off (``gl.colour_mask``) and the float64 linearisation and the far test
        in one compiled pass instead of NumPy's five; the pixels are the same
        (``tests/test_sensor_camera.py``).
        """
        renderer = self._renderer
        renderer.update_scene(self._data, self.camera_ids[0], self._option)
        coarse_planes(renderer.scene)
        flags = renderer.scene.flags
        original = flags.copy()
        try:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            # mujoco.Renderer keeps its GL context, rectangle and MjrContext private; render() uses them so.
            renderer._gl_context.make_current()
            if self._colour_mask is not None:
                self._colour_mask(False)
            mujoco.mjr_render(renderer._rect, renderer.scene, renderer._mjr_context)
            mujoco.mjr_readPixels(None, self._depth_buffer, renderer._rect, renderer._mjr_context)
        finally:
            flags[:] = original
            if self._colour_mask is not None:
                self._colour_mask(True)
        return _linear_depth(self._depth_buffer, *self._depth_coefficients, np.float32(FAR_FRACTION * self.far))

    def render_stereo(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """Left and right RGB images [H, W, 3] uint8 of the rig at ``pose`` (textures and the
        scene's skybox on, no shadows; depth and segmentation never draw the skybox)."""
        if self._renderer is None:
            raise L2SError("camera: stereo images need the render backend")
        self.set_pose(pose)
        renderer = self._colour()
        renderer.disable_depth_rendering()
        renderer.disable_segmentation_rendering()
        flags = renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = True
        images = []
        try:
            for camera in self.camera_ids[1:]:
                renderer.update_scene(self._data, camera, self._option)
                coarse_planes(renderer.scene)
                images.append(renderer.render())
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        return images[0], images[1]

    def planar_at(self, pose: Pose, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Ray-cast planar depth at image coordinates (u, v) (pixel centres at +0.5; NaN: nothing)."""
        if self._raycaster is None:
            raise L2SError("camera: depth at arbitrary image points needs the raycast backend")
        spec = self.spec
        directions = np.stack([(np.asarray(u, float) - spec.cx) / spec.fx,
                               (np.asarray(v, float) - spec.cy) / spec.fy, np.ones(np.shape(u))], axis=-1)
        norms = np.linalg.norm(directions, axis=-1)
        distances, _ = self._raycaster.cast(pose.position, (directions / norms[..., None]).reshape(-1, 3)
                                            @ pose.rotation().T)
        return distances.reshape(np.shape(u)) / norms

    def render_geom_ids(self, pose: Pose) -> np.ndarray:
        """The geom seen through each pixel [H, W] int32 (-1: nothing), rendered or ray-cast."""
        self.set_pose(pose)
        if self._renderer is None:
            _, geom_ids = self._raycaster.cast(pose.position, self._unit_directions @ pose.rotation().T)
            return geom_ids.reshape(self.spec.height, self.spec.width)
        renderer = self._colour()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(self._data, self.camera_ids[0], self._option)
        coarse_planes(renderer.scene)
        segments = renderer.render()
        renderer.disable_segmentation_rendering()
        is_geom = segments[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
        return np.where(is_geom, segments[..., 0], -1).astype(np.int32)

    def _colour(self) -> mujoco.Renderer:
        """The multisampled renderer of RGB (stereo) and segmentation images, acquired on first use."""
        if self._colour_renderer is None:
            self._colour_renderer = RENDERERS.acquire(self.model, self.spec.width, self.spec.height)
        return self._colour_renderer

    def close(self) -> None:
        for renderer in (self._renderer, self._colour_renderer):
            if renderer is not None:
                RENDERERS.release(renderer)
        self._renderer = self._colour_renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
