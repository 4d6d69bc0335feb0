"""Confidence intervals over starts: bootstrap intervals, paired differences, starts needed.

Every interval is a 95 % bootstrap over the episodes (starts) of a cell, with ``RESAMPLES``
resamples from a fixed seed, so the same results give the same intervals. A mean gets the
studentized (bootstrap-t) interval, which keeps close to its 95 % coverage with the few starts a
benchmark cell has (a percentile interval of 4 starts covers about 80 %); other statistics (the
paper's ratio of means) get the percentile interval. Paired statistics resample whole starts (a
utility's and the oracle's run from the same start stay together). ``starts_needed`` is the
smallest number of starts at which a t interval of a mean difference with the measured standard
deviation would exclude 0 (about (1.96 sd / |d|)^2 for large n).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
RESAMPLES = 4000
SEED = 0
TAIL = 100.0 * (1.0 - CONFIDENCE) / 2.0
MAX_STARTS_NEEDED = 1_000_000


def bootstrap_ci(rows, statistic: Callable[[np.ndarray], float] | None = None) -> tuple[float, float] | None:
    """95 % interval over resampled rows: of the mean of a 1-D sample (studentized, the default) or
    of ``statistic`` (percentile) of rows [n, k] (paired columns). None for fewer than 2 rows."""
    rows = np.asarray(rows, dtype=np.float64)
    if len(rows) < 2:
        return None
    picks = np.random.default_rng(SEED).integers(0, len(rows), size=(RESAMPLES, len(rows)))
    if statistic is not None:
        values = np.array([statistic(rows[pick]) for pick in picks])
        values = values[np.isfinite(values)]
        if len(values) == 0:
            return None
        low, high = np.percentile(values, [TAIL, 100.0 - TAIL])
        return float(low), float(high)
    mean, error = rows.mean(), rows.std(ddof=1) / math.sqrt(len(rows))
    if error == 0.0:
        return float(mean), float(mean)
    samples = rows[picks]
    errors = samples.std(axis=1, ddof=1) / math.sqrt(len(rows))
    keep = errors > 0
    pivots = (samples.mean(axis=1)[keep] - mean) / errors[keep]
    upper_pivot, lower_pivot = np.percentile(pivots, [100.0 - TAIL, TAIL])
    return float(mean - upper_pivot * error), float(mean - lower_pivot * error)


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
    """The fewest starts at which a 95 % t interval of the mean difference would exclude 0 at the
    measured mean and standard deviation (None when the mean is 0 or it would take more than
    ``MAX_STARTS_NEEDED``)."""
    differences = np.asarray(differences, dtype=np.float64)
    mean, std = float(differences.mean()), float(differences.std(ddof=1))
    if mean == 0.0:
        return None
    z = stats.norm.ppf(1.0 - TAIL / 100.0)
    starts = max(2, math.ceil((z * std / abs(mean)) ** 2))
    while starts <= MAX_STARTS_NEEDED:
        if stats.t.ppf(1.0 - TAIL / 100.0, starts - 1) * std / math.sqrt(starts) < abs(mean):
            return starts
        starts += 1
    return None


def paired_difference(a, b) -> dict:
    """Mean of a - b over paired starts with its interval; ``resolved`` when the interval excludes 0."""
    differences = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    cell = mean_cell(differences)
    interval = cell["ci95"]
    cell["resolved"] = bool(interval is not None and (interval[0] > 0 or interval[1] < 0))
    cell["starts_needed"] = starts_needed(differences) if len(differences) > 1 else None
    return cell
