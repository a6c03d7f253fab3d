"""Figure of `coaxjax envelope --method subset`: the probability of violating the limit against
the intensity, per law, from the subset levels (docs/rare_events.md)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from coaxjax.plots.closed_loop import label
from coaxjax.results import save_figure


def violation_tail_figure(
    per: Mapping[str, Mapping[str, Any]], limit: str, probability: float, path: str | Path
) -> Path:
    """P(limit violated at I) [-] against the intensity I [m/s] (log scale), one line per
    controller through its levels' points (result `tail`), bars at +-1.96 CoV in log P (the
    levels' log-normal 95 % intervals), the envelope at 1 - probability marked."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, r in per.items():
        tail = r.get("tail") or []
        x = np.array([t["intensity"] for t in tail], float)
        p = np.array([t["probability_violated"] for t in tail], float)
        cov = np.array([np.nan if t["cov"] is None else t["cov"] for t in tail], float)
        keep = p > 0
        s = np.sqrt(np.log1p(cov[keep] ** 2)) * 1.959963984540054
        err = np.vstack([p[keep] * (1 - np.exp(-s)), p[keep] * (np.exp(s) - 1)])
        line = ax.errorbar(x[keep], p[keep], yerr=err, marker="o", ms=3, lw=1.0, capsize=2,
                           label=label(name))  # fmt: skip
        ax.plot([r["tolerated_intensity"]], [1 - probability], marker="x", ms=8,
                color=line[0].get_color())  # fmt: skip
    ax.axhline(1 - probability, color="0.5", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("intensity sigma_w [m/s]")
    ax.set_ylabel(f"P(violated): not ({limit})")
    ax.set_title(f"subset simulation; x: the envelope at P = {1 - probability:g}", fontsize=9)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)
