"""The paired tests and the worst-case risk comparison quoted in docs/results.md ("Fair comparison")
and docs/tuning.md sections 11-12.

  python benchmarks/fair_comparison_study.py paired SWEEP_DIR OUT.json [CVAR_DIR]
      SWEEP_DIR: `coaxjax sweep sweeps/pareto_paired.toml` (hand and gains_w<i>.toml sets on
      common gusts). Per gain set: Friedman over the smooth laws and over all laws flown, then
      the Holm-corrected one-sided Wilcoxon of the law with the smallest mean error against
      each other (coaxjax.findings.decide_finding), the paired effort differences beside; the
      paper's Table 1 roll-error order tested pair by pair. CVAR_DIR: `coaxjax sweep
      sweeps/pareto_cvar_paired.toml` (the w2 and w2_cvar sets of the laws with a CVaR run, on
      the same gusts): the mean- against the CVaR-trained gains at the middle weight (error,
      cost, CVaR of cost).
  python benchmarks/fair_comparison_study.py worst-case OUT.json hand=DIR mean=DIR cvar=DIR
      DIRs: `coaxjax worst-case --controller all --gust one_minus_cosine` runs with the hand
      gains and `--gains out/pareto/gains_w2.toml`, and with `--gains
      out/pareto/gains_w2-cvar.toml` for the laws it holds (`--controller
      pd,pid,nested_saturation,adaptive_backstepping`: no CVaR run for the ES laws). Give
      hand= first: its laws are the table's rows.
      Per law: worst_metric and failure of each gain set, the search's and random search's
      values, and whether the CVaR-trained gains' worst case is the smaller.

Error and effort per realisation are those of the fronts (docs/tuning.md section 11):
sqrt(L2[e_roll]^2 + L2[e_pitch]^2) [deg] and sqrt(L2[u_roll]^2 + L2[u_pitch]^2) [N m], pooled
over the sweep's intensities (realisation i of every law and gain set flies the same gust).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from coaxjax import stats
from coaxjax.findings import Finding, decide_finding
from coaxjax.results import write_json

SMOOTH = ("pd", "pid", "nested_saturation", "adaptive_backstepping")
# The paper's Table 1 roll errors, smallest first (docs/results.md "Fair comparison")
PAPER_ROLL_ORDER = ("adaptive_backstepping", "nested_saturation", "pid", "pd")
PARETO_CONFIG = "configs/tuning/pareto.toml"


def per_realisation(ds, law: str, gain_set: str) -> dict[str, np.ndarray]:
    """Error [deg], effort [N m], the metrics the cost needs and the failure flags of one law
    and gain set, (intensities, realisations) arrays."""
    sel = ds.sel(controller=law, gain_set=gain_set)

    def a(k):
        return np.asarray(sel[k].transpose("intensity", "realisation").values)

    out = {
        k: a(k)
        for k in (
            "l2_error_roll",
            "l2_error_pitch",
            "l2_effort_roll",
            "l2_effort_pitch",
            "rms_position_error",
            "failure_time",
        )
    }
    out["failed"] = a("failed").astype(bool)
    out["error"] = np.hypot(out["l2_error_roll"], out["l2_error_pitch"])
    out["effort"] = np.hypot(out["l2_effort_roll"], out["l2_effort_pitch"])
    return out


def costs(m: dict[str, np.ndarray], lam: float) -> np.ndarray:
    """The tuning objective's per-realisation cost c_i [deg^2] (coaxjax.tune.objective
    .realisation_cost: error^2 + lambda (effort / limit)^2, the failure penalty for a failed
    one) at effort weight lam, with the Pareto config's objective and scenario."""
    from types import SimpleNamespace

    from coaxjax.tune.config import load_tune_config
    from coaxjax.tune.objective import realisation_cost

    cfg = load_tune_config(PARETO_CONFIG)
    v, sc = cfg.scenario.vehicle, cfg.scenario
    u_limit = np.array([v.tau_phi_max, v.tau_theta_max], np.float32)
    c = realisation_cost(
        SimpleNamespace(**m), u_limit, cfg.objective, sc.n_steps * sc.control_dt, sc.t0, lam
    )
    return np.asarray(c, float)


def cvar(c: np.ndarray, level: float) -> np.ndarray:
    """CVaR_level over the last axis (the mean of the worst ceil((1 - level) n)), averaged over
    the intensities (axis -2), as coaxjax.tune.objective.risk_measure and the objective."""
    n = c.shape[-1]
    k = max(1, math.ceil((1.0 - level) * n - 1e-9))
    return np.mean(np.sort(c, axis=-1)[..., n - k :], axis=-1).mean(axis=-1)


