"""The inverse sensor model (OctoMap-style log-odds) and the observation-count uncertainty."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from l2s_mj.errors import L2SError


def logit(p: float) -> float:
    return float(np.log(p / (1.0 - p)))


def _log_odds(field: str) -> property:
    """A read-only float32 log-odds of the probability ``field``."""
    return property(lambda self: np.float32(logit(getattr(self, field))), doc=f"log-odds of ``{field}`` (float32)")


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

    log_hit = _log_odds("p_hit")
    log_miss = _log_odds("p_miss")
    log_min = _log_odds("clamp_min")
    log_max = _log_odds("clamp_max")
    log_free_below = _log_odds("free_below")
    log_occupied_above = _log_odds("occupied_above")

    def uncertainty_table(self, max_count: int) -> np.ndarray:
        """u = exp(-eta n) for n = 0..max_count, float64."""
        return np.exp(-self.eta * np.arange(max_count + 1, dtype=np.float64))
