"""The statistics of chapter 2's results, shared by the library (:mod:`jaxprior.reward.kl_reward`'s separation,
:mod:`jaxprior.reward.experiment`'s Table 2.6 and direction checks) and the scripts under ``scripts/ch2/``:
ranks, ROC AUC (Mann-Whitney U), Spearman's rank correlation, the percentile bootstrap, the Student-t interval
of a mean over seeds, Welch's interval of a difference of means, and the distance of a value to a range.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "average_ranks",
    "roc_auc",
    "spearman",
    "bootstrap_ci",
    "t_interval",
    "welch_interval",
    "distance_to_range",
]


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, tied values sharing their mean rank."""
    x = np.asarray(x, np.float64)
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x), np.float64)
    sorted_x = x[order]
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and sorted_x[j + 1] == sorted_x[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return ranks


def roc_auc(scores: Sequence[float], labels: Sequence[bool]) -> float:
    """Area under the ROC curve = P(score of a random positive > score of a random negative), ties ½.

    Computed as the Mann-Whitney U statistic from average ranks. Needs at least one positive and one
    negative label.
    """
    s = np.asarray(scores, np.float64)
    y = np.asarray(labels, bool)
    if s.shape != y.shape or s.ndim != 1:
        raise ValueError(f"roc_auc: scores and labels must be 1-D of equal length, got {s.shape} and {y.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("roc_auc: scores contain NaN/inf")
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"roc_auc: need positives and negatives, got {n_pos} positive and {n_neg} negative labels")
    ranks = average_ranks(s)
    u = ranks[y].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman rank correlation (Pearson correlation of average ranks); 0 when a side is constant."""
    rx, ry = average_ranks(np.asarray(x)), average_ranks(np.asarray(y))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    denom = np.sqrt((rx**2).sum() * (ry**2).sum())
    return float((rx * ry).sum() / denom) if denom > 0 else 0.0


def bootstrap_ci(stat, *samples: np.ndarray, n: int = 1000, seed: int = 0, level: float = 0.95) -> list[float]:
    """Percentile bootstrap interval ``[lo, hi]`` of ``stat(*samples)``.

    Each sample array is resampled with replacement on its own (a stratified bootstrap when the samples
    are the two classes; pass one array of row indices to resample pairs together). ``n`` resamples.
    """
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(n):
        values.append(stat(*(np.asarray(x)[rng.integers(0, len(x), len(x))] for x in samples)))
    lo, hi = np.quantile(values, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return [float(lo), float(hi)]


def t_interval(values) -> tuple[float, float, float]:
    """Mean and the 95 % Student-t interval ``(mean, lo, hi)`` over seeds (``lo = hi = mean`` for one seed)."""
    from scipy import stats

    v = np.asarray(values, np.float64)
    m = float(v.mean())
    if len(v) < 2:
        return m, m, m
    half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
    return m, m - half, m + half


def welch_interval(a, b) -> tuple[float, float, float]:
    """``mean(a) − mean(b)`` and its 95 % Welch interval ``(diff, lo, hi)`` (Welch 1947: unequal variances,
    Welch–Satterthwaite degrees of freedom). ``lo = hi = diff`` when either side has one value or both have
    no spread."""
    from scipy import stats

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    diff = float(a.mean() - b.mean())
    if len(a) < 2 or len(b) < 2:
        return diff, diff, diff
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    if va + vb == 0:
        return diff, diff, diff
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = float(stats.t.ppf(0.975, dof) * np.sqrt(va + vb))
    return diff, diff - half, diff + half


def distance_to_range(values, lo: float, hi: float) -> np.ndarray:
    """Each value's distance to ``[lo, hi]``: 0 inside it, else to the nearer end."""
    v = np.asarray(values, np.float64)
    return np.maximum(0.0, np.maximum(lo - v, v - hi))