def smallest_error(ds, laws, gain_set) -> dict:
    """Friedman over `laws` at `gain_set`, then the law with the smallest mean error against
    every other (Holm-corrected one-sided Wilcoxon; findings.decide_finding), and the paired
    effort difference of that law against each other [N m]."""
    data = {n: per_realisation(ds, n, gain_set) for n in laws}
    err = {n: d["error"].ravel() for n, d in data.items()}
    bad = {n: d["failed"].ravel() for n, d in data.items()}
    means = {n: float(np.nanmean(np.where(bad[n], np.nan, err[n]))) for n in laws}
    best = min(means, key=means.get)
    claim = f"smallest error at gains {gain_set}: {best}"
    r = decide_finding(Finding(claim, "error", (best,), "smallest"), err, bad)
    effort = {
        n: stats.paired_difference(
            data[best]["effort"].ravel(), d["effort"].ravel(), bad[best], bad[n]
        )
        for n, d in data.items()
        if n != best
    }
    return {
        "gain_set": gain_set,
        "laws": list(laws),
        "mean_error": means,
        "mean_effort": {
            n: float(np.nanmean(np.where(bad[n], np.nan, d["effort"].ravel())))
            for n, d in data.items()
        },
        "failure_rate": {n: float(bad[n].mean()) for n in laws},
        "best": best,
        "finding": r,
        "effort_difference_best_minus_other": {
            n: {k: e[k] for k in ("mean_diff", "ci_low", "ci_high", "pvalue")}
            for n, e in effort.items()
        },
    }


def paper_order(ds, gain_set) -> dict:
    """The paper's roll-error order (PAPER_ROLL_ORDER) pair by pair at `gain_set`: one-sided
    Wilcoxon that each law's error is smaller than the next one's, Holm-corrected."""
    data = {n: per_realisation(ds, n, gain_set) for n in PAPER_ROLL_ORDER}
    pairs = []
    for a, b in zip(PAPER_ROLL_ORDER, PAPER_ROLL_ORDER[1:], strict=False):
        x, y = data[a], data[b]
        w = stats.wilcoxon_signed_rank(
            x["error"].ravel(),
            y["error"].ravel(),
            x["failed"].ravel(),
            y["failed"].ravel(),
            alternative="less",
        )
        d = stats.paired_difference(
            x["error"].ravel(), y["error"].ravel(), x["failed"].ravel(), y["failed"].ravel()
        )
        pairs.append(
            {
                "smaller": a,
                "than": b,
                "p": w["pvalue"],
                "mean_diff": d["mean_diff"],
                "ci": [d["ci_low"], d["ci_high"]],
                "rank_biserial": d["rank_biserial"],
            }
        )
    for p, h in zip(pairs, stats.holm([p["p"] for p in pairs]), strict=True):
        p["p_holm"] = float(h)
        p["holds"] = bool(h < 0.05)
    return {
        "gain_set": gain_set,
        "order": list(PAPER_ROLL_ORDER),
        "pairs": pairs,
        "holds": all(p["holds"] for p in pairs),
    }


