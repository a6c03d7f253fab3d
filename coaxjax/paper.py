"""`coaxjax paper`: the paper's Tables 1-2 and Figures 2-21, for one nominal gust realisation
(as the paper did) and as Monte Carlo means with 95% confidence intervals; the paper's printed
laws and the genuine sliding-mode forms side by side (extra rows); the paper's findings decided
by paired tests on the Monte Carlo realisations (coaxjax.findings), written as findings.md."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from coaxjax import controllers as ctl

# Tables 1 and 2 of the paper: (L2 error, L2 effort), units as printed (not stated there); a
# registered law the paper did not fly has no printed row ("-" in the tables).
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
NO_PAPER_ROW = (float("nan"), float("nan"))
TABLES = {"table1": ("roll", PAPER_TABLE1), "table2": ("pitch", PAPER_TABLE2)}


# Genuine sliding-mode forms shown beside the paper's printed laws (extra table rows): row id
# "<controller>:<form>" -> (controller, form), from the registry (LawSpec.genuine_forms).
GENUINE_FORMS = {
    f"{spec.name}:{form}": (spec.name, form) for spec in ctl.LAWS for form in spec.genuine_forms
}
UNITS = {"l2_error_roll": "deg", "l2_error_pitch": "deg", "l2_effort_roll": "mN m",
         "l2_effort_pitch": "mN m"}  # fmt: skip
SCALE = {"l2_effort_roll": 1e3, "l2_effort_pitch": 1e3}


def row_label(controller: str, form: str | None) -> str:
    """Display name of a law in a given form (what the law is, not only its registry name)."""
    from coaxjax.plots.closed_loop import law_label

    return law_label(controller, form)


def findings(table: dict[str, dict[str, dict[str, float]]]) -> list[dict[str, Any]]:
    """The paper's findings read off ONE realisation, `table[axis][controller] = {"error",
    "effort"}`: which laws have the smallest / largest value (descriptive; nothing can be
    tested on one gust; the Monte Carlo findings are decided by `coaxjax.findings`)."""
    from coaxjax.findings import PAPER_FINDINGS

    out = []
    for f in PAPER_FINDINGS:
        axis = "roll" if f.metric.endswith("roll") else "pitch"
        q = "error" if "error" in f.metric else "effort"
        vals = {c: v[q] for c, v in table[axis].items()}
        worst = np.inf if f.direction == "smallest" else -np.inf
        key = {c: (x if np.isfinite(x) else worst) for c, x in vals.items()}
        order = sorted(key, key=key.get, reverse=f.direction == "largest")
        ours = order[: len(f.winners)]
        out.append({"finding": f.claim, "claim": f.claim,
                    "ours": ours[0] if len(ours) == 1 else ours,
                    "holds": set(ours) == set(f.winners)})  # fmt: skip
    return out


def run_paper(
    out: str | Path = "out/paper",
    realisations: int = 100,
    gains: str | Path | None = None,
    config: str | Path = "paper",
    overwrite: bool = False,
) -> dict[str, Any]:
    """Nominal run (realisation 0) with figures, then `realisations` Monte Carlo runs; `out`
    is a run directory of coaxjax.studies (a run already there is replaced only with
    `overwrite`)."""
    from coaxjax.config import load_scenario
    from coaxjax.rundir import file_digest
    from coaxjax.simulate import resolve_gains
    from coaxjax.studies import open_run

    scenario = load_scenario(config)
    names = list(ctl.CONTROLLERS)
    gain_sets = resolve_gains(names, gains or scenario.gains, scenario)
    gains_file = gains or scenario.gains
    request = {"scenario": scenario.to_dict(), "realisations": realisations,
               "gains_sha256": file_digest(gains_file) if gains_file else None}  # fmt: skip
    with open_run(
        out, "paper", request, overwrite=overwrite, resumable=False
    ) as run:  # before the flights
        return run.complete(_paper(scenario, names, gain_sets, realisations, run.out))


def _paper(scenario: Any, names: list[str], gain_sets: dict[str, Any], realisations: int,
           out: Path) -> dict[str, Any]:  # fmt: skip
    """The flights, tables and figures of `run_paper` into `out`; returns the summary."""
    import jax

    from coaxjax import results, stats
    from coaxjax.findings import decide_findings, render_findings_markdown
    from coaxjax.plots.closed_loop import closed_loop_figures
    from coaxjax.rollout import make_batch_rollout, realisation_keys
    from coaxjax.simulate import simulate_one, write_trajectories
    from coaxjax.worker import call_interruptibly

    nominal, trajs, mc = {}, {}, {}
    # rows: the seven laws in the scenario's forms (the paper's printed laws in paper.toml),
    # then the genuine sliding-mode forms beside them
    rows_spec = {n: (n, scenario.settings_for(n).get("form")) for n in names}
    rows_spec |= GENUINE_FORMS
    keys = realisation_keys(0, 0, np.arange(realisations))
    for row, (name, form) in rows_spec.items():
        if row in names:
            sc, g = scenario, gain_sets[name]
            # in a worker thread, as every flight below: Ctrl-C stops the run at once
            nominal[row], trajs[name] = call_interruptibly(simulate_one, sc, name, g, seed=0)
        else:  # nominal = Monte Carlo realisation 0 (the same key as simulate_one's): no
            # second compile for the extra rows
            settings = dict(scenario.controller_settings) | {
                name: tuple((dict(scenario.settings_for(name)) | {"form": form}).items())
            }
            sc = scenario.replace(controller_settings=tuple(settings.items()))
            g = ctl.default_gains(name, form)
        batch = jax.jit(make_batch_rollout(sc, name))
        m = call_interruptibly(lambda b=batch, g=g, sc=sc: jax.device_get(b(g, keys, sc.intensity)))
        mc[row] = {k: np.asarray(v) for k, v in m._asdict().items()}
        if row not in names:
            nominal[row] = {k: v[0].item() for k, v in mc[row].items()}
            nominal[row]["failed"] = bool(nominal[row]["failed"])
    write_trajectories(out / "trajectory.npz", trajs)
    figures = closed_loop_figures(trajs, out, {n: rows_spec[n][1] for n in names})
    labels = {row: row_label(*spec) for row, spec in rows_spec.items()}

    tables: dict[str, Any] = {}
    for tname, (axis, paper) in TABLES.items():
        header = ["controller", "form", "label", "paper_l2_error", "paper_l2_effort",
                  "nominal_l2_error_deg", "nominal_l2_effort_Nm", "mc_mean_l2_error_deg",
                  "mc_error_ci_low", "mc_error_ci_high", "mc_mean_l2_effort_Nm",
                  "mc_effort_ci_low", "mc_effort_ci_high", "mc_failure_rate", "n"]  # fmt: skip
        rows = []
        for row, (name, form) in rows_spec.items():
            e_nom = nominal[row][f"l2_error_{axis}"]
            u_nom = nominal[row][f"l2_effort_{axis}"]
            f = mc[row]["failed"]
            se = stats.summarize(mc[row][f"l2_error_{axis}"], f)
            su = stats.summarize(mc[row][f"l2_effort_{axis}"], f)
            pp = paper.get(name, NO_PAPER_ROW) if row in names else NO_PAPER_ROW
            rows.append([row, form or "", labels[row], *pp, e_nom, u_nom, se["mean"],
                         se["ci_low"], se["ci_high"], su["mean"], su["ci_low"], su["ci_high"],
                         se["failure_rate"], se["n"]])  # fmt: skip
        results.write_csv(out / f"{tname}.csv", header, rows)

        def num(x: float, spec: str) -> str:
            return "-" if not np.isfinite(x) else format(x, spec)

        md_rows = [[r[2], num(r[3], ".4f"), num(r[4], ".4f"), num(r[5], ".3f"),
                    num(r[6] * 1e3, ".3f"), f"{r[7]:.3f} [{r[8]:.3f}, {r[9]:.3f}]",
                    f"{r[10] * 1e3:.3f} [{r[11] * 1e3:.3f}, {r[12] * 1e3:.3f}]",
                    f"{100 * r[13]:.1f}%"] for r in rows]  # fmt: skip
        md = (
            f"# Table {tname[-1]}: L2 error and effort in {axis} "
            f"(nominal: realisation 0; MC: {realisations} realisations, mean [95% CI])\n\n"
            + results.markdown_table(
                ["controller", "paper L2[e]", "paper L2[u]", "ours L2[e] deg",
                 "ours L2[u] mN m", "MC L2[e] deg", "MC L2[u] mN m", "MC failed"], md_rows)
        )  # fmt: skip
        results.write_text(out / f"{tname}.md", md)
        tables[tname] = {"axis": axis, "header": header, "rows": rows}
    nominal_tab = {
        axis: {n: {"error": nominal[n][f"l2_error_{axis}"],
                   "effort": nominal[n][f"l2_effort_{axis}"]} for n in names}
        for axis in ("roll", "pitch")
    }  # fmt: skip
    mc_findings = decide_findings({n: mc[n] for n in names}, estimated=scenario.estimated)
    findings_md = render_findings_markdown(
        mc_findings, labels=labels, units=UNITS, scale=SCALE, n=realisations
    )
    results.write_text(out / "findings.md", findings_md)
    summary = {
        "command": "paper",
        "scenario": scenario.to_dict(),
        "turbulence": scenario.turbulence(),
        "realisations": realisations,
        "controllers": nominal,
        "rows": {
            row: {"controller": c, "form": f, "label": labels[row]}
            for row, (c, f) in rows_spec.items()
        },  # fmt: skip
        "tables": tables,
        "findings_nominal": findings(nominal_tab),
        "findings_monte_carlo": mc_findings,
        "files": [
            "table1.csv",
            "table2.csv",
            "table1.md",
            "table2.md",
            "findings.md",
            "trajectory.npz",
            *[f.name for f in figures],
        ],  # fmt: skip
    }
    return summary
