"""Error-effort Pareto fronts (`coaxjax tune --pareto K`, a `[pareto]` table; docs/tuning.md).

Which law is most gust-robust has no answer at arbitrary gains: each law trades effort for
error. Each controller is tuned at K effort weights lambda (the objective's lambda_effort,
`TuneConfig.pareto_weights`), each with the same budget (`TuneConfig.budget_for`), each
returned gain set the better of hand and tuned on its training objective; each is evaluated on
the held-out gusts (true law) as a point (held-out L2 error [deg], held-out L2 effort [N m])
with bootstrap CIs (`outputs.heldout_point`). A point is on the front when no other point of
the same law has both less error and less effort. Laws are compared at equal effort by
interpolating each front's error linearly in effort (`error_at_effort`).

The hand gains' point is reported beside the front of each law (`hand`), as measured.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coaxjax.tune.config import TuneConfig

POINT_KEYS = (
    "weight",
    "heldout_l2_error",
    "heldout_l2_error_ci",
    "heldout_l2_effort",
    "heldout_l2_effort_ci",
    "failure_rate",
)


def weight_config(cfg: TuneConfig, weight: float) -> TuneConfig:
    """cfg with the effort weight lambda_effort = weight [deg^2] (one point of a front)."""
    return dataclasses.replace(
        cfg, objective=dataclasses.replace(cfg.objective, lambda_effort=float(weight))
    )


def front_point(result: Mapping[str, Any]) -> dict[str, Any]:
    """A tune_controller result -> one point of its law's front (POINT_KEYS and the run's
    selection, budget and wall time)."""
    p = result["heldout_point"]
    return {
        "weight": result["lambda_effort"],
        **{k: p[k] for k in POINT_KEYS[1:]},
        "selected": result["selected"],
        "heldout_objective": result["heldout"]["after"]["objective"],
        "budget_realisation_steps": result["budget_realisation_steps"],
        "wall_s": result["wall_s"],
    }


def mark_front(points: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each point with on_front: no other point has error <= and effort <= with one strictly
    less (non-dominated). Points without a value (every realisation failed) are off it."""

    def ok(p):
        return p["heldout_l2_error"] is not None and p["heldout_l2_effort"] is not None

    def dominates(q, p):
        e, u = q["heldout_l2_error"], q["heldout_l2_effort"]
        pe, pu = p["heldout_l2_error"], p["heldout_l2_effort"]
        return e <= pe and u <= pu and (e < pe or u < pu)

    return [
        p | {"on_front": ok(p) and not any(ok(q) and dominates(q, p) for q in points)}
        for p in points
    ]


def error_at_effort(points: Sequence[Mapping[str, Any]], effort: float) -> dict[str, Any] | None:
    """The front's held-out error at `effort` [N m]: linear interpolation between the two
    front points whose efforts bracket it (CI bounds interpolated alike: an approximation of
    the CI of the interpolated point); None outside the front's effort range."""
    front = sorted((p for p in points if p.get("on_front")), key=lambda p: p["heldout_l2_effort"])
    if not front:
        return None
    u = np.array([p["heldout_l2_effort"] for p in front])
    if effort < u[0] or effort > u[-1]:
        return None
    i = int(np.searchsorted(u, effort, side="right")) - 1
    i = min(i, len(front) - 2) if len(front) > 1 else 0
    if len(front) == 1:
        a = b = front[0]
        w = 0.0
    else:
        a, b = front[i], front[i + 1]
        w = (effort - u[i]) / (u[i + 1] - u[i]) if u[i + 1] > u[i] else 0.0

    def lerp(x, y):
        return float((1 - w) * x + w * y)

    lo = lerp(a["heldout_l2_error_ci"][0], b["heldout_l2_error_ci"][0])
    hi = lerp(a["heldout_l2_error_ci"][1], b["heldout_l2_error_ci"][1])
    return {"error": lerp(a["heldout_l2_error"], b["heldout_l2_error"]), "ci": [lo, hi]}


