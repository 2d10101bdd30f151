"""Confidence statements for the studies: a bound on a rare event's probability, and CIs across seeds.

- :func:`upper_bound` is the exact (Clopper-Pearson) one-sided upper confidence bound on
  a per-episode probability after ``k`` events in ``n`` independent episodes: with
  ``k = 0`` it is ``1 - (1 - conf)^(1/n)``, about ``3/n`` at 95% (the "rule of three").
- :func:`proportion_ci` is the exact two-sided interval on such a probability;
- :func:`bootstrap_ci` is the percentile bootstrap of the mean over seeds (Efron and
  Tibshirani 1993), the statement rliable (Agarwal et al. 2021) recommends over a
  single seed's figure; with few seeds it is wide, which is the point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.stats import beta  # scipy comes with cvxpy, a core dependency


def upper_bound(k: int, n: int, conf: float = 0.95) -> float:
    """Exact one-sided ``conf`` upper bound on p after ``k`` events in ``n`` Bernoulli(p) trials."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise ValueError(f"n must be a positive int, got {n!r}")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k <= n:
        raise ValueError(f"k must be an int in [0, n={n}], got {k!r}")
    if not 0.0 < conf < 1.0:
        raise ValueError(f"conf must be in (0, 1), got {conf!r}")
    if k == n:
        return 1.0
    if k == 0:
        return -math.expm1(math.log1p(-conf) / n)
    return float(beta.ppf(conf, k + 1, n - k))


def proportion_ci(k: int, n: int, conf: float = 0.95) -> tuple[float, float]:
    """Exact two-sided ``conf`` interval ``(lo, hi)`` on p after ``k`` events in ``n`` Bernoulli(p) trials
    (Clopper-Pearson: each side at ``(1 - conf) / 2``)."""
    upper_bound(k, n, conf)  # checks the arguments
    tail = (1.0 - conf) / 2.0
    lo = 0.0 if k == 0 else float(beta.ppf(tail, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1.0 - tail, k + 1, n - k))
    return lo, hi


def bootstrap_ci(values: Sequence[float], conf: float = 0.95, resamples: int = 10_000,
                 seed: int = 0) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the mean of ``values`` and its percentile-bootstrap ``conf`` interval.

    NaN values (a seed whose agent never docked has no time to dock) are an error: drop
    them explicitly and say so, rather than let them vanish here.
    """
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"values must be a non-empty 1-D sequence, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"values must be finite, got {x.tolist()}")
    if not 0.0 < conf < 1.0:
        raise ValueError(f"conf must be in (0, 1), got {conf!r}")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - conf) / 2, (1 + conf) / 2])
    return float(x.mean()), float(lo), float(hi)
