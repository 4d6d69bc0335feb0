"""The inverse sensor model (OctoMap-style log-odds) and the observation-count uncertainty."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from l2s_mj.errors import L2SError


def logit(p: float) -> float:
    return float(np.log(p / (1.0 - p)))


@dataclass(frozen=True)
class SensorModel:
    """Hit/miss probabilities, clamps, state thresholds, eta (u = exp(-eta n)) and max range (m)."""

    p_hit: float = 0.7
    p_miss: float = 0.4
    clamp_min: float = 0.12
    clamp_max: float = 0.97
    free_below: float = 0.25
    occupied_above: float = 0.75
    eta: float = 1.0 / 3.0
    max_range: float = 20.0

    def __post_init__(self):
        if not 0.5 < self.p_hit < 1.0:
            raise L2SError(f"sensor model: p_hit must be in (0.5, 1), got {self.p_hit}")
        if not 0.0 < self.p_miss < 0.5:
            raise L2SError(f"sensor model: p_miss must be in (0, 0.5), got {self.p_miss}")
        if not 0.0 < self.clamp_min < 0.5 < self.clamp_max < 1.0:
            raise L2SError(
                f"sensor model: clamps must satisfy 0 < min < 0.5 < max < 1, got "
                f"{self.clamp_min}, {self.clamp_max}"
            )
        if not 0.0 < self.free_below <= 0.5 <= self.occupied_above < 1.0:
            raise L2SError(
                f"sensor model: thresholds must satisfy 0 < free_below <= 0.5 <= occupied_above < 1,"
                f" got {self.free_below}, {self.occupied_above}"
            )
        if not (np.isfinite(self.eta) and self.eta > 0):
            raise L2SError(f"sensor model: eta must be positive, got {self.eta}")
        if not (np.isfinite(self.max_range) and self.max_range > 0):
            raise L2SError(f"sensor model: max_range must be positive, got {self.max_range}")

    @property
    def log_hit(self) -> np.float32:
        return np.float32(logit(self.p_hit))

    @property
    def log_miss(self) -> np.float32:
        return np.float32(logit(self.p_miss))

    @property
    def log_min(self) -> np.float32:
        return np.float32(logit(self.clamp_min))

    @property
    def log_max(self) -> np.float32:
        return np.float32(logit(self.clamp_max))

    @property
    def log_free_below(self) -> np.float32:
        return np.float32(logit(self.free_below))

    @property
    def log_occupied_above(self) -> np.float32:
        return np.float32(logit(self.occupied_above))

    def uncertainty_table(self, max_count: int) -> np.ndarray:
        """u = exp(-eta n) for n = 0..max_count, float64."""
        return np.exp(-self.eta * np.arange(max_count + 1, dtype=np.float64))
