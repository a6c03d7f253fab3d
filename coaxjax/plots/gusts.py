"""Gust record figure: time series of (u, v, w) and their Welch PSD against the analytic PSD."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from coaxjax.results import save_figure

AXES = ("u (x)", "v (y)", "w (z)")
COLORS = ("tab:blue", "tab:orange", "tab:green")
MAX_PLOT_POINTS = 20_000  # the time-series panel is decimated to at most this many samples


def gust_figure(
    t: np.ndarray,
    wind: np.ndarray,
    freqs: np.ndarray,
    psd: np.ndarray,
    *,
    analytic: np.ndarray | None = None,
    analytic_label: str = "analytic",
    reference: np.ndarray | None = None,
    reference_label: str = "reference",
    title: str = "",
) -> Any:
    """Figure with two panels.

    t: (N,) [s]; wind: (3, N) [m/s]; freqs: (F,) [Hz]; psd: (3, F) Welch estimate
    [(m/s)^2/Hz]; analytic, reference: optional (3, F) spectra drawn dashed / dotted.
    """
    fig, (ax_t, ax_f) = plt.subplots(2, 1, figsize=(9, 7.5))
    stride = max(1, len(t) // MAX_PLOT_POINTS)
    for i in range(3):
        ax_t.plot(t[::stride], wind[i, ::stride], lw=0.7, color=COLORS[i], label=AXES[i])
    ax_t.set_xlabel("t [s]")
    ax_t.set_ylabel("gust [m/s]")
    ax_t.legend(loc="upper right", ncol=3, fontsize=8)
    ax_t.grid(alpha=0.3)

    keep = freqs > 0
    if not np.any(psd[:, keep] > 0):  # e.g. the "none" model: nothing to draw on log axes
        ax_f.text(0.5, 0.5, "zero PSD (no gust)", ha="center", va="center")
        ax_f.set_xlabel("f [Hz]")
        if title:
            fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        return fig
    for i in range(3):
        ax_f.loglog(
            freqs[keep], psd[i, keep], lw=0.7, alpha=0.6, color=COLORS[i], label=f"{AXES[i]} Welch"
        )
        if analytic is not None:
            ax_f.loglog(freqs[keep], analytic[i, keep], "--", lw=1.5, color=COLORS[i], zorder=3)
        if reference is not None:
            ax_f.loglog(freqs[keep], reference[i, keep], ":", lw=1.5, color=COLORS[i], zorder=3)
    if analytic is not None:
        ax_f.plot([], [], "k--", label=analytic_label)
    if reference is not None:
        ax_f.plot([], [], "k:", label=reference_label)
    ax_f.set_xlabel("f [Hz]")
    ax_f.set_ylabel("one-sided PSD [(m/s)$^2$/Hz]")
    ax_f.legend(loc="lower left", fontsize=8)
    ax_f.grid(alpha=0.3, which="both")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def save_gust_figure(path: str | Path, *args: Any, **kwargs: Any) -> Path:
    """`gust_figure(*args, **kwargs)` saved atomically to `path` (format from the suffix)."""
    return save_figure(gust_figure(*args, **kwargs), path)
