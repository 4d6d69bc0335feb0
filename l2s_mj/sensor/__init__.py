"""The depth sensor: metric depth of the rig camera by rendering or ray casting, noise, stereo.

Importing this package picks the headless GL backend (``MUJOCO_GL``: egl, then osmesa) before
it imports mujoco; import it before anything else imports mujoco, or set ``MUJOCO_GL``.
"""

from l2s_mj.sensor.gl import choose_gl_backend

choose_gl_backend()

from l2s_mj.sensor.camera import (  # noqa: E402
    BACKENDS,
    DEPTH_CAMERA,
    LEFT_CAMERA,
    RIG_BODY,
    RIG_JOINT,
    RIGHT_CAMERA,
    STEREO_BASELINE,
    DepthCamera,
    DepthFrame,
    rig_quaternion,
)
from l2s_mj.sensor.noise import NOISE_LEVELS, SENSOR_NOISES, NoiseModel, apply_noise, noise_model  # noqa: E402
from l2s_mj.sensor.source import RaySource, depth_rays  # noqa: E402
from l2s_mj.sensor.stereo import SGBMParameters, StereoDepth  # noqa: E402

__all__ = [
    "BACKENDS", "DEPTH_CAMERA", "LEFT_CAMERA", "RIGHT_CAMERA", "RIG_BODY", "RIG_JOINT",
    "STEREO_BASELINE", "DepthCamera", "DepthFrame", "rig_quaternion", "NOISE_LEVELS",
    "SENSOR_NOISES", "NoiseModel", "apply_noise", "noise_model", "RaySource", "depth_rays",
    "SGBMParameters", "StereoDepth",
]