def equal_effort_levels(fronts: Mapping[str, Sequence[Mapping[str, Any]]], count: int = 4):
    """Effort levels [N m] for the comparison, where fronts overlap: the front efforts of all
    laws, kept where at least two laws' fronts reach, thinned to `count` levels spread
    geometrically (every law's error is then given where its front reaches)."""
    spans = []
    for pts in fronts.values():
        u = [p["heldout_l2_effort"] for p in pts if p.get("on_front")]
        if u:
            spans.append((min(u), max(u)))
    cand = sorted({x for s in spans for x in s})
    shared = [x for x in cand if sum(lo <= x <= hi for lo, hi in spans) >= 2]
    if len(shared) <= count:
        return [float(x) for x in shared]
    pick = np.geomspace(shared[0], shared[-1], count)
    return sorted({float(min(shared, key=lambda x: abs(math.log(x / t)))) for t in pick})


def equal_effort_table(
    fronts: Mapping[str, Sequence[Mapping[str, Any]]], levels: Sequence[float]
) -> list[dict[str, Any]]:
    """Per effort level: each law's interpolated held-out error (with CI) and the law with the
    smallest one among the laws whose front reaches that effort; `separated` says whether its
    CI lies below every other law's (a marginal-CI statement: the paired test is the sweep's)."""
    rows = []
    for level in levels:
        per = {n: error_at_effort(pts, level) for n, pts in fronts.items()}
        have = {n: v for n, v in per.items() if v is not None}
        best = min(have, key=lambda n: have[n]["error"]) if have else None
        separated = best is not None and all(
            have[best]["ci"][1] < v["ci"][0] for n, v in have.items() if n != best
        )
        rows.append({"effort": level, "errors": per, "best": best, "separated": separated})
    return rows


def risk_comparison(mean_run: Mapping[str, Any], cvar_run: Mapping[str, Any]) -> dict:
    """Held-out mean cost, CVaR cost, L2 error and failure rate of the gains tuned on the mean
    objective and of those tuned on the CVaR objective, at the same weight and budget."""

    def row(r):
        h = r["heldout"]["after"]
        cv = next(k for k in h if k.startswith("cvar") and k.endswith("_cost"))
        return {
            "mean_cost": h["mean_cost"],
            cv: h[cv],
            "heldout_l2_error": r["heldout_point"]["heldout_l2_error"],
            "failure_rate": r["heldout_point"]["failure_rate"],
            "selected": r["selected"],
        }

    return {"weight": mean_run["lambda_effort"], "mean": row(mean_run), "cvar": row(cvar_run)}


