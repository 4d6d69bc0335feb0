"""The registry of depth noise kinds, by name: every room picks a noise through it.

``none``; the paper's levels (Table 4) ``low``, ``medium``, ``high``, ``very_high``, which drop
40 % of the pixels and add Gaussian noise with sigma 0.1 / 0.2 / 0.5 / 1.0 m (``NoiseModel``);
``stereo``, depth matched from the rig's stereo pair (``StereoNoise``). A new kind: a
``DepthNoise`` subclass in its own file and one line in ``NOISES``.
"""

from __future__ import annotations

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.sensor.camera import DepthFrame
from l2s_mj.sensor.noise import DepthNoise, NoiseModel
from l2s_mj.sensor.stereo import StereoNoise

NOISE_FREE = "none"
NOISES: dict[str, DepthNoise] = {
    NOISE_FREE: NoiseModel(0.0, 0.0),
    "low": NoiseModel(0.4, 0.1),
    "medium": NoiseModel(0.4, 0.2),
    "high": NoiseModel(0.4, 0.5),
    "very_high": NoiseModel(0.4, 1.0),
    "stereo": StereoNoise(),
}
# The dropout + sigma levels (``none`` included), e.g. for ``l2s sensor check``'s statistics.
NOISE_LEVELS: dict[str, NoiseModel] = {name: kind for name, kind in NOISES.items() if isinstance(kind, NoiseModel)}


def noise_kind(name: str) -> DepthNoise:
    """The noise kind registered as ``name``."""
    try:
        return NOISES[name]
    except (KeyError, TypeError):
        raise L2SError(f"noise {name!r}: unknown (choose from {', '.join(NOISES)})") from None


def noise_model(level: str) -> NoiseModel:
    """The NoiseModel of a named dropout + sigma level."""
    try:
        return NOISE_LEVELS[level]
    except (KeyError, TypeError):
        raise L2SError(f"noise: unknown level {level!r}; choose one of {', '.join(NOISE_LEVELS)}") from None


def apply_noise(frame: DepthFrame, level: str | None = None, *, dropout: float | None = None,
                sigma: float | None = None, seed: int | np.random.Generator = 0) -> DepthFrame:
    """A noisy copy of ``frame``: a named ``level``, or ``dropout`` and ``sigma`` set directly.

    Given both, ``dropout``/``sigma`` override the level's values.
    """
    base = noise_model(level) if level is not None else NoiseModel()
    model = NoiseModel(base.dropout if dropout is None else float(dropout),
                       base.sigma if sigma is None else float(sigma))
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    return model.apply(frame, rng)
