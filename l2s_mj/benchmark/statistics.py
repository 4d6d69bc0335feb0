"""Confidence intervals over starts: bootstrap intervals, paired differences, starts needed.

Every interval is a 95 % bias-corrected and accelerated (BCa) bootstrap over the episodes
(starts) of a cell, ``RESAMPLES`` resamples from a fixed seed, so the same results give the same
intervals. BCa stays inside the range the resampled statistic can take (a studentized interval of
4 starts can run to absurd values) and covers better than the plain percentile interval; with as
few starts as a benchmark cell has, its coverage is still below 95 %, which ``starts_needed``
(from a t interval) makes visible. Paired statistics resample whole starts (a utility's and the
oracle's run from the same start stay together). ``starts_needed`` is the smallest number of
starts at which a t interval of a mean difference with the measured standard deviation would
exclude 0 (about (1.96 sd / |d|)^2 for large n).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
RESAMPLES = 4000
SEED = 0
MAX_STARTS_NEEDED = 1_000_000


def sample_mean(values, axis=-1):
    return np.mean(values, axis=axis)


def ratio_of_sums(numerator, denominator, axis=-1):
    """sum(a) / sum(b) over paired samples (the paper's normalisation: mean / oracle mean)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sum(numerator, axis=axis) / np.sum(denominator, axis=axis)


def bootstrap_ci(*samples, statistic=sample_mean) -> tuple[float, float] | None:
    """95 % BCa interval of ``statistic(*samples, axis=...)`` (default: the mean of one sample); several
    samples are paired, resampled start by start. None for fewer than 2 starts or no finite interval."""
    samples = tuple(np.asarray(sample, dtype=np.float64) for sample in samples)
    if len(samples[0]) < 2:
        return None
    point = float(statistic(*samples))
    keep = ~np.eye(len(samples[0]), dtype=bool)
    leave_one_out = np.array([statistic(*(sample[row] for sample in samples)) for row in keep])
    if np.allclose(leave_one_out, point, rtol=1e-12, atol=0.0):
        return (point, point) if math.isfinite(point) else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = stats.bootstrap(samples, statistic, n_resamples=RESAMPLES, confidence_level=CONFIDENCE,
                                 method="BCa", paired=True, vectorized=True, random_state=np.random.default_rng(SEED))
    low, high = result.confidence_interval
    if not (math.isfinite(low) and math.isfinite(high)):
        return None
    return float(low), float(high)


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
    tail = (1.0 - CONFIDENCE) / 2.0
    z = stats.norm.ppf(1.0 - tail)
    starts = max(2, math.ceil((z * std / abs(mean)) ** 2))
    while starts <= MAX_STARTS_NEEDED:
        if stats.t.ppf(1.0 - tail, starts - 1) * std / math.sqrt(starts) < abs(mean):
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


# Aggregates over scenes (Agarwal et al., "Deep RL at the Edge of the Statistical Precipice",
# NeurIPS 2021): a score per (scene, start), the scenes as strata. Their package is not used: these
# few lines are the definitions. Each takes its strata as arrays of shape [..., n_scene] so that one
# call evaluates every bootstrap resample.

def interquartile_mean(values, axis=-1):
    """Mean of the middle half: the lowest and highest ``floor(n / 4)`` values dropped (as
    ``scipy.stats.trim_mean(values, 0.25)``)."""
    ordered = np.sort(np.asarray(values, dtype=np.float64), axis=axis)
    count = ordered.shape[axis]
    cut = int(0.25 * count)
    return np.take(ordered, np.arange(cut, count - cut), axis=axis).mean(axis=axis)


def pooled_iqm(strata):
    """The interquartile mean of every stratum's scores together."""
    return interquartile_mean(np.concatenate(strata, axis=-1))


def probability_of_improvement(x_strata, y_strata):
    """P(X > Y): per stratum, the share of (x, y) pairs of its scores with x > y (ties count a half:
    the Mann-Whitney U statistic over |x| |y|), averaged over the strata."""
    shares = []
    for x, y in zip(x_strata, y_strata):
        x, y = np.asarray(x, dtype=np.float64)[..., :, None], np.asarray(y, dtype=np.float64)[..., None, :]
        shares.append(np.mean((x > y) + 0.5 * (x == y), axis=(-2, -1)))
    return np.mean(shares, axis=0)


def stratified_bootstrap_ci(statistic, *arms) -> tuple[float, float] | None:
    """95 % percentile interval of ``statistic(*arms)``, each arm a list of strata (a utility's
    per-start scores on each scene), every stratum of every arm resampled with replacement on its
    own, keeping its size (``RESAMPLES`` resamples, seed ``SEED``); None when no stratum has 2 values."""
    arms = [[np.asarray(stratum, dtype=np.float64) for stratum in arm] for arm in arms]
    if not any(len(stratum) > 1 for arm in arms for stratum in arm):
        return None
    rng = np.random.default_rng(SEED)
    resampled = [[stratum[rng.integers(0, len(stratum), (RESAMPLES, len(stratum)))] for stratum in arm] for arm in arms]
    values = np.asarray(statistic(*resampled))
    tail = 100 * (1.0 - CONFIDENCE) / 2.0
    return float(np.percentile(values, tail)), float(np.percentile(values, 100.0 - tail))


def performance_profile(strata, thresholds) -> np.ndarray:
    """The score distribution: for each threshold tau, the share of a stratum's scores above tau,
    averaged over the strata (each scene weighs the same, whatever its number of starts)."""
    thresholds = np.asarray(thresholds, dtype=np.float64)
    return np.mean([np.mean(np.asarray(stratum, dtype=np.float64)[None, :] > thresholds[:, None], axis=1)
                    for stratum in strata], axis=0)