def run_pareto(
    cfg: TuneConfig,
    names: Sequence[str],
    out: Path,
    resume: bool,
    progress: bool,
    max_iterations: int | None,
    tune_controller: Callable[..., dict[str, Any]],
) -> dict[str, Any]:
    """Tune every controller at every weight of cfg.pareto_weights with `tune_controller`
    (coaxjax.tune.run's; checkpoints <controller>@w<i>, resumable), write gains_w<i>.toml,
    pareto.csv, pareto_fronts.png and summary.json (`pareto`: per controller the list of
    points; `hand`, `equal_effort`, `risk_comparison`)."""
    from coaxjax import results
    from coaxjax.plots.tuning import pareto_figure

    t0 = time.perf_counter()
    runs = [(n, w, weight_config(cfg, w), f"w{i}") for n in names
            for i, w in enumerate(cfg.pareto_weights)]  # fmt: skip
    i_mid = len(cfg.pareto_weights) // 2
    if cfg.pareto_compare_cvar:  # the middle weight, CVaR objective, same budget
        w = cfg.pareto_weights[i_mid]
        c = weight_config(cfg, w)
        c = dataclasses.replace(c, objective=dataclasses.replace(c.objective, risk="cvar"))
        runs += [(n, w, c, f"w{i_mid}-cvar") for n in names if not c.cvar_is_mean(n)]
    per: dict[str, list[dict]] = {n: [] for n in names}
    cvar_runs: dict[str, dict] = {}
    # per law the runs differ in lambda_effort and the risk measure alone (traced arguments):
    # they share one set of compiled functions (tune_controller's `functions`)
    functions: dict[str, dict] = {}
    for name, w, c, tag in runs:
        shared = functions.setdefault(name, {})
        r = tune_controller(c, name, out, resume=resume, progress=progress,
                            max_iterations=max_iterations, tag=tag, functions=shared)  # fmt: skip
        if not r["complete"]:
            return {
                "command": "tune",
                "complete": False,
                "stopped_at": r,
                "message": f"coaxjax tune: stopped at iteration {r['iteration']} of {name} "
                f"({tag}, weight {w:g}); continue with --resume",
            }
        if tag.endswith("-cvar"):
            cvar_runs[name] = r
        else:
            per[name].append(r)
    risk = {n: risk_comparison(per[n][i_mid], r) for n, r in cvar_runs.items()}
    # a law whose gain sets train on one gust per intensity (the ES): its CVaR is its mean
    risk_skipped = {
        n: f"not run: each gain set trains on {cfg.budget_for(n).realisations} gust(s) per "
        f"intensity, whose CVaR at cvar_level = {cfg.objective.cvar_level:g} is their mean"
        for n in names
        if cfg.pareto_compare_cvar and n not in cvar_runs
    }
    fronts = {n: mark_front([front_point(r) for r in rs]) for n, rs in per.items()}
    hand = {n: rs[0]["heldout_point_start"] for n, rs in per.items()}
    levels = equal_effort_levels(fronts)
    table = equal_effort_table(fronts, levels)
    for i, _ in enumerate(cfg.pareto_weights):
        gains = {k: v for rs in per.values() for k, v in rs[i]["tuned_gains"].items()}
        results.write_toml(out / f"gains_w{i}.toml", gains)
    if risk:
        gains = {k: v for r in cvar_runs.values() for k, v in r["tuned_gains"].items()}
        results.write_toml(out / f"gains_w{i_mid}-cvar.toml", gains)
    header = ["controller", *POINT_KEYS, "on_front", "selected", "budget_realisation_steps"]
    rows = []
    for n, pts in fronts.items():
        for p in pts:
            rows.append([n] + [_csv(p[k]) for k in header[1:]])
    results.write_csv(out / "pareto.csv", header, rows)
    fig = pareto_figure(fronts, hand, out / "pareto_fronts.png")
    (out / "summary.json").unlink(missing_ok=True)
    wall = time.perf_counter() - t0
    md = _equal_effort_markdown(table, names)
    summary = {
        "command": "tune",
        "complete": True,
        "study": "pareto",
        "config": cfg.to_dict(),
        "turbulence": cfg.scenario.turbulence()
        | {"per_intensity": [cfg.scenario.turbulence(x) for x in cfg.intensities]},
        "units": {"heldout_l2_error": "deg", "heldout_l2_effort": "N m", "weight": "deg^2"},
        "weights": list(cfg.pareto_weights),
        "pareto": fronts,
        "hand": hand,
        "equal_effort": table,
        "risk_comparison": risk,
        "risk_comparison_skipped": risk_skipped,
        "budget_realisation_steps": {
            n: sorted({r["budget_realisation_steps"] for r in rs}) for n, rs in per.items()
        },
        "wall_s": wall,
        "table_markdown": md,
        "controllers": {
            n: [{k: v for k, v in r.items() if k != "history"} for r in rs] for n, rs in per.items()
        },
        "files": [
            *(f"gains_w{i}.toml" for i in range(len(cfg.pareto_weights))),
            *([f"gains_w{len(cfg.pareto_weights) // 2}-cvar.toml"] if risk else []),
            "pareto.csv",
            fig.name,
        ],
        "message": f"coaxjax tune --pareto: {len(names)} controller(s) x "
        f"{len(cfg.pareto_weights)} weights in {wall:.1f} s; fronts in {out / 'pareto.csv'}",
    }
    results.write_summary(out, summary)
    return summary


def _csv(v: Any) -> Any:
    if isinstance(v, list):
        return ";".join(f"{x:.6g}" for x in v)
    return "" if v is None else v


def _equal_effort_markdown(table: Sequence[Mapping[str, Any]], names: Sequence[str]) -> str:
    """The equal-effort comparison as markdown: one row per law, one column per effort level,
    held-out L2 error [deg] (95 % CI), '-' where the law's front does not reach that effort."""
    from coaxjax import results

    head = ["controller", *[f"error at {r['effort'] * 1e3:.2f} mN m [deg]" for r in table]]
    rows = []
    for n in names:
        cells = []
        for r in table:
            v = r["errors"][n]
            mark = " (best)" if r["best"] == n else ""
            cells.append(
                "-" if v is None else f"{v['error']:.3g} ({v['ci'][0]:.3g}-{v['ci'][1]:.3g}){mark}"
            )
        rows.append([n, *cells])
    return results.markdown_table(head, rows)
