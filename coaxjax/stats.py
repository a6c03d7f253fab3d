"""Statistics across realisations: summaries with bootstrap confidence intervals, failure
rates with binomial intervals, and comparisons between controllers on common random numbers.

Every function takes plain numpy arrays of per-realisation values. Conventions:

* Lower is better for every metric (errors, efforts, chattering), so a negative paired
  difference ``a - b`` means controller ``a`` did better than ``b`` on that gust.
* Paired comparisons use common random numbers: entry ``i`` of every controller's array was
  produced by the same gust realisation (same key, docs/statistics.md section 1), so
  differences are taken realisation by realisation.
* Failed realisations (``failed`` mask, or a non-finite value) never enter a location
  statistic. Two-sample paired functions DROP every pair in which either side failed and
  report how many they dropped (``n_dropped``); the failures themselves are compared with
  :func:`failure_rate` and :func:`mcnemar_exact`. Rank tests over all controllers
  (:func:`block_ranks`, :func:`friedman`) either drop the whole block (``on_failed="drop"``)
  or rank a failed realisation as worse than any finite value (``on_failed="worst"``).

The methods and their references are described in docs/statistics.md.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable, Sequence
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

ON_FAILED = ("drop", "worst")
BOOTSTRAP_METHODS = ("percentile", "bca")
BINOMIAL_METHODS = ("wilson", "clopper-pearson")


def bootstrap_ci(
    x: np.ndarray,
    statistic: Callable[[np.ndarray], Any] = np.mean,
    *,
    level: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
    method: str = "percentile",
) -> tuple[float, float]:
    """Bootstrap interval of `statistic` (called as ``statistic(samples, axis=1)`` on an
    (n_boot, n) array of resamples) over the 1-D sample `x`.

    method "percentile" (Efron and Tibshirani 1993, ch. 13) or "bca" (bias-corrected and
    accelerated, ibid. ch. 14, via scipy.stats.bootstrap). Deterministic for a given seed.
    Returns (nan, nan) for fewer than 2 values and (v, v) when all values equal v.
    """
    if method not in BOOTSTRAP_METHODS:
        raise ValueError(f"method must be one of {BOOTSTRAP_METHODS}, not {method!r}")
    x = np.asarray(x, dtype=float).ravel()
    if x.size < 2:
        return float("nan"), float("nan")
    if np.all(x == x[0]):
        v = float(statistic(x[None, :], axis=1)[0])
        return v, v
    if method == "bca":
        res = sps.bootstrap(
            (x,),
            lambda s, axis: statistic(s, axis=axis),
            n_resamples=n_boot,
            confidence_level=level,
            method="BCa",
            rng=np.random.default_rng(seed),
        )
        return float(res.confidence_interval.low), float(res.confidence_interval.high)
    idx = _resample_indices(seed, x.size, n_boot)
    boots = statistic(x[idx], axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(boots, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


@functools.lru_cache(maxsize=4)
def _resample_indices(seed: int, n: int, n_boot: int) -> np.ndarray:
    """(n_boot, n) resampling indices of the percentile bootstrap: default_rng(seed).integers,
    the same for every sample of size n, so computed once (a sweep summary bootstraps hundreds
    of cells of equal size with one seed; drawing them was half the time). Read-only."""
    idx = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
    idx.flags.writeable = False
    return idx


def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k / n (Wilson 1927; Agresti and
    Coull 1998, eq. 2)."""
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


# ----------------------------------------------------------------------------- failures


def failure_mask(values: np.ndarray, failed: np.ndarray | None = None) -> np.ndarray:
    """Boolean mask, same shape as `values`: True where the realisation failed (flagged in
    `failed`, or its value is not finite)."""
    v = np.asarray(values, dtype=float)
    bad = ~np.isfinite(v)
    if failed is not None:
        bad = bad | np.broadcast_to(np.asarray(failed, dtype=bool), v.shape)
    return bad


