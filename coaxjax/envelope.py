"""Gust-tolerance envelope by search: the largest intensity I* at which P(metric <= threshold)
>= q, found by root-finding on the intensity with common random numbers, with a CI.

Each of N realisations (fixed noise: common random numbers) has a tolerated intensity
T_i = sup{I : realisation i passes at I} (passes: not failed and metric <= threshold). The
rollout takes one intensity per lane, so all T_i are found at once by bisection, one batch per
halving of the brackets. If each realisation's metric grows with the intensity (true for the
linear filters' wind, which scales with sigma, as long as the closed loop's response grows with
its input; docs/rare_events.md), realisation i passes at I exactly when I <= T_i, so

  F(I) = P(pass at I) = P(T >= I),   I* = sup{I : F(I) >= q} = the (1 - q) quantile of T,

estimated by the order statistic T_(N - ceil(qN) + 1) (the largest I that at least ceil(qN)
realisations tolerate), with the distribution-free 95 % CI of a quantile from order statistics
(the binomial count of T_i below the quantile; e.g. Hahn & Meeker, "Statistical Intervals",
1991, section 5.2). Realisations that pass at the bracket's top `high` are censored there:
T_i >= high; if the estimate or a CI end reaches `high`, it is reported as "at least".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from scipy import stats


class Envelope(NamedTuple):
    """tolerated_intensity: the estimate of I*; ci: (low, high) 95 %; at_least: the estimate is
    the bracket's top (the search found no limit below it); ci_high_at_least: the CI's upper
    end is censored there; tolerated: (N,) per-realisation T_i (high where censored);
    simulations: realisations flown (N per bisection step, plus the two bracket checks);
    high: the bracket's top [m/s]."""

    tolerated_intensity: float
    ci: tuple[float, float]
    at_least: bool
    ci_high_at_least: bool
    tolerated: np.ndarray
    simulations: int
    high: float


def tolerated_intensities(
    passes: Callable[[np.ndarray], np.ndarray],
    n: int,
    high: float,
    *,
    low: float = 0.0,
    steps: int = 12,
    progress: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, int]:
    """(T (n,), simulations): each realisation's largest passing intensity in [low, high] by
    per-lane bisection to (high - low) / 2^steps. passes(I (n,)) -> (n,) bool flies realisation
    i at intensity I_i (the same noise at every call). A realisation failing at `low` gets low,
    one passing at `high` gets high (censored)."""
    ok_low = np.asarray(passes(np.full(n, low)), bool)
    ok_high = np.asarray(passes(np.full(n, high)), bool)
    sims = 2 * n
    for k in (n, n):
        progress and progress(k)
    lo, hi = np.full(n, low), np.full(n, high)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        ok = np.asarray(passes(mid), bool)
        sims += n
        progress and progress(n)
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    t = np.where(ok_high, high, np.where(ok_low, lo, low))
    return t, sims


def quantile_ci(sorted_values: np.ndarray, p: float, level: float = 0.95) -> tuple[int, int]:
    """1-based order-statistic ranks (l, u) with P(X_(l) <= x_p <= X_(u)) >= level for the
    p quantile x_p of a continuous distribution: the number of the N values below x_p is
    Binomial(N, p) (distribution-free)."""
    n = len(sorted_values)
    a = (1.0 - level) / 2.0
    lo = int(stats.binom.ppf(a, n, p))  # P(B < lo) <= a
    hi = int(stats.binom.ppf(1.0 - a, n, p)) + 1
    return max(1, lo), min(n, hi)


def envelope_from_tolerated(t: np.ndarray, q: float, high: float, sims: int = 0) -> Envelope:
    """I* and its CI from the per-realisation tolerated intensities t (module docstring)."""
    s = np.sort(np.asarray(t, float))
    n = len(s)
    k = math.ceil(q * n - 1e-9)  # at least k realisations must tolerate I*
    est = float(s[n - k])  # T_(n - k + 1), 1-based
    lo_rank, hi_rank = quantile_ci(s, 1.0 - q)
    ci = (float(s[lo_rank - 1]), float(s[hi_rank - 1]))
    return Envelope(est, ci, est >= high, ci[1] >= high, np.asarray(t, float), sims, float(high))


def search_envelope(
    passes: Callable[[np.ndarray], np.ndarray],
    n: int,
    q: float,
    high: float,
    *,
    low: float = 0.0,
    steps: int = 12,
    progress: Callable[[int], None] | None = None,
) -> Envelope:
    """The envelope of `passes` (see `tolerated_intensities`) at probability q."""
    t, sims = tolerated_intensities(passes, n, high, low=low, steps=steps, progress=progress)
    return envelope_from_tolerated(t, q, high, sims)


def envelope_dict(env: Envelope) -> dict[str, Any]:
    """The summary.json fields of an envelope."""
    return {
        "tolerated_intensity": env.tolerated_intensity,
        "ci": list(env.ci),
        "at_least": bool(env.at_least),
        "ci_high_at_least": bool(env.ci_high_at_least),
        "simulations": int(env.simulations),
        "search_high": env.high,
        "censored_fraction": float(np.mean(env.tolerated >= env.high)),  # T_i >= high
    }