def mean_vs_cvar(ds, laws, mean_set="w2", cvar_set="w2_cvar") -> dict:
    """Per law, the mean-trained and CVaR-trained gains of the middle weight on the same gusts:
    paired error difference (CVaR - mean), mean cost and CVaR cost of the tuning objective at
    that weight with a paired bootstrap CI of each difference (resampling realisations)."""
    from coaxjax.tune.config import load_tune_config

    cfg = load_tune_config(PARETO_CONFIG)
    lam = cfg.pareto_weights[len(cfg.pareto_weights) // 2]
    level = cfg.objective.cvar_level
    out = {"weight": lam, "cvar_level": level}
    for n in laws:
        a, b = per_realisation(ds, n, mean_set), per_realisation(ds, n, cvar_set)
        ca, cb = costs(a, lam), costs(b, lam)
        d = stats.paired_difference(
            b["error"].ravel(), a["error"].ravel(), b["failed"].ravel(), a["failed"].ravel()
        )
        idx = np.arange(ca.shape[-1], dtype=float)  # resample realisations, paired

        def diff(stat, s, axis=1, ca=ca, cb=cb):
            i = s.astype(int)  # (n_boot, n) resampled realisation indices
            return np.array([stat(cb[:, r]) - stat(ca[:, r]) for r in i])

        row = {
            "error": {
                "mean_trained": d["mean_b"],
                "cvar_trained": d["mean_a"],
                "cvar_minus_mean": d["mean_diff"],
                "cvar_minus_mean_ci": [d["ci_low"], d["ci_high"]],
                "pvalue": d["pvalue"],  # two-sided Wilcoxon signed-rank
            }
        }
        for name, stat in (
            ("mean_cost", lambda c: c.mean()),
            (f"cvar{round(100 * level)}_cost", lambda c: cvar(c, level)),
        ):
            lo, hi = stats.bootstrap_ci(idx, lambda s, axis, stat=stat: diff(stat, s), n_boot=1000)
            row[name] = {
                "mean_trained": float(stat(ca)),
                "cvar_trained": float(stat(cb)),
                "cvar_minus_mean_ci": [lo, hi],
            }
        row["failure_rate"] = {
            "mean_trained": float(a["failed"].mean()),
            "cvar_trained": float(b["failed"].mean()),
        }
        out[n] = row
    return out


def paired(sweep_dir: str, out: str, cvar_dir: str | None = None) -> None:
    from coaxjax.sweep import load_results

    ds = load_results(sweep_dir)
    laws = [str(c) for c in ds.controller.values]
    tuned = [str(g) for g in ds.gain_set.values]
    cv = load_results(cvar_dir) if cvar_dir else None
    if cv is not None:  # common gusts: the w2 cells of both sweeps are the same flights
        for n in (str(c) for c in cv.controller.values):
            for d, where in ((ds, sweep_dir), (cv, cvar_dir)):
                if n not in d.controller.values or "w2" not in d.gain_set.values:
                    raise SystemExit(f"{where}: no w2 flights of {n} to pair the CVaR gains with")
            a = per_realisation(ds, n, "w2")["error"]
            b = per_realisation(cv, n, "w2")["error"]
            if not np.array_equal(a, b, equal_nan=True):
                why = "not the same gusts (seed, intensities, realisations, horizon)"
                raise SystemExit(f"{cvar_dir}: {n}'s w2 flights differ from {sweep_dir}'s: {why}")
    result = {
        "sweep": str(sweep_dir),
        "realisations_per_law": int(ds.sizes["intensity"] * ds.sizes["realisation"]),
        "intensities": [float(x) for x in ds.intensity.values],
        "units": {"error": "deg", "effort": "N m", "cost": "deg^2"},
        "smooth_laws": {g: smallest_error(ds, [n for n in SMOOTH if n in laws], g) for g in tuned},
        "all_laws": {g: smallest_error(ds, laws, g) for g in tuned},
        "paper_roll_order": {g: paper_order(ds, g) for g in tuned},
        "cvar_sweep": str(cvar_dir) if cvar_dir else None,
        "mean_vs_cvar": mean_vs_cvar(cv, [str(c) for c in cv.controller.values])
        if cv is not None
        else None,
    }
    write_json(out, result)


def worst_case(out: str, runs: dict[str, str]) -> None:
    per = {k: json.loads((Path(d) / "summary.json").read_text()) for k, d in runs.items()}
    laws = list(next(iter(per.values()))["controllers"])
    table = {}
    for n in laws:
        row = {}
        for k, s in per.items():
            if n not in s["controllers"]:  # a run of fewer laws (the CVaR gains: no ES laws)
                continue
            r = s["controllers"][n]
            row[k] = {
                f: r[f]
                for f in (
                    "worst_metric",
                    "failed",
                    "failure_time",
                    "search_worst",
                    "random_search_worst",
                    "found_by",
                    "amplitude",
                    "length",
                    "hold",
                    "onset",
                    "direction",
                )
            }
            row[k]["gains"] = s["gains"][n][n]
        m, c = row.get("mean"), row.get("cvar")
        if m and c:
            same = m["gains"] == c["gains"]
            wm, wc = m["worst_metric"], c["worst_metric"]
            row["cvar_smaller_worst"] = (
                None if same or m["failed"] or c["failed"] else bool(wc < wm)
            )
            row["cvar_minus_mean"] = None if None in (wm, wc) else wc - wm
            row["same_gains"] = same
        table[n] = row
    any_s = next(iter(per.values()))
    write_json(
        out,
        {
            "metric": any_s["metric"],
            "unit": next(iter(any_s["controllers"].values()))["unit"],
            "scenario": any_s["request"]["config"],
            "budget": any_s["request"]["budget"],
            "seed": any_s["request"]["seed"],
            "runs": {k: str(d) for k, d in runs.items()},
            "requests": {k: s["request"] for k, s in per.items()},
            "controllers": table,
        },
    )


if __name__ == "__main__":
    what = sys.argv[1]
    if what == "paired":
        paired(*sys.argv[2:5])
    elif what == "worst-case":
        worst_case(sys.argv[2], dict(a.split("=", 1) for a in sys.argv[3:]))
    else:
        raise SystemExit(f"unknown study {what!r} (paired, worst-case)")
