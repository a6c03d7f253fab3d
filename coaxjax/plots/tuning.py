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


def tuning_figures(per: Mapping[str, Mapping[str, Any]], out: Path) -> list[Path]:
    """Every tuning figure, written under `out`."""
    out = Path(out)
    return [
        learning_curves(per, out / "learning_curves.png"),
        heldout_comparison(per, out / "heldout_objective.png"),
    ]
