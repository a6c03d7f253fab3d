"""Statistics across realisations: summaries with bootstrap confidence intervals, failure
rates with binomial intervals, and paired comparisons (common random numbers).

Every function takes plain numpy arrays of per-realisation values; failed realisations are
excluded from location statistics by the `failed` mask and counted in the failure rate.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy import stats as sps

SUMMARY_FIELDS = (
    "n",
    "n_failed",
    "failure_rate",
    "mean",
    "median",
    "p5",
    "p95",
    "ci_low",
    "ci_high",
)


def bootstrap_ci(
    x: np.ndarray,
    statistic: Callable[[np.ndarray], Any] = np.mean,
    *,
    level: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` (applied along axis 1 of the resamples).

    Deterministic for a given seed. Returns (nan, nan) for fewer than 2 values.
    """
    x = np.asarray(x, dtype=float)
    if x.size < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    boots = statistic(x[idx], axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(boots, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k / n."""
    if n == 0:
        return float("nan"), float("nan")
    z = sps.norm.ppf(0.5 + level / 2.0)
    p = k / n
    denom = 1.0 + z**2 / n
    center = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return float(max(0.0, center - half)), float(min(1.0, center + half))


def summarize(
    values: np.ndarray,
    failed: np.ndarray | None = None,
    *,
    level: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, float]:
    """mean, median, p5, p95 and a bootstrap CI of the mean over the non-failed realisations,
    plus the failure rate. Non-finite values count as failed."""
    v = np.asarray(values, dtype=float).ravel()
    bad = ~np.isfinite(v)
    if failed is not None:
        bad |= np.asarray(failed, dtype=bool).ravel()
    ok = v[~bad]
    n = v.size
    out = {"n": int(n), "n_failed": int(bad.sum()), "failure_rate": float(bad.mean()) if n else 0.0}
    if ok.size:
        out |= {
            "mean": float(ok.mean()),
            "median": float(np.median(ok)),
            "p5": float(np.quantile(ok, 0.05)),
            "p95": float(np.quantile(ok, 0.95)),
        }
    else:
        out |= {k: float("nan") for k in ("mean", "median", "p5", "p95")}
    out["ci_low"], out["ci_high"] = bootstrap_ci(ok, level=level, n_boot=n_boot, seed=seed)
    return out
