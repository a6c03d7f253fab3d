"""`coaxjax paper`: the paper's Tables 1-2 and Figures 2-21, for one nominal gust realisation
(as the paper did) and as Monte Carlo means with 95% confidence intervals."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from coaxjax import controllers as ctl

# Tables 1 and 2 of the paper: (L2 error, L2 effort), units as printed (not stated there).
PAPER_TABLE1 = {
    "pd": (2.2186, 1.6902),
    "pid": (2.1366, 1.6902),
    "nested_saturation": (1.9771, 1.7372),
    "smc": (2.9122, 11.8892),
    "smc2": (4.9947, 6.2838),
    "hosm": (4.4072, 5.6993),
    "adaptive_backstepping": (1.5271, 1.7194),
}
PAPER_TABLE2 = {
    "pd": (2.0078, 1.6830),
    "pid": (2.6340, 1.6826),
    "nested_saturation": (1.2741, 1.7097),
    "smc": (0.9995, 12.1660),
    "smc2": (1.5125, 6.3147),
    "hosm": (1.3462, 5.9203),
    "adaptive_backstepping": (0.7598, 1.6931),
}
TABLES = {"table1": ("roll", PAPER_TABLE1), "table2": ("pitch", PAPER_TABLE2)}


def _argmin(d: dict[str, float]) -> str:
    return min(d, key=lambda k: d[k] if np.isfinite(d[k]) else np.inf)


def _argmax(d: dict[str, float]) -> str:
    return max(d, key=lambda k: d[k] if np.isfinite(d[k]) else -np.inf)


def findings(table: dict[str, dict[str, dict[str, float]]]) -> list[dict[str, Any]]:
    """Check the paper's conclusions on `table[axis][controller] = {"error", "effort"}`."""
    out = []
    for axis in ("roll", "pitch"):
        err = {c: v["error"] for c, v in table[axis].items()}
        best = _argmin(err)
        out.append({"finding": f"smallest {axis} error: adaptive backstepping",
                    "ours": best, "holds": best == "adaptive_backstepping"})  # fmt: skip
    for axis in ("roll", "pitch"):
        eff = {c: v["effort"] for c, v in table[axis].items()}
        worst = _argmax(eff)
        out.append({"finding": f"largest {axis} effort: first-order sliding mode",
                    "ours": worst, "holds": worst == "smc"})  # fmt: skip
    eff = {c: v["effort"] for c, v in table["roll"].items()}
    two = sorted(eff, key=lambda k: eff[k])[:2]
    out.append({"finding": "smallest roll effort: PD and PID", "ours": two,
                "holds": set(two) == {"pd", "pid"}})  # fmt: skip
    return out


def run_paper(
    out: str | Path = "out/paper",
    realisations: int = 100,
    gains: str | Path | None = None,
    config: str | Path = "paper",
) -> dict[str, Any]:
    """Nominal run (realisation 0) with figures, then `realisations` Monte Carlo runs."""
    from coaxjax import results, stats
    from coaxjax.config import load_scenario
    from coaxjax.plots.closed_loop import closed_loop_figures
    from coaxjax.rollout import make_batch_rollout, realisation_keys
    from coaxjax.simulate import resolve_gains, simulate_one, write_trajectories

    scenario = load_scenario(config)
    names = list(ctl.CONTROLLERS)
    gain_sets = resolve_gains(names, gains or scenario.gains, scenario)
    out = Path(out)
    nominal, trajs, mc = {}, {}, {}
    import jax

    keys = realisation_keys(0, 0, np.arange(realisations))
    for name in names:
        nominal[name], trajs[name] = simulate_one(scenario, name, gain_sets[name], seed=0)
        batch = jax.jit(make_batch_rollout(scenario, name))
        m = batch(gain_sets[name], keys, scenario.intensity)
        mc[name] = {k: np.asarray(v) for k, v in m._asdict().items()}
    write_trajectories(out / "trajectory.npz", trajs)
    figures = closed_loop_figures(trajs, out)

    tables: dict[str, Any] = {}
    nominal_tab: dict[str, dict[str, dict[str, float]]] = {}
    mc_tab: dict[str, dict[str, dict[str, float]]] = {}
    for tname, (axis, paper) in TABLES.items():
        header = ["controller", "paper_l2_error", "paper_l2_effort", "nominal_l2_error_deg",
                  "nominal_l2_effort_Nm", "mc_mean_l2_error_deg", "mc_error_ci_low",
                  "mc_error_ci_high", "mc_mean_l2_effort_Nm", "mc_effort_ci_low",
                  "mc_effort_ci_high", "mc_failure_rate", "n"]  # fmt: skip
        rows = []
        nominal_tab[axis], mc_tab[axis] = {}, {}
        for name in names:
            e_nom = nominal[name][f"l2_error_{axis}"]
            u_nom = nominal[name][f"l2_effort_{axis}"]
            f = mc[name]["failed"]
            se = stats.summarize(mc[name][f"l2_error_{axis}"], f)
            su = stats.summarize(mc[name][f"l2_effort_{axis}"], f)
            rows.append([name, *paper[name], e_nom, u_nom, se["mean"], se["ci_low"],
                         se["ci_high"], su["mean"], su["ci_low"], su["ci_high"],
                         se["failure_rate"], se["n"]])  # fmt: skip
            nominal_tab[axis][name] = {"error": e_nom, "effort": u_nom}
            mc_tab[axis][name] = {"error": se["mean"], "effort": su["mean"]}
        results.write_csv(out / f"{tname}.csv", header, rows)
        md_rows = [[r[0], f"{r[1]:.4f}", f"{r[2]:.4f}", f"{r[3]:.3f}", f"{r[4] * 1e3:.3f}",
                    f"{r[5]:.3f} [{r[6]:.3f}, {r[7]:.3f}]",
                    f"{r[8] * 1e3:.3f} [{r[9] * 1e3:.3f}, {r[10] * 1e3:.3f}]",
                    f"{100 * r[11]:.1f}%"] for r in rows]  # fmt: skip
        md = (
            f"# Table {tname[-1]}: L2 error and effort in {axis} "
            f"(nominal: realisation 0; MC: {realisations} realisations, mean [95% CI])\n\n"
            + results.markdown_table(
                ["controller", "paper L2[e]", "paper L2[u]", "ours L2[e] deg",
                 "ours L2[u] mN m", "MC L2[e] deg", "MC L2[u] mN m", "MC failed"], md_rows)
        )  # fmt: skip
        results.write_text(out / f"{tname}.md", md)
        tables[tname] = {"axis": axis, "header": header, "rows": rows}
    summary = {
        "command": "paper",
        "scenario": scenario.to_dict(),
        "realisations": realisations,
        "controllers": nominal,
        "tables": tables,
        "findings_nominal": findings(nominal_tab),
        "findings_monte_carlo": findings(mc_tab),
        "files": [
            "table1.csv",
            "table2.csv",
            "table1.md",
            "table2.md",
            "trajectory.npz",
            *[f.name for f in figures],
        ],  # fmt: skip
    }
    results.write_summary(out, summary)
    return summary
