"""Confidence intervals over starts: percentile bootstrap, paired differences, starts needed.

Every interval is a 95 % percentile bootstrap over the episodes (starts) of a cell, with
``RESAMPLES`` resamples from a fixed seed, so the same results give the same intervals. Paired
statistics resample whole starts (a utility's and the oracle's run from the same start stay
together). ``starts_needed`` is the normal-approximation sample size at which a 95 % interval
of a mean difference with the measured standard deviation no longer contains 0:
n = ceil((1.96 sd / |d|)^2).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

CONFIDENCE = 0.95
RESAMPLES = 4000
SEED = 0
Z_95 = 1.959963984540054


def bootstrap_ci(rows, statistic: Callable[[np.ndarray], float] | None = None) -> tuple[float, float] | None:
    """95 % percentile interval of ``statistic`` (default: the mean of a 1-D sample) over resampled
    rows; rows [n] or [n, k] (paired columns). None for fewer than 2 rows."""
    rows = np.asarray(rows, dtype=np.float64)
    if len(rows) < 2:
        return None
    rng = np.random.default_rng(SEED)
    picks = rng.integers(0, len(rows), size=(RESAMPLES, len(rows)))
    if statistic is None:
        values = rows[picks].mean(axis=1)
    else:
        values = np.array([statistic(rows[pick]) for pick in picks])
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return None
    tail = 100.0 * (1.0 - CONFIDENCE) / 2.0
    low, high = np.percentile(values, [tail, 100.0 - tail])
    return float(low), float(high)


def ratio_of_means(pairs: np.ndarray) -> float:
    """sum(a) / sum(b) of paired rows [n, 2] (the paper's normalisation: mean / oracle mean)."""
    total = pairs[:, 1].sum()
    return float(pairs[:, 0].sum() / total) if total else math.nan


def mean_cell(values) -> dict:
    """Mean, std, episodes and the bootstrap interval of the mean of a sample."""
    values = np.asarray(values, dtype=np.float64)
    return {"mean": float(values.mean()) if len(values) else None,
            "std": float(values.std()) if len(values) else None,
            "ci95": bootstrap_ci(values), "episodes": int(len(values))}


def starts_needed(differences) -> int | None:
    """Starts at which a 95 % interval of the mean difference would exclude 0 at the measured
    standard deviation (None when the mean difference is 0)."""
    differences = np.asarray(differences, dtype=np.float64)
    mean, std = float(differences.mean()), float(differences.std(ddof=1)) if len(differences) > 1 else 0.0
    if mean == 0.0:
        return None
    return max(2, math.ceil((Z_95 * std / abs(mean)) ** 2))


def paired_difference(a, b) -> dict:
    """Mean of a - b over paired starts with its interval; ``resolved`` when the interval excludes 0."""
    differences = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    cell = mean_cell(differences)
    interval = cell["ci95"]
    cell["resolved"] = bool(interval is not None and (interval[0] > 0 or interval[1] < 0))
    cell["starts_needed"] = starts_needed(differences) if len(differences) > 1 else None
    return cell
