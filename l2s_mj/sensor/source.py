"""``RaySource``: a sensor configuration as the callable ``pose -> Rays`` that the map consumes."""

from __future__ import annotations

import mujoco
import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose, Rays
from l2s_mj.sensor.camera import DepthCamera, DepthFrame
from l2s_mj.sensor.noise import SENSOR_NOISES, apply_noise
from l2s_mj.sensor.stereo import SGBMParameters, StereoDepth


class RaySource:
    """Depth frames from a scene model, with noise, turned into strided ray bundles.

    noise: a level of ``NOISE_LEVELS`` or ``"stereo"``. Frame k of this source uses the noise
    seed (seed, k), so the same seed and pose sequence give the same rays.
    """

    def __init__(self, model: mujoco.MjModel, spec: CameraSpec = CameraSpec(), backend: str = "render",
                 noise: str = "none", stride: int = 1, seed: int = 0,
                 stereo_params: SGBMParameters = SGBMParameters()):
        if noise not in SENSOR_NOISES:
            raise L2SError(f"sensor: unknown noise {noise!r}; choose one of {', '.join(SENSOR_NOISES)}")
        if int(stride) < 1:
            raise L2SError(f"sensor: stride must be a positive integer, got {stride}")
        self.camera = DepthCamera(model, spec, "render" if noise == "stereo" else backend)
        self.noise = noise
        self.stride = int(stride)
        self.seed = int(seed)
        self.frames = 0
        self._stereo = StereoDepth(self.camera, stereo_params) if noise == "stereo" else None

    def frame(self, pose: Pose) -> DepthFrame:
        """The next (noisy) depth frame from ``pose``."""
        if self._stereo is not None:
            frame = self._stereo.render(pose)
        else:
            frame = self.camera.render(pose)
            if self.noise != "none":
                frame = apply_noise(frame, self.noise, seed=np.random.default_rng([self.seed, self.frames]))
        self.frames += 1
        return frame

    def __call__(self, pose: Pose) -> Rays:
        return self.frame(pose).to_rays(self.stride)

    def close(self) -> None:
        self.camera.close()


def depth_rays(model: mujoco.MjModel, spec: CameraSpec = CameraSpec(), backend: str = "render",
               noise: str = "none", stride: int = 1, seed: int = 0) -> RaySource:
    """A ``RaySource`` (callable ``pose -> Rays``) for ``model``."""
    return RaySource(model, spec, backend, noise, stride, seed)
