"""Confidence intervals of the effect sizes: percentile bootstrap over participants.

A participant is the unit of a within-subject study, so a resample draws participants with
replacement and keeps each one's values in every condition together (Efron & Tibshirani 1993,
*An Introduction to the Bootstrap*, ch. 13, percentile interval). Every resample recomputes the
effect size exactly as :mod:`analysis.stats` does (Kendall's W from R's tie-corrected Friedman
statistic, Rosenthal's r and the matched-pairs rank-biserial correlation of the signed-rank test);
the computation is vectorised over resamples. Resamples on which an effect size is undefined (all
differences zero) are left out of its interval.

Small samples make percentile intervals of W optimistic (a resample that repeats participants
agrees with itself), and an effect that is unanimous in the sample (rbc = 1) gives the
degenerate interval [1, 1]: the interval describes the sample's variability, not more.
"""

from __future__ import annotations

import numpy as np
from scipy import stats as _sps

from analysis.stats import friedman_statistic, within_ranks

RESAMPLES = 4000
LEVEL = 0.95
METHOD = f"percentile bootstrap over participants, {RESAMPLES} resamples"


def resample_indices(n: int, rng: np.random.Generator, resamples: int = RESAMPLES) -> np.ndarray:
    """(resamples, n) participant indices drawn with replacement."""
    return rng.integers(0, n, size=(resamples, n))


def kendall_w(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Kendall's W of every resample of the rows of an (n participants, k conditions) array."""
    n, k = values.shape
    ranks, ties = within_ranks(values)  # ranks within a participant do not change on resampling
    chi2 = friedman_statistic(ranks[idx].sum(axis=1), n, k, ties[idx].sum(axis=1))
    return chi2 / (n * (k - 1))


def signed_rank_effects(d: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rosenthal's r and the rank-biserial correlation of every resample of the paired
    differences ``d`` (as :func:`analysis.stats.wilcoxon`: zeros dropped, average ranks, the
    continuity-corrected, tie-corrected z, r = |z| / sqrt(pairs))."""
    n = d.size
    sample = d[idx]
    absolute = np.abs(sample)
    nonzero = sample != 0
    m = nonzero.sum(axis=1)
    # zeros tie at the bottom, so dropping them lowers every other rank by their number
    ranks = _sps.rankdata(absolute, axis=1) - (n - m)[:, None]
    v_plus = np.where(sample > 0, ranks, 0.0).sum(axis=1)
    v_minus = np.where(sample < 0, ranks, 0.0).sum(axis=1)
    t = (
        _sps.rankdata(absolute, method="max", axis=1)
        - _sps.rankdata(absolute, method="min", axis=1)
        + 1
    )
    tie_sum = np.where(nonzero, t**2 - 1, 0.0).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = np.sqrt(m * (m + 1) * (2 * m + 1) / 24 - tie_sum / 48)
        dev = v_plus - m * (m + 1) / 4
        z = np.where(sigma > 0, (dev - np.sign(dev) * 0.5) / sigma, np.nan)
        rbc = (v_plus - v_minus) / (v_plus + v_minus)
    return np.abs(z) / np.sqrt(n), rbc


def interval(samples: np.ndarray) -> dict[str, float]:
    """The percentile interval of the defined resamples: ``{"low": ..., "high": ...}``."""
    ok = samples[np.isfinite(samples)]
    if ok.size == 0:
        return {"low": float("nan"), "high": float("nan")}
    tail = (1 - LEVEL) / 2
    low, high = np.quantile(ok, [tail, 1 - tail])
    return {"low": float(low), "high": float(high)}
