"""Evaluation summaries and the tuning result files (gains.toml, summary.*, figures).

Part of the `coaxjax.tune` package (its docstring and docs/tuning.md describe the method).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from coaxjax.metrics import REPORT_METRICS
from coaxjax.tune.checkpoint import HISTORY_FIELDS
from coaxjax.tune.config import TuneConfig
from coaxjax.tune.objective import Evaluation, risk_measure

# --------------------------------------------------------------------------------------------
# Evaluation summaries
# --------------------------------------------------------------------------------------------


def summarize_evaluation(ev: Evaluation, cfg: TuneConfig) -> dict[str, Any]:
    """Evaluation -> JSON-able dict: objective, and per intensity the risk, the failure rate
    and the mean of every metric over the realisations that did not fail."""
    failed = np.asarray(ev.metrics.failed, bool)
    rows = []
    for j, (x, lab) in enumerate(zip(cfg.intensities, cfg.intensity_labels, strict=True)):
        ok = ~failed[j]
        means = {
            k: (float(np.mean(np.asarray(getattr(ev.metrics, k))[j][ok])) if ok.any() else None)
            for k in REPORT_METRICS
        }
        rows.append(
            {
                "intensity": x,
                "label": lab,
                "objective": float(ev.per_intensity[j]),
                "failure_rate": float(failed[j].mean()),
                "metrics": means,
            }
        )
    costs = jnp.asarray(ev.costs)
    spec = cfg.objective
    both = {r: float(jnp.mean(risk_measure(costs, dataclasses.replace(spec, risk=r))))
            for r in ("mean", "cvar")}  # fmt: skip
    return {
        "objective": float(ev.objective),
        "realisations": int(failed.shape[1]),
        "per_intensity": rows,
        # both risk measures of the same costs, whichever was trained on (docs/tuning.md, Risk)
        "mean_cost": both["mean"],
        f"cvar{round(100 * spec.cvar_level)}_cost": both["cvar"],
    }


def error_ratio(start: Mapping[str, Any], tuned: Mapping[str, Any]) -> float | None:
    """Held-out L2 error of the start gains over that of the tuned gains (two heldout_point
    dicts): above 1 when tuning helped; None where either gain set failed on every held-out
    gust (no error to compare)."""
    a, b = start["heldout_l2_error"], tuned["heldout_l2_error"]
    return a / b if a is not None and b else None


def heldout_point(m: Any, *, level: float = 0.95, seed: int = 0) -> dict[str, Any]:
    """Error and effort of one gain set on the held-out gusts, the axes of a Pareto front.

    Per realisation: l2_error = sqrt(L2[e_roll]^2 + L2[e_pitch]^2) [deg] and l2_effort =
    sqrt(L2[u_roll]^2 + L2[u_pitch]^2) [N m] (eqs. 54-55 over both axes), pooled over the
    training intensities (equal counts each); the point is their mean over the surviving
    realisations with a percentile-bootstrap CI (stats.bootstrap_ci), and the failure rate.
    m: Metrics with (J, M) leaves.
    """
    from coaxjax.stats import bootstrap_ci

    failed = np.asarray(m.failed, bool).ravel()
    out: dict[str, Any] = {"failure_rate": float(failed.mean()), "realisations": failed.size}
    for name, (a, b) in {
        "heldout_l2_error": (m.l2_error_roll, m.l2_error_pitch),
        "heldout_l2_effort": (m.l2_effort_roll, m.l2_effort_pitch),
    }.items():
        x = np.hypot(np.asarray(a, float), np.asarray(b, float)).ravel()[~failed]
        lo, hi = bootstrap_ci(x, level=level, seed=seed) if x.size else (math.nan, math.nan)
        out[name] = float(x.mean()) if x.size else None
        out[f"{name}_ci"] = [lo, hi]
    return out


def gains_numpy(gains: Any) -> Any:
    """Gain pytree with float32 numpy (2,) leaves, as written to gains TOML files."""
    return jax.tree.map(lambda x: np.asarray(x, np.float32), gains)


def write_outputs(cfg: TuneConfig, per: Mapping[str, dict], out: Path, wall: float) -> dict:
    """gains.toml, history.csv, the figures and summary.json; returns the summary."""
    from coaxjax import results
    from coaxjax.plots.tuning import tuning_figures

    tables = {k: v for r in per.values() for k, v in r["tuned_gains"].items()}
    results.write_toml(out / "gains.toml", tables)  # [<controller>.roll] / [<controller>.pitch]
    gain_cols = list(
        dict.fromkeys(c for r in per.values() for c in r["history_columns"][len(HISTORY_FIELDS) :])
    )
    header = ["controller", *HISTORY_FIELDS, *gain_cols]
    rows = []
    for name, r in per.items():
        idx = {c: i for i, c in enumerate(r["history_columns"])}
        for h in r["history"]:
            cells = {c: h[i] for c, i in idx.items()}
            rows.append([name, int(cells["iteration"]), *[_cell(cells.get(c)) for c in header[2:]]])
    results.write_csv(out / "history.csv", header, rows)
    figures = tuning_figures(per, out)
    table = [
        [
            n,
            r["method"],
            r["heldout"]["before"]["objective"],
            r["heldout"]["after"]["objective"],
            r["heldout_ratio"],
            r["heldout_point_start"]["heldout_l2_error"],
            r["heldout_point"]["heldout_l2_error"],
            r["heldout_l2_error_ratio"],
            r["selected"],
            r["budget_realisation_steps"],
            r["wall_time_s"],
        ]
        for n, r in per.items()
    ]
    summary = {
        "command": "tune",
        "complete": True,
        "config": cfg.to_dict(),
        # the scenario's own intensity, and per training intensity in its wind
        "turbulence": cfg.scenario.turbulence()
        | {"per_intensity": [cfg.scenario.turbulence(x) for x in cfg.intensities]},
        "units": {"objective": "deg^2 (docs/tuning.md)", "gains": "as in configs/gains"},
        "controllers": {n: {k: v for k, v in r.items() if k != "history"} for n, r in per.items()},
        "table_markdown": results.markdown_table(
            [
                "controller",
                "method",
                "held-out J, start gains [deg^2]",
                "held-out J, tuned [deg^2]",
                "J ratio",
                "held-out L2 error, start [deg]",
                "held-out L2 error, tuned [deg]",
                "error ratio",
                "returned",
                "budget [realisation-steps]",
                "wall s",
            ],
            table,
        ),
        "wall_time_s": wall,
        "files": ["gains.toml", "history.csv", *[f.name for f in figures]],
        "message": f"coaxjax tune: {len(per)} controller(s) in {wall:.1f} s; tuned gains in "
        f"{out / 'gains.toml'}",
    }
    results.write_summary(out, summary)
    return summary


def _cell(v: float | None) -> Any:
    """A history value for the CSV: blank for missing or NaN."""
    return "" if v is None or math.isnan(v) else v
