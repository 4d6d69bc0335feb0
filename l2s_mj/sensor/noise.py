"""The paper's depth noise (Table 4): pixel dropout plus Gaussian noise on planar depth.

Levels: ``none``; ``low``, ``medium``, ``high``, ``very_high`` drop 40 % of the pixels and add
zero-mean Gaussian noise with sigma 0.1 / 0.2 / 0.5 / 1.0 m to the planar depth of the others.
Dropout picks pixels uniformly among all pixels (a dropped sky pixel is simply lost); a noisy
depth that falls to or below zero is dropped as well. Same seed, same image.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.sensor.camera import DepthFrame


@dataclass(frozen=True)
class NoiseModel:
    """Fraction of pixels dropped and sigma (m) of the Gaussian noise on the rest."""

    dropout: float = 0.0
    sigma: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.dropout < 1.0:
            raise L2SError(f"noise: dropout must be in [0, 1), got {self.dropout}")
        if not (np.isfinite(self.sigma) and self.sigma >= 0.0):
            raise L2SError(f"noise: sigma must be a non-negative number of metres, got {self.sigma}")


NOISE_LEVELS = {
    "none": NoiseModel(0.0, 0.0),
    "low": NoiseModel(0.4, 0.1),
    "medium": NoiseModel(0.4, 0.2),
    "high": NoiseModel(0.4, 0.5),
    "very_high": NoiseModel(0.4, 1.0),
}
SENSOR_NOISES = (*NOISE_LEVELS, "stereo")


def noise_model(level: str) -> NoiseModel:
    """The NoiseModel of a named level."""
    try:
        return NOISE_LEVELS[level]
    except KeyError:
        raise L2SError(f"noise: unknown level {level!r}; choose one of {', '.join(NOISE_LEVELS)}") from None


def apply_noise(frame: DepthFrame, level: str | None = None, *, dropout: float | None = None,
                sigma: float | None = None, seed: int | np.random.Generator = 0) -> DepthFrame:
    """A noisy copy of ``frame``: a named ``level``, or ``dropout`` and ``sigma`` set directly.

    Given both, ``dropout``/``sigma`` override the level's values.
    """
    base = noise_model(level) if level is not None else NoiseModel()
    model = NoiseModel(base.dropout if dropout is None else float(dropout),
                       base.sigma if sigma is None else float(sigma))
    if model.dropout == 0.0 and model.sigma == 0.0:
        return replace(frame, planar=frame.planar.copy(), no_return=frame.no_return.copy(),
                       dropped=frame.dropped.copy())
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    shape = frame.planar.shape
    lost = rng.random(shape) < model.dropout
    planar = frame.planar + (rng.standard_normal(shape) * model.sigma).astype(np.float32)
    dropped = frame.dropped | lost | ((planar <= 0.0) & ~frame.no_return)
    planar[dropped | frame.no_return] = np.nan
    return replace(frame, planar=planar, no_return=frame.no_return & ~lost, dropped=dropped)
