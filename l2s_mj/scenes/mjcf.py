"""MJCF writer: ground, per-part visual meshes and collision hulls, and the camera rig."""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.scenes.rig import (
    DEPTH_CAMERA,
    GROUND_GROUP,
    HULL_GROUP,
    LEFT_CAMERA,
    RIG_BODY,
    RIG_BOX_HALF_SIZE,
    RIG_GEOM,
    RIG_GROUP,
    RIG_JOINT,
    RIGHT_CAMERA,
    STEREO_BASELINE,
    VISUAL_GROUP,
    rig_quaternion,
)

NEAR_M = 0.1
FAR_M = 400.0
SKY_TEXTURE = "sky"


@dataclass
class VisualGeom:
    name: str
    mesh_file: str
    material: str
    group: int = VISUAL_GROUP


def _number(value: float) -> str:
    text = f"{value:.4f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _fmt(values) -> str:
    return " ".join(_number(float(v)) for v in np.ravel(values))


def rig_xml(pose: Pose, camera: CameraSpec) -> str:
    fovy = f"{camera.vfov_deg:.6f}"
    half = _number(0.5 * STEREO_BASELINE)
    box = _fmt([RIG_BOX_HALF_SIZE] * 3)
    return "\n".join([
        f'    <body name="{RIG_BODY}" pos="{_fmt(pose.position)}" quat="{_fmt(rig_quaternion(pose))}">',
        f'      <freejoint name="{RIG_JOINT}"/>',
        f'      <camera name="{DEPTH_CAMERA}" pos="0 0 0" quat="0 1 0 0" fovy="{fovy}"/>',
        f'      <camera name="{LEFT_CAMERA}" pos="-{half} 0 0" quat="0 1 0 0" fovy="{fovy}"/>',
        f'      <camera name="{RIGHT_CAMERA}" pos="{half} 0 0" quat="0 1 0 0" fovy="{fovy}"/>',
        f'      <geom name="{RIG_GEOM}" type="box" size="{box}" group="{RIG_GROUP}" contype="2" conaffinity="1" '
        'rgba="1 0.5 0 0.4"/>',
        "    </body>",
    ])


def scene_xml(name: str, materials: list[str], visuals: list[VisualGeom], hulls: list[tuple[str, np.ndarray]],
              ground: dict, extent: float, centre: np.ndarray, rig_pose: Pose, camera: CameraSpec) -> str:
    """The whole scene.xml text. ``ground`` is ``{"type": "plane", "z", "half_size": [hx, hy], "centre"}``
    or ``{"type": "hfield", "file", "nrow", "ncol", "size": [rx, ry, elevation, base], "pos"}``."""
    offwidth = max(1280, 2 * camera.width)
    offheight = max(960, 2 * camera.height)
    lines = [
        f'<mujoco model="{name}">',
        '  <compiler angle="radian" meshdir="assets" texturedir="assets" autolimits="true"/>',
        '  <option gravity="0 0 0" timestep="0.01"/>',
        f'  <statistic extent="{extent:.3f}" center="{_fmt(centre)}"/>',
        "  <visual>",
        f'    <global offwidth="{offwidth}" offheight="{offheight}"/>',
        f'    <map znear="{NEAR_M / extent:.8f}" zfar="{FAR_M / extent:.6f}"/>',
        '    <quality shadowsize="0"/>',
        '    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0 0 0"/>',
        "  </visual>",
        "  <default>",
        '    <mesh inertia="shell"/>',
        f'    <default class="visual"><geom type="mesh" group="{VISUAL_GROUP}" contype="0" conaffinity="0"/></default>',
        f'    <default class="hull"><geom type="mesh" group="{HULL_GROUP}" contype="1" conaffinity="2" '
        'rgba="0.4 0.5 0.9 0.3"/></default>',
        "  </default>",
        "  <asset>",
        f'    <texture name="{SKY_TEXTURE}" type="skybox" file="{SKY_TEXTURE}.png"/>',
    ]
    for material in materials:
        lines.append(f'    <texture name="{material}" type="2d" file="{material}.png"/>')
        lines.append(f'    <material name="{material}" texture="{material}" specular="0.1" shininess="0.1"/>')
    if ground["type"] == "hfield":
        lines.append(f'    <hfield name="terrain" file="{ground["file"]}" size="{_fmt(ground["size"])}"/>')
    for visual in visuals:
        lines.append(f'    <mesh name="{visual.name}" file="{visual.mesh_file}"/>')
    for hull_name, points in hulls:
        lines.append(f'    <mesh name="{hull_name}" vertex="{_fmt(points)}"/>')
    lines += ["  </asset>", "  <worldbody>",
              '    <light name="sun" directional="true" pos="0 0 100" dir="-0.3 -0.2 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>']
    if ground["type"] == "plane":
        hx, hy = ground["half_size"]
        cx, cy = ground["centre"]
        lines.append(
            f'    <geom name="ground" type="plane" pos="{_fmt([cx, cy, ground["z"]])}" size="{_fmt([hx, hy, 1.0])}" '
            f'material="ground" group="{GROUND_GROUP}" contype="1" conaffinity="2"/>')
    else:
        lines.append(
            f'    <geom name="terrain_collision" type="hfield" hfield="terrain" pos="{_fmt(ground["pos"])}" '
            f'group="{HULL_GROUP}" contype="1" conaffinity="2"/>')
    for visual in visuals:
        group = "" if visual.group == VISUAL_GROUP else f' group="{visual.group}"'
        lines.append(f'    <geom name="{visual.name}" class="visual" mesh="{visual.name}" material="{visual.material}"{group}/>')
    for hull_name, _ in hulls:
        lines.append(f'    <geom name="{hull_name}" class="hull" mesh="{hull_name}"/>')
    lines += [rig_xml(rig_pose, camera), "  </worldbody>", "</mujoco>", ""]
    return "\n".join(lines)


def _headless_gl() -> bool:
    """Whether mujoco's renderer runs on a headless backend (MUJOCO_GL egl or osmesa, set before
    mujoco was imported); other backends may need a display."""
    from mujoco.rendering.classic import (
        gl_context,  # reads MUJOCO_GL when imported: only after the GL backend is chosen
    )

    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    return backend in ("egl", "osmesa") and getattr(gl_context.GLContext, "__module__", "") == f"mujoco.{backend}"


def check_model(xml_path, camera: CameraSpec) -> None:
    """Compile ``xml_path`` with MuJoCo, run one collision query (``mj_forward`` with the rig where
    the MJCF puts it) and one depth frame from ``depth_cam`` (without a headless GL backend, or
    where its context cannot be made, one ray along the camera axis instead). MuJoCo's errors pass
    through as ``ValueError``."""
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    width, height = 32, max(1, round(32 * camera.height / camera.width))
    renderer = None
    if _headless_gl():
        try:
            renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception:  # no GL context on this machine (the type depends on the backend)
            renderer = None
    if renderer is not None:
        with renderer:
            renderer.enable_depth_rendering()
            renderer.update_scene(data, camera=DEPTH_CAMERA)
            renderer.render()
        return
    cam = data.cam(DEPTH_CAMERA)
    mujoco.mj_ray(model, data, cam.xpos.copy(), -cam.xmat.reshape(3, 3)[:, 2].copy(), np.array([1, 1, 0, 0, 0, 0], np.uint8),
                  1, model.body(RIG_BODY).id, np.zeros(1, np.int32))
