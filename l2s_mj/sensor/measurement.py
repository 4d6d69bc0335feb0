"""``Sensor``: the one measurement path, pose -> depth frame -> the noise kind -> rays.

The episode's ``World`` (so ``l2s explore``, datagen, the benchmark and the dm_control task), the
start criterion and the tests all measure through it. The sensor never imports the map: what a
frame inserts into a map is the ``reduce`` callable its user passes (the episode passes
``mapping.frame_rays`` with its ray binning); without one a frame gives all its pixels' rays.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from l2s_mj.geometry import CameraSpec, Pose, Rays
from l2s_mj.sensor.camera import DepthCamera, DepthFrame
from l2s_mj.sensor.noises import NOISE_FREE, noise_kind


def as_pose(pose) -> Pose:
    """``pose`` as a ``Pose`` (a Pose, or 3, 4 or 6 numbers)."""
    return pose if isinstance(pose, Pose) else Pose.from_array(pose)


class Sensor:
    """The rig's depth camera with a noise kind (a key of ``NOISES``) and a ray reduction.

    ``frame(pose, seed)`` draws the noise from ``numpy.random.default_rng(seed)`` (an int or a
    sequence of ints: the episode uses [episode seed, start index, step]), so the same seed and
    pose give the same frame; ``truth(pose)`` is the noise-free frame.
    """

    def __init__(self, model: mujoco.MjModel, spec: CameraSpec = CameraSpec(), backend: str = "render",
                 noise: str = NOISE_FREE, reduce: Callable[[DepthFrame], Rays] = DepthFrame.to_rays):
        kind = noise_kind(noise)
        self.noise = noise
        self.camera = DepthCamera(model, spec, kind.backend or backend)
        self.reduce = reduce
        self._measure = kind.bind(self.camera)

    def frame(self, pose, seed) -> DepthFrame:
        """The depth frame measured at ``pose`` with the sensor's noise."""
        return self._measure(as_pose(pose), np.random.default_rng(seed))

    def truth(self, pose) -> DepthFrame:
        """The noise-free depth frame at ``pose``."""
        return self.camera.render(as_pose(pose))

    def rays(self, pose, seed) -> Rays:
        """The rays of the frame measured at ``pose`` (see ``frame``)."""
        return self.reduce(self.frame(pose, seed))

    def truth_rays(self, pose) -> Rays:
        """The rays of the noise-free frame at ``pose``."""
        return self.reduce(self.truth(pose))

    def close(self) -> None:
        self.camera.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
