"""Tuning figures: learning curves (training objective per iteration, held-out objective of the
true law at the evaluation points) and the held-out objective before and after tuning."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from coaxjax.plots.closed_loop import label
from coaxjax.results import save_figure


def _column(result: Mapping[str, Any], name: str) -> np.ndarray:
    i = result["history_columns"].index(name)
    return np.array([row[i] for row in result["history"]], dtype=float)


def learning_curves(per: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    """Objective relative to the held-out objective of the start gains, against iteration.

    Left: training objective (smoothed law while tuning by gradient; the stages of the
    boundary layer eps change where the dotted lines are). Right: held-out objective, true law.
    """
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    for name, r in per.items():
        ref = r["heldout"]["before"]["objective"]
        it = _column(r, "iteration")
        train = _column(r, "train_objective")
        held = _column(r, "heldout_objective")
        ok = np.isfinite(train)
        (line,) = a.plot(it[ok], train[ok] / ref, lw=1.0, label=label(name))
        okh = np.isfinite(held)
        b.plot(it[okh], held[okh] / ref, "o-", ms=3, color=line.get_color(), label=label(name))
        eps = _column(r, "eps")
        change = np.nonzero(np.diff(eps[ok]) != 0)[0]
        for c in change:
            a.axvline(it[ok][c + 1], color=line.get_color(), ls=":", lw=0.7)
    a.set(
        xlabel="iteration",
        ylabel="J / J_held-out(start)",
        yscale="log",
        title="Training objective (tuning law, training batch)",
    )
    b.set(
        xlabel="iteration",
        ylabel="J / J_held-out(start)",
        yscale="log",
        title="Held-out objective (true law, held-out seeds)",
    )
    for ax in (a, b):
        ax.grid(alpha=0.3, which="both")
    b.legend(fontsize=7, ncol=2)
    return save_figure(fig, path)


def heldout_comparison(per: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    """Bars of the held-out objective with the start gains and with the tuned gains."""
    names = list(per)
    before = [per[n]["heldout"]["before"]["objective"] for n in names]
    after = [per[n]["heldout"]["after"]["objective"] for n in names]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(5, 1.2 * len(names)), 4))
    ax.bar(x - 0.2, before, 0.4, label="start (hand) gains")
    ax.bar(x + 0.2, after, 0.4, label="tuned gains")
    ax.set_xticks(x, [label(n) for n in names], rotation=30, ha="right", fontsize=8)
    ax.set(
        ylabel="held-out objective J [deg^2]", yscale="log", title="Held-out objective, true law"
    )
    ax.grid(alpha=0.3, axis="y", which="both")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def pareto_figure(fronts: Mapping[str, Any], hand: Mapping[str, Any], path: Path) -> Path:
    """Every law's points of held-out L2 error [deg] against held-out L2 effort [N m], with
    95 % bootstrap CIs as error bars, its front (non-dominated points) joined by a line, and
    its hand gains as an open marker (coaxjax.tune.pareto)."""
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for name, pts in fronts.items():
        ok = [p for p in pts if p["heldout_l2_error"] is not None]
        if not ok:
            continue
        u = np.array([p["heldout_l2_effort"] for p in ok]) * 1e3
        e = np.array([p["heldout_l2_error"] for p in ok])
        uci = np.abs(np.array([p["heldout_l2_effort_ci"] for p in ok]).T * 1e3 - u)
        eci = np.abs(np.array([p["heldout_l2_error_ci"] for p in ok]).T - e)
        bars = ax.errorbar(u, e, xerr=uci, yerr=eci, fmt="o", ms=4, capsize=2, label=label(name))
        color = bars.lines[0].get_color()
        on = sorted((p for p in ok if p.get("on_front")), key=lambda p: p["heldout_l2_effort"])
        ax.plot(
            [p["heldout_l2_effort"] * 1e3 for p in on],
            [p["heldout_l2_error"] for p in on],
            "-",
            color=color,
            lw=1.2,
        )
        h = hand.get(name)
        if h and h["heldout_l2_error"] is not None:
            ax.plot(
                h["heldout_l2_effort"] * 1e3,
                h["heldout_l2_error"],
                "s",
                mfc="none",
                color=color,
                ms=7,
            )
    ax.plot([], [], "s", mfc="none", color="gray", label="hand gains")
    ax.set(
        xlabel="held-out L2 effort sqrt(L2[u_roll]^2 + L2[u_pitch]^2) [mN m]",
        ylabel="held-out L2 error sqrt(L2[e_roll]^2 + L2[e_pitch]^2) [deg]",
        xscale="log",
        yscale="log",
        title="Error-effort fronts, true laws, held-out gusts (95 % CIs)",
    )
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    return save_figure(fig, path)


def tuning_figures(per: Mapping[str, Mapping[str, Any]], out: Path) -> list[Path]:
    """Every tuning figure, written under `out`."""
    out = Path(out)
    return [
        learning_curves(per, out / "learning_curves.png"),
        heldout_comparison(per, out / "heldout_objective.png"),
    ]
