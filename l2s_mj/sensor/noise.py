"""What a kind of depth noise is (``DepthNoise``), and the paper's kind: pixel dropout plus Gaussian
noise on planar depth (``NoiseModel``, Table 4).

A ``DepthNoise`` binds to a ``DepthCamera`` and then turns a pose and a random generator into a
depth frame. The kinds are named in the registry ``l2s_mj.sensor.noises``; a new kind is one file
with a ``DepthNoise`` subclass and one line there.

``NoiseModel(dropout, sigma)`` drops that fraction of the pixels and adds zero-mean Gaussian noise
with sigma (m) to the planar depth of the others. Dropout picks pixels uniformly among all
pixels (a dropped sky pixel is simply lost); a noisy depth that falls to or below zero is
dropped as well. Same generator state, same image.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import Pose
from l2s_mj.sensor.camera import DepthCamera, DepthFrame

Measure = Callable[[Pose, np.random.Generator], DepthFrame]


class DepthNoise(ABC):
    """A kind of depth noise: how the sensor turns the camera at a pose into a depth frame."""

    backend: str | None = None  # the camera backend the kind needs (None: the configured one)

    @abstractmethod
    def bind(self, camera: DepthCamera) -> Measure:
        """The measurement ``(pose, rng) -> DepthFrame`` of this kind with ``camera``."""


@dataclass(frozen=True)
class NoiseModel(DepthNoise):
    """Fraction of pixels dropped and sigma (m) of the Gaussian noise on the rest."""

    dropout: float = 0.0
    sigma: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.dropout < 1.0:
            raise L2SError(f"noise: dropout must be in [0, 1), got {self.dropout}")
        if not (np.isfinite(self.sigma) and self.sigma >= 0.0):
            raise L2SError(f"noise: sigma must be a non-negative number of metres, got {self.sigma}")

    @property
    def noise_free(self) -> bool:
        return self.dropout == 0.0 and self.sigma == 0.0

    def bind(self, camera: DepthCamera) -> Measure:
        if self.noise_free:
            return lambda pose, rng: camera.render(pose)
        return lambda pose, rng: self.apply(camera.render(pose), rng)

    def apply(self, frame: DepthFrame, rng: np.random.Generator) -> DepthFrame:
        """A noisy copy of ``frame`` (a copy of it without noise)."""
        if self.noise_free:
            return replace(frame, planar=frame.planar.copy(), no_return=frame.no_return.copy(),
                           dropped=frame.dropped.copy())
        shape = frame.planar.shape
        lost = rng.random(shape) < self.dropout
        planar = frame.planar + (rng.standard_normal(shape) * self.sigma).astype(np.float32)
        dropped = frame.dropped | lost | ((planar <= 0.0) & ~frame.no_return)
        planar[dropped | frame.no_return] = np.nan
        return replace(frame, planar=planar, no_return=frame.no_return & ~lost, dropped=dropped)