def failure_rate(
    failed: np.ndarray, *, level: float = 0.95, method: str = "wilson"
) -> dict[str, Any]:
    """Failure rate k/n of a (n,) boolean array with a binomial confidence interval.

    method "wilson" (score interval, :func:`wilson_interval`) or "clopper-pearson" (exact,
    via scipy.stats.binomtest). Returns {k, n, rate, ci_low, ci_high, method}; NaN for n = 0.
    """
    if method not in BINOMIAL_METHODS:
        raise ValueError(f"method must be one of {BINOMIAL_METHODS}, not {method!r}")
    f = np.asarray(failed, dtype=bool).ravel()
    k, n = int(f.sum()), int(f.size)
    out: dict[str, Any] = {"k": k, "n": n, "rate": k / n if n else float("nan"), "method": method}
    if n == 0:
        lo = hi = float("nan")
    elif method == "wilson":
        lo, hi = wilson_interval(k, n, level)
    else:
        ci = sps.binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
        lo, hi = float(ci.low), float(ci.high)
    out["ci_low"], out["ci_high"] = lo, hi
    return out


def mcnemar_exact(failed_a: np.ndarray, failed_b: np.ndarray) -> dict[str, Any]:
    """Exact McNemar test on paired failure flags (same realisations for a and b).

    b = #(a failed, b did not), c = #(b failed, a did not); under H0 (equal failure
    probability) b ~ Binomial(b + c, 1/2) (McNemar 1947; the exact form: Fagerland et al.
    2013). Returns {a_only, b_only, both, pvalue}; pvalue 1 when there is no discordant pair.
    """
    fa = np.asarray(failed_a, dtype=bool).ravel()
    fb = np.asarray(failed_b, dtype=bool).ravel()
    if fa.shape != fb.shape:
        raise ValueError(f"paired arrays differ in shape: {fa.shape} vs {fb.shape}")
    b, c = int((fa & ~fb).sum()), int((~fa & fb).sum())
    p = 1.0 if b + c == 0 else float(sps.binomtest(b, b + c, 0.5).pvalue)
    return {"a_only": b, "b_only": c, "both": int((fa & fb).sum()), "pvalue": p}


# ---------------------------------------------------------------------- paired comparisons


