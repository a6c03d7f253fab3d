"""Figure of `coaxjax worst-case`: the worst gust and the response of every law, side by side."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from coaxjax.plots.closed_loop import RAD2DEG, label
from coaxjax.results import save_figure


def worst_case_figure(
    trajs: Mapping[str, Mapping[str, np.ndarray]],
    records: Mapping[str, Mapping[str, Any]],
    path: str | Path,
) -> Path:
    """One column per controller: top the worst gust (u, v, w) [m/s] (mean wind included),
    bottom the roll and pitch errors (desired - true) [deg] of the replayed realisation."""
    names = list(trajs)
    fig, axes = plt.subplots(2, len(names), figsize=(3.2 * len(names), 5.5), squeeze=False,
                             sharex=True)  # fmt: skip
    for j, n in enumerate(names):
        tr, rec = trajs[n], records[n]
        t = tr["t"]
        ax = axes[0, j]
        for c, lab in enumerate("uvw"):
            ax.plot(t, tr["wind"][:, c], lw=1.0, label=lab)
        ax.set_title(label(n), fontsize=9)
        worst = rec.get("worst_metric")
        text = "failed" if rec.get("failed") else f"{rec['metric']} = {worst:.3g} {rec['unit']}"
        ax.text(0.02, 0.95, text, transform=ax.transAxes, fontsize=7, va="top")
        ax = axes[1, j]
        err = (tr["att_ref"] - tr["state"][:, 6:8]) * RAD2DEG
        ax.plot(t, err[:, 0], lw=0.8, label="roll")
        ax.plot(t, err[:, 1], lw=0.8, label="pitch")
        ax.set_xlabel("t [s]")
    axes[0, 0].set_ylabel("wind [m/s]")
    axes[1, 0].set_ylabel("attitude error [deg]")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    axes[1, 0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return save_figure(fig, path)
