"""The depth sensor: metric depth of the rig camera by rendering or ray casting, noise, stereo.

Importing this package picks the headless GL backend (``MUJOCO_GL``: egl, then osmesa) before
it imports mujoco; import it before anything else imports mujoco, or set ``MUJOCO_GL``.
"""

from l2s_mj.sensor.gl import choose_gl_backend

choose_gl_backend()

from l2s_mj.sensor.camera import BACKENDS, DepthCamera, DepthFrame  # noqa: E402
from l2s_mj.sensor.measurement import Sensor  # noqa: E402
from l2s_mj.sensor.noise import DepthNoise, NoiseModel  # noqa: E402
from l2s_mj.sensor.noises import NOISE_FREE, NOISE_LEVELS, NOISES, apply_noise, noise_kind, noise_model  # noqa: E402
from l2s_mj.sensor.stereo import SGBMParameters, StereoDepth, StereoNoise  # noqa: E402

__all__ = [
    "BACKENDS", "DepthCamera", "DepthFrame", "Sensor", "DepthNoise", "NoiseModel", "NOISE_FREE", "NOISE_LEVELS",
    "NOISES", "apply_noise", "noise_kind", "noise_model", "SGBMParameters", "StereoDepth", "StereoNoise",
]