def valid_pairs(
    a: np.ndarray,
    b: np.ndarray,
    failed_a: np.ndarray | None = None,
    failed_b: np.ndarray | None = None,
) -> np.ndarray:
    """(n,) boolean mask of the realisations where neither a nor b failed (both finite)."""
    a = np.asarray(a, dtype=float).ravel()
    b = np.asarray(b, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired arrays differ in shape: {a.shape} vs {b.shape}")
    fa = None if failed_a is None else np.asarray(failed_a, bool).ravel()
    fb = None if failed_b is None else np.asarray(failed_b, bool).ravel()
    return ~failure_mask(a, fa) & ~failure_mask(b, fb)


def _pairs(a, b, failed_a, failed_b) -> tuple[np.ndarray, np.ndarray, int]:
    ok = valid_pairs(a, b, failed_a, failed_b)
    a = np.asarray(a, dtype=float).ravel()
    b = np.asarray(b, dtype=float).ravel()
    return a[ok], b[ok], int((~ok).sum())


def _signed_ranks(d: np.ndarray) -> tuple[float, float, int]:
    """(R+, R-, n_nonzero): sums of the average ranks of |d| over the non-zero differences,
    split by sign (zeros dropped: Wilcoxon's zero_method)."""
    d = d[d != 0]
    if d.size == 0:
        return 0.0, 0.0, 0
    r = sps.rankdata(np.abs(d))
    return float(r[d > 0].sum()), float(r[d < 0].sum()), int(d.size)


def rank_biserial(
    a: np.ndarray,
    b: np.ndarray,
    failed_a: np.ndarray | None = None,
    failed_b: np.ndarray | None = None,
) -> float:
    """Matched-pairs rank-biserial correlation of d = a - b (Kerby 2014, "simple difference
    formula"): r = (R+ - R-) / (R+ + R-), zeros dropped, failed pairs dropped.

    In [-1, 1]; -1 means a is lower (better) on every pair with a non-zero difference.
    0 when every difference is zero; NaN when no valid pair is left.
    """
    x, y, _ = _pairs(a, b, failed_a, failed_b)
    if x.size == 0:
        return float("nan")
    rp, rm, nz = _signed_ranks(x - y)
    return 0.0 if nz == 0 else (rp - rm) / (rp + rm)


def paired_superiority(
    a: np.ndarray,
    b: np.ndarray,
    failed_a: np.ndarray | None = None,
    failed_b: np.ndarray | None = None,
) -> float:
    """Share of the valid pairs on which a did better (lower) than b, ties counting 1/2: the
    probability of superiority for paired data (Grissom and Kim 2012). NaN if no pair."""
    x, y, _ = _pairs(a, b, failed_a, failed_b)
    if x.size == 0:
        return float("nan")
    return float(np.mean(x < y) + 0.5 * np.mean(x == y))


def cliffs_delta(x: np.ndarray, y: np.ndarray) -> float:
    """Cliff's delta (Cliff 1993) of two independent samples: P(X > Y) - P(X < Y) over all
    (x_i, y_j) pairs; non-finite values are dropped from each sample. In [-1, 1]; negative
    means x tends to be lower (better). Equals 2 U / (n_x n_y) - 1 with U the Mann-Whitney
    statistic of x."""
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if x.size == 0 or y.size == 0:
        return float("nan")
    ys = np.sort(y)
    greater = np.searchsorted(ys, x, side="left").sum()  # #(y < x_i)
    less = (ys.size - np.searchsorted(ys, x, side="right")).sum()  # #(y > x_i)
    return float((greater - less) / (x.size * y.size))


def wilcoxon_signed_rank(
    a: np.ndarray,
    b: np.ndarray,
    failed_a: np.ndarray | None = None,
    failed_b: np.ndarray | None = None,
    *,
    alternative: str = "two-sided",
) -> dict[str, Any]:
    """Wilcoxon signed-rank test of d = a - b on the paired realisations (scipy.stats.wilcoxon,
    zero differences dropped, exact distribution for small n without ties, normal
    approximation otherwise). Pairs where either side failed are dropped (`n_dropped`).

    Returns {n_pairs, n_dropped, n_zero, r_plus, r_minus, pvalue, rank_biserial}; pvalue 1
    when every difference is zero (no evidence either way), NaN when no valid pair is left.
    """
    x, y, dropped = _pairs(a, b, failed_a, failed_b)
    d = x - y
    rp, rm, nz = _signed_ranks(d)
    out: dict[str, Any] = {
        "n_pairs": int(d.size),
        "n_dropped": dropped,
        "n_zero": int(d.size - nz),
        "r_plus": rp,
        "r_minus": rm,
    }
    if d.size == 0:
        p, r = float("nan"), float("nan")
    elif nz == 0:
        p, r = 1.0, 0.0
    else:
        p = float(sps.wilcoxon(d, zero_method="wilcox", alternative=alternative).pvalue)
        r = (rp - rm) / (rp + rm)
    out["pvalue"], out["rank_biserial"] = p, r
    return out


def paired_difference(
    a: np.ndarray,
    b: np.ndarray,
    failed_a: np.ndarray | None = None,
    failed_b: np.ndarray | None = None,
    *,
    level: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
    method: str = "percentile",
) -> dict[str, Any]:
    """Paired comparison of a and b on the same realisations (common random numbers).

    d = a - b over the pairs where neither failed (`n_dropped` pairs removed). Returns
    {n_pairs, n_dropped, mean_a, mean_b, mean_diff, median_diff, ci_low, ci_high (bootstrap
    CI of the mean difference, resampling pairs), d_z (mean / sd of d, Cohen 1988),
    superiority (share of pairs where a < b), rank_biserial, pvalue (Wilcoxon)}.
    """
    x, y, dropped = _pairs(a, b, failed_a, failed_b)
    d = x - y
    nan = float("nan")
    out: dict[str, Any] = {"n_pairs": int(d.size), "n_dropped": dropped}
    if d.size:
        sd = float(np.std(d, ddof=1)) if d.size > 1 else nan
        out |= {
            "mean_a": float(x.mean()),
            "mean_b": float(y.mean()),
            "mean_diff": float(d.mean()),
            "median_diff": float(np.median(d)),
            "d_z": float(d.mean() / sd) if sd > 0 else (0.0 if d.mean() == 0 else nan),
        }
    else:
        out |= dict.fromkeys(("mean_a", "mean_b", "mean_diff", "median_diff", "d_z"), nan)
    out["ci_low"], out["ci_high"] = bootstrap_ci(d, level=level, n_boot=n_boot, seed=seed,
                                                 method=method)  # fmt: skip
    w = wilcoxon_signed_rank(x, y)
    out["superiority"] = paired_superiority(x, y)
    out["rank_biserial"] = w["rank_biserial"]
    out["pvalue"] = w["pvalue"]
    return out


# ------------------------------------------------------------------ multiple comparisons


def holm(pvalues: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm (1979) step-down adjusted p-values, same shape and order as `pvalues`.

    With the m finite p-values sorted ascending, p_adj(i) = max_{j <= i} min(1, (m - j + 1)
    p(j)); rejecting where p_adj <= alpha controls the family-wise error rate at alpha.
    NaN p-values stay NaN and do not count in m.
    """
    p = np.asarray(pvalues, dtype=float)
    flat = p.ravel()
    out = np.full(flat.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(flat))
    m = ok.size
    if m:
        order = ok[np.argsort(flat[ok], kind="stable")]
        scaled = np.minimum(1.0, (m - np.arange(m)) * flat[order])
        out[order] = np.maximum.accumulate(scaled)
    return out.reshape(p.shape)


def block_ranks(
    values: np.ndarray, failed: np.ndarray | None = None, *, on_failed: str = "drop"
) -> tuple[np.ndarray, np.ndarray]:
    """Ranks of k treatments within each of n blocks: values (k, n) -> (ranks (k, n_used),
    used (n,) bool). Rank 1 is the lowest (best) value; ties get average ranks.

    on_failed "drop": blocks (realisations) in which any treatment failed are removed;
    "worst": a failed entry ranks below every finite value of its block (failed entries of a
    block tie with each other).
    """
    if on_failed not in ON_FAILED:
        raise ValueError(f"on_failed must be one of {ON_FAILED}, not {on_failed!r}")
    v = np.asarray(values, dtype=float)
    if v.ndim != 2:
        raise ValueError(f"values must be (treatments, blocks), got shape {v.shape}")
    bad = failure_mask(v, failed)
    if on_failed == "drop":
        used = ~bad.any(axis=0)
        return sps.rankdata(v[:, used], axis=0), used
    used = np.ones(v.shape[1], dtype=bool)
    return sps.rankdata(np.where(bad, np.inf, v), axis=0), used


def _friedman_statistic(ranks: np.ndarray) -> float:
    """Tie-corrected Friedman chi-square from within-block ranks (k, n) (Conover 1999, section 5.8,
    in its chi-square form): 12 n sum_j (Rbar_j - (k+1)/2)^2 / (k(k+1) - C),
    C = sum_blocks sum_ties (t^3 - t) / (n (k - 1))."""
    k, n = ranks.shape
    rbar = ranks.mean(axis=1)
    ties = 0.0
    for col in ranks.T:
        _, t = np.unique(col, return_counts=True)
        ties += float(np.sum(t**3 - t))
    denom = k * (k + 1) - ties / (n * (k - 1))
    if denom <= 0:  # every block is one big tie: no information
        return 0.0
    return float(12.0 * n * np.sum((rbar - (k + 1) / 2.0) ** 2) / denom)


def friedman(
    values: np.ndarray, failed: np.ndarray | None = None, *, on_failed: str = "drop"
) -> dict[str, Any]:
    """Friedman (1937) rank test that k >= 2 treatments (rows of values (k, n)) have the same
    distribution, blocks = realisations (columns).

    Returns {k, n_blocks, n_dropped, statistic (tie-corrected chi-square, k - 1 df), pvalue,
    mean_ranks (k,), kendall_w (= statistic / (n (k - 1)), Kendall and Babington Smith 1939),
    iman_davenport_f, iman_davenport_pvalue (F with (k-1, (k-1)(n-1)) df, Iman and Davenport
    1980, less conservative than the chi-square)}. See :func:`block_ranks` for `on_failed`.
    """
    ranks, used = block_ranks(values, failed, on_failed=on_failed)
    k, n = ranks.shape
    out: dict[str, Any] = {"k": int(k), "n_blocks": int(n), "n_dropped": int((~used).sum())}
    nan = float("nan")
    if k < 2 or n < 2:
        return out | {"statistic": nan, "pvalue": nan, "mean_ranks": np.full(k, nan),
                      "kendall_w": nan, "iman_davenport_f": nan,
                      "iman_davenport_pvalue": nan}  # fmt: skip
    chi2 = _friedman_statistic(ranks)
    w = chi2 / (n * (k - 1))
    if w < 1.0:
        f = (n - 1) * chi2 / (n * (k - 1) - chi2)
        pf = float(sps.f.sf(f, k - 1, (k - 1) * (n - 1)))
    else:  # perfect agreement: F is infinite
        f, pf = float("inf"), 0.0
    return out | {
        "statistic": chi2,
        "pvalue": float(sps.chi2.sf(chi2, k - 1)),
        "mean_ranks": ranks.mean(axis=1),
        "kendall_w": float(w),
        "iman_davenport_f": float(f),
        "iman_davenport_pvalue": pf,
    }


def critical_difference(k: int, n_blocks: int, *, level: float = 0.95) -> float:
    """Nemenyi critical difference of mean ranks (Demsar 2006):
    CD = q_alpha sqrt(k (k + 1) / (6 n)), q_alpha = studentized range quantile(level; k, inf)
    / sqrt(2). Two mean ranks further apart than CD differ at family-wise level 1 - level."""
    q = sps.studentized_range.ppf(level, k, np.inf) / np.sqrt(2.0)
    return float(q * np.sqrt(k * (k + 1) / (6.0 * n_blocks)))


def nemenyi(mean_ranks: np.ndarray, n_blocks: int, *, level: float = 0.95) -> dict[str, Any]:
    """Nemenyi post-hoc test after Friedman: all pairs of k mean ranks over n blocks.

    p_ij = P(Q_{k, inf} > sqrt(2) |R_i - R_j| / sqrt(k (k + 1) / (6 n))), Q the studentized
    range (Demsar 2006). Already corrected for the k(k-1)/2 comparisons.
    Returns {cd, pvalues (k, k), different (k, k) bool (|R_i - R_j| > cd)}.
    """
    r = np.asarray(mean_ranks, dtype=float)
    k = r.size
    se = np.sqrt(k * (k + 1) / (6.0 * n_blocks))
    z = np.abs(r[:, None] - r[None, :]) / se
    p = sps.studentized_range.sf(np.sqrt(2.0) * z, k, np.inf)
    p[np.arange(k), np.arange(k)] = 1.0
    cd = critical_difference(k, n_blocks, level=level)
    return {"cd": cd, "pvalues": p, "different": np.abs(r[:, None] - r[None, :]) > cd}


def pairwise_wilcoxon(
    values: np.ndarray,
    failed: np.ndarray | None = None,
    names: Sequence[str] | None = None,
    *,
    level: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """All k(k-1)/2 paired comparisons of the rows of values (k, n): :func:`paired_difference`
    (d = row a - row b, pairs with a failure on either side dropped) plus Holm-adjusted
    Wilcoxon p-values over the family (`p_holm`) and the exact McNemar test of the failures.
    """
    v = np.asarray(values, dtype=float)
    bad = failure_mask(v, failed)
    names = [str(i) for i in range(v.shape[0])] if names is None else list(names)
    rows = []
    for i, j in itertools.combinations(range(v.shape[0]), 2):
        r = paired_difference(v[i], v[j], bad[i], bad[j], level=level, n_boot=n_boot,
                              seed=seed)  # fmt: skip
        mc = mcnemar_exact(bad[i], bad[j])
        rows.append({"a": names[i], "b": names[j]} | r | {"failures_a_only": mc["a_only"],
                    "failures_b_only": mc["b_only"], "mcnemar_pvalue": mc["pvalue"]})  # fmt: skip
    adj = holm([r["pvalue"] for r in rows])
    for r, p in zip(rows, adj, strict=True):
        r["p_holm"] = float(p)
    return rows


def compare_controllers(
    values: np.ndarray,
    failed: np.ndarray | None = None,
    names: Sequence[str] | None = None,
    *,
    level: float = 0.95,
    on_failed: str = "worst",
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, Any]:
    """Everything the notebooks report for one (intensity, gain set) cell: values (k, n),
    k controllers on the same n realisations.

    Returns {names, deterministic (True when no controller's value varies across the
    realisations, e.g. zero gust intensity: the tests then say nothing about gusts), friedman
    (see :func:`friedman`, with `on_failed`), nemenyi (see :func:`nemenyi`), ranking (names
    sorted by mean rank, best first), pairs (see :func:`pairwise_wilcoxon`), failures
    (:func:`failure_rate` per controller, Wilson)}.
    """
    v = np.asarray(values, dtype=float)
    bad = failure_mask(v, failed)
    names = [str(i) for i in range(v.shape[0])] if names is None else list(names)
    fr = friedman(v, bad, on_failed=on_failed)
    nm = nemenyi(fr["mean_ranks"], fr["n_blocks"], level=level) if fr["n_blocks"] else None
    order = np.argsort(fr["mean_ranks"], kind="stable")
    constant = all(np.all(row[~b] == row[~b][0]) for row, b in zip(v, bad, strict=True)
                   if (~b).any())  # fmt: skip
    return {
        "names": names,
        "deterministic": bool(constant),
        "friedman": fr,
        "nemenyi": nm,
        "ranking": [names[i] for i in order],
        "pairs": pairwise_wilcoxon(v, bad, names, level=level, n_boot=n_boot, seed=seed),
        "failures": {nm_: failure_rate(bad[i], level=level) for i, nm_ in enumerate(names)},
    }


# ------------------------------------------------------------------- ranking stability


def kendall_w(scores: np.ndarray) -> dict[str, Any]:
    """Kendall's coefficient of concordance W of m conditions ranking k items.

    scores (m, k): one row per condition (intensity, gain set), lower = better (e.g. mean
    ranks or mean metrics); each row is ranked (average ranks for ties). W = 12 S /
    (m^2 (k^3 - k) - m sum(t^3 - t)), S = sum_j (R_j - m (k + 1) / 2)^2 (Kendall and
    Babington Smith 1939, with the tie correction of Kendall 1948). W = 1: every condition
    gives the same ranking; W = 0: no agreement. The chi-square m (k - 1) W (k - 1 df) tests
    W = 0; it equals Friedman's statistic with conditions as blocks.
    Returns {m, k, w, statistic, pvalue}.
    """
    s = np.asarray(scores, dtype=float)
    if s.ndim != 2:
        raise ValueError(f"scores must be (conditions, items), got shape {s.shape}")
    m, k = s.shape
    if m < 2 or k < 2 or not np.all(np.isfinite(s)):
        nan = float("nan")
        return {"m": m, "k": k, "w": nan, "statistic": nan, "pvalue": nan}
    ranks = sps.rankdata(s, axis=1)
    chi2 = _friedman_statistic(ranks.T)
    w = chi2 / (m * (k - 1))
    return {"m": m, "k": k, "w": float(w), "statistic": chi2,
            "pvalue": float(sps.chi2.sf(chi2, k - 1))}  # fmt: skip


def ranking_stability(
    scores: np.ndarray,
    names: Sequence[str] | None = None,
    conditions: Sequence[str] | None = None,
) -> dict[str, Any]:
    """How stable a ranking of k items is over m conditions; scores (m, k), lower = better.

    Returns {ranks (m, k) (within-condition ranks), mean_rank (k,), consensus (names by mean
    rank), best (best item per condition), top_agreement (share of conditions whose best is
    the consensus best), kendall_w (:func:`kendall_w`), tau (m, m) Kendall tau-b between the
    conditions' rankings (scipy.stats.kendalltau), mean_tau (its mean over condition pairs;
    NaN if fewer than 2 conditions)}.
    """
    s = np.asarray(scores, dtype=float)
    m, k = s.shape
    names = [str(i) for i in range(k)] if names is None else list(names)
    conditions = [str(i) for i in range(m)] if conditions is None else list(conditions)
    ranks = sps.rankdata(np.where(np.isfinite(s), s, np.inf), axis=1)
    mean_rank = ranks.mean(axis=0)
    consensus = [names[i] for i in np.argsort(mean_rank, kind="stable")]
    best = [names[int(np.argmin(r))] for r in ranks]
    tau = np.eye(m)
    for i, j in itertools.combinations(range(m), 2):
        tau[i, j] = tau[j, i] = sps.kendalltau(ranks[i], ranks[j]).statistic
    taus = [t for t in tau[np.triu_indices(m, 1)] if np.isfinite(t)]
    return {
        "conditions": conditions,
        "names": names,
        "ranks": ranks,
        "mean_rank": mean_rank,
        "consensus": consensus,
        "best": dict(zip(conditions, best, strict=True)),
        "top_agreement": float(np.mean([b == consensus[0] for b in best])),
        "kendall_w": kendall_w(ranks),
        "tau": tau,
        "mean_tau": float(np.mean(taus)) if taus else float("nan"),
    }


# ------------------------------------------------------------------ tolerance envelope


def min_realisations(probability: float, level: float = 0.95) -> int:
    """Smallest n for which n successes out of n give a Wilson lower bound >= `probability`:
    n / (n + z^2) >= p  <=>  n >= p z^2 / (1 - p) (the Wilson interval at k = n). Fewer
    realisations cannot demonstrate P(success) >= probability at confidence `level`."""
    z = sps.norm.ppf(0.5 + level / 2.0)
    return int(np.ceil(probability * z**2 / (1.0 - probability) - 1e-9))


def tolerance_limit(
    intensities: Sequence[float] | np.ndarray,
    values: np.ndarray,
    failed: np.ndarray | None = None,
    *,
    threshold: float,
    probability: float,
    level: float = 0.95,
) -> dict[str, Any]:
    """Gust-tolerance envelope of one controller, with its binomial uncertainty.

    values (m, n): a metric at m intensities (ascending) over n realisations. Success at
    intensity j: metric <= threshold (a failure counts as exceeding). Returns {rate (m,),
    ci_low (m,), ci_high (m,) (Wilson), point, lower, upper}: the largest intensity up to which
    every rate (point estimate, as coaxjax.sweep.tolerance_envelope), every Wilson lower bound
    (demonstrated at `level`) or every upper bound (not ruled out) is >= probability; None
    when the first intensity already falls short.
    """
    x = np.asarray(intensities, dtype=float)
    v = np.asarray(values, dtype=float)
    ok = ~failure_mask(v, failed) & (np.nan_to_num(v, nan=np.inf) <= threshold)
    rows = [failure_rate(r, level=level) for r in ok]
    rate = np.array([r["rate"] for r in rows])
    lo = np.array([r["ci_low"] for r in rows])
    hi = np.array([r["ci_high"] for r in rows])

    def last(good: np.ndarray) -> float | None:
        n_ok = int(np.argmin(good)) if not good.all() else good.size
        return float(x[n_ok - 1]) if n_ok else None

    return {"rate": rate, "ci_low": lo, "ci_high": hi, "point": last(rate >= probability),
            "lower": last(lo >= probability), "upper": last(hi >= probability)}  # fmt: skip


MAX_FAILURE_RATE = 0.01  # the failure onset: the largest intensity with P(failure) <= 1 %


def failure_onset(
    intensities: Sequence[float] | np.ndarray,
    failed: np.ndarray,
    *,
    max_rate: float = MAX_FAILURE_RATE,
    level: float = 0.95,
) -> dict[str, Any]:
    """A law's failure onset: the largest intensity up to which P(failure) <= max_rate.

    failed (m, n) bool at m ascending intensities. The tolerance envelope (`tolerance_limit`)
    of "not failed" at probability 1 - max_rate: point (every rate), lower (every Wilson
    bound demonstrates it at `level`) and upper (no bound rules it out) [m/s], None where the
    first intensity already falls short; at_least: the onset lies at or beyond the grid's top
    (the upper end is only a lower bound), at_most: it lies below the grid's first intensity
    (point None). Coverage of [lower, upper] on a synthetic failure curve: tests/test_stats.py.
    """
    f = np.asarray(failed, dtype=bool)
    t = tolerance_limit(intensities, np.zeros(f.shape), f, threshold=0.0,
                        probability=1.0 - max_rate, level=level)  # fmt: skip
    top = float(np.max(intensities))
    return {
        "intensity": t["point"],
        "lower": t["lower"],
        "upper": t["upper"],
        "failure_rate": [float(v) for v in 1.0 - t["rate"]],
        "at_least": t["upper"] is not None and t["upper"] >= top,
        "at_most": t["point"] is None,
    }
