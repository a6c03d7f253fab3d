"""Sweep figures: metrics against intensity with CI bands, distributions, failure rates and
the gust-tolerance envelope."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from coaxjax.plots.closed_loop import label
from coaxjax.results import save_figure


def metric_vs_intensity(
    rows: list[dict],
    metric: str,
    unit: str,
    path: Path,
    gain_set: str,
    onsets: dict[str, dict[str, Any]] | None = None,
):
    """Mean and 95 % CI of `metric` per controller against intensity, each curve drawn up to
    its law's failure onset (beyond it the survivors' mean is not the law's; an x marks the
    first intensity past it); a log axis where the drawn means span more than a decade."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    drawn = []
    for c in ctrls:
        rs = [r for r in rows if r["controller"] == c and r["metric"] == metric
              and r["gain_set"] == gain_set]  # fmt: skip
        x = np.array([r["intensity"] for r in rs])
        m = np.array([r["mean"] for r in rs])
        lo = np.array([r["ci_low"] for r in rs])
        hi = np.array([r["ci_high"] for r in rs])
        onset = None if onsets is None else onsets[c][gain_set]["intensity"]
        keep = np.ones(x.size, bool) if onsets is None else (
            np.zeros(x.size, bool) if onset is None else x <= onset)  # fmt: skip
        (line,) = ax.plot(x[keep], m[keep], "o-", ms=3, label=label(c))
        ax.fill_between(x[keep], lo[keep], hi[keep], color=line.get_color(), alpha=0.2)
        past = np.flatnonzero(~keep)
        if past.size and np.isfinite(m[past[0]]):
            ax.plot(x[past[0]], m[past[0]], "x", color=line.get_color(), ms=7)
        drawn.extend(v for v in m[keep] if np.isfinite(v) and v > 0)
    if drawn and max(drawn) > 10 * min(drawn):
        ax.set_yscale("log")
    ax.set(xlabel="gust intensity sigma_w [m/s] (each in its own mean wind where the scenario "
           "says so)", ylabel=f"{metric} [{unit}]",
           title=f"{metric}: mean and 95% bootstrap CI ({gain_set} gains), up to each law's "
           "failure onset (x: past it)")  # fmt: skip
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    return save_figure(fig, path)


def distributions(ds, metric: str, unit: str, path: Path, gain_set: str):
    """Box plots of the per-realisation metric per controller at every intensity."""
    n_int = ds.sizes["intensity"]
    fig, axes = plt.subplots(1, n_int, figsize=(3 * n_int, 4), sharey=True, squeeze=False)
    ctrls = [str(c) for c in ds.controller.values]
    for j, ax in enumerate(axes[0]):
        data = []
        for c in ctrls:
            v = ds[metric].sel(controller=c, gain_set=gain_set).isel(intensity=j).values
            data.append(v[np.isfinite(v)])
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(ctrls) + 1), [label(c) for c in ctrls], rotation=70,
                      fontsize=7)  # fmt: skip
        ax.set_title(f"{str(ds.intensity_label.values[j])} ({float(ds.intensity[j]):.2g} m/s)",
                     fontsize=8)  # fmt: skip
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].set_ylabel(f"{metric} [{unit}]")
    fig.suptitle(f"Distribution of {metric} over realisations (failed excluded)")
    return save_figure(fig, path)


def failure_rates(ds, path: Path):
    from coaxjax.stats import wilson_interval

    fig, ax = plt.subplots(figsize=(8, 4))
    x = ds.intensity.values
    for c in ds.controller.values:
        f = ds["failed"].sel(controller=c).values.astype(bool)  # (I, G, R)
        k = f.reshape(f.shape[0], -1).sum(axis=1)
        n = f.reshape(f.shape[0], -1).shape[1]
        rate = k / n
        ci = np.array([wilson_interval(int(ki), n) for ki in k])
        (line,) = ax.plot(x, rate * 100, "o-", ms=3, label=label(str(c)))
        ax.fill_between(x, ci[:, 0] * 100, ci[:, 1] * 100, color=line.get_color(), alpha=0.2)
    ax.set(xlabel="gust intensity [m/s]", ylabel="failure rate [%]",
           title="Failure rate (Wilson 95% CI)")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return save_figure(fig, path)


def envelope(env: dict[str, dict[str, Any]], spec: Any, path: Path):
    fig, ax = plt.subplots(figsize=(8, 4))
    ctrls = list(env)
    sets = list(next(iter(env.values())))
    width = 0.8 / max(1, len(sets))
    edge = max(spec.intensities) if len(spec.intensities) else None
    for k, g in enumerate(sets):
        vals = [env[c][g] if env[c][g] is not None else 0.0 for c in ctrls]
        x = np.arange(len(ctrls)) + k * width
        bars = ax.bar(x, vals, width, label=g)
        # a value at the grid's top is a lower bound, not the answer: hatched, labelled ">="
        # (coaxjax envelope searches for the answer); None: not even the lowest intensity
        for xi, v, c, bar in zip(x, vals, ctrls, bars, strict=True):
            if env[c][g] is None:
                ax.annotate("none", (xi, 0.0), ha="center", va="bottom", fontsize=7)
            elif edge is not None and env[c][g] >= edge:
                bar.set_hatch("//")
                ax.annotate(f">= {v:g}", (xi, v), ha="center", va="bottom", fontsize=7)
    ax.set_xticks(np.arange(len(ctrls)) + 0.4 - width / 2, [label(c) for c in ctrls],
                  rotation=30, fontsize=8)  # fmt: skip
    ax.set(ylabel="largest tolerated intensity [m/s]\n(hatched, >=: the grid's top, at least)",
           title=f"Gust-tolerance envelope: P({spec.envelope_metric} <= "
           f"{spec.envelope_threshold:g}) >= {spec.envelope_probability:g}")  # fmt: skip
    ax.grid(alpha=0.3, axis="y")
    if len(sets) > 1:
        ax.legend(fontsize=7)
    return save_figure(fig, path)


def failure_onset(onsets: dict[str, dict[str, Any]], spec: Any, path: Path):
    """Each law's failure onset (largest intensity with P(failure) <= 1 %): the point and its
    95 % interval [lower, upper]; an arrow where the onset lies at or past the grid's top."""
    fig, ax = plt.subplots(figsize=(8, 0.5 + 0.45 * len(onsets) * len(spec.gain_sets)))
    top, first = max(spec.intensities), min(spec.intensities)
    y = 0
    ticks, names = [], []
    for c, per in onsets.items():
        for g, o in per.items():
            if o["at_most"]:
                ax.annotate(f"fails at {first:g}", (first, y), va="center", fontsize=7)
            else:
                lo = first if o["lower"] is None else o["lower"]
                up = o["upper"] if o["upper"] is not None else o["intensity"]
                ax.plot([lo, up], [y, y], "-", color="C0", lw=3, alpha=0.5)
                ax.plot(o["intensity"], y, "o", color="C0")
                if o["at_least"]:
                    ax.annotate("", (top * 1.06 + 0.05, y), (top, y),
                                arrowprops={"arrowstyle": "->"})  # fmt: skip
            ticks.append(y)
            names.append(label(c) + (f" ({g})" if len(spec.gain_sets) > 1 else ""))
            y += 1
    ax.set_yticks(ticks, names, fontsize=8)
    ax.invert_yaxis()
    ax.set(xlabel="gust intensity sigma_w [m/s]",
           title="Failure onset: largest intensity with P(failure) <= 1 % (dot) and its 95 % "
           "interval (bar); arrow: at the grid's top, at least")  # fmt: skip
    ax.title.set_fontsize(9)
    ax.set_xlim(min(0.0, first), top * 1.12 + 0.1)
    for x in spec.intensities:
        ax.axvline(x, color="0.85", lw=0.5, zorder=0)
    return save_figure(fig, path)


def sweep_figures(ds, rows, env, spec, out: Path, onsets=None, metrics=None) -> list[Path]:
    """The figures of a 1-D sweep: one metric-vs-intensity plot per metric of `metrics`
    (default: metrics.SUMMARY_METRICS), the distributions, failure rates, envelope, onset."""
    from coaxjax.metrics import SUMMARY_METRICS, UNITS

    out = Path(out)
    g0 = spec.gain_sets[0].name
    files = [metric_vs_intensity(rows, m, UNITS[m], out / f"{m}_vs_intensity.png", g0, onsets)
             for m in metrics or SUMMARY_METRICS]  # fmt: skip
    files.append(distributions(ds, "l2_error_roll", "deg", out / "distributions_roll.png", g0))
    files.append(distributions(ds, "l2_error_pitch", "deg", out / "distributions_pitch.png", g0))
    files.append(failure_rates(ds, out / "failure_rate.png"))
    files.append(envelope(env, spec, out / "tolerance_envelope.png"))
    if onsets is not None:
        files.append(failure_onset(onsets, spec, out / "failure_onset.png"))
    return files


def wind_map(ds, quantity: str, spec: Any, path: Path):
    """One panel per law over the mean wind x intensity grid (first gain set): each cell's
    P(failure) (`quantity` "failed") or mean of a metric over the surviving realisations (log
    colour scale), as coloured cells with labelled contour lines; the P(failure) = 1 % contour
    (each wind's failure onset) in black; the region where Taylor's hypothesis fails
    (V < 3 sigma_u: not flown) hatched."""
    from matplotlib.colors import LogNorm, Normalize

    from coaxjax.metrics import UNITS
    from coaxjax.stats import MAX_FAILURE_RATE

    g0 = spec.gain_sets[0].name
    ctrls = [str(c) for c in ds.controller.values]
    x, y = ds.intensity.values, ds.mean_wind.values
    X, Y = np.meshgrid(x, y)  # (W, I)
    flown = ds.taylor_holds.values
    fail = {c: ds["failed"].sel(controller=c, gain_set=g0).values.mean(axis=-1) for c in ctrls}
    if quantity == "failed":
        vals = {c: np.where(flown, fail[c], np.nan) for c in ctrls}
        norm, what = Normalize(0.0, 1.0), "P(failure)"
        levels = [0.05, 0.2, 0.5, 0.8]
    else:
        vals = {}
        for c in ctrls:  # the mean over the realisations that did not fail, NaN if none
            v = ds[quantity].sel(controller=c, gain_set=g0).values
            n = np.isfinite(v).sum(axis=-1)
            vals[c] = np.where(n > 0, np.nansum(v, axis=-1) / np.maximum(n, 1), np.nan)
        pos = np.concatenate([v[np.isfinite(v) & (v > 0)] for v in vals.values()])
        lo, hi = (pos.min(), pos.max()) if pos.size else (1e-3, 1.0)
        norm = LogNorm(lo, max(hi, 10 * lo))
        what = f"mean {quantity} [{UNITS[quantity]}] (survivors)"
        levels = None  # per panel: the decades and their halves inside its range
    cols = min(4, len(ctrls))
    rows = -(-len(ctrls) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows + 0.6), squeeze=False,
                             sharex=True, sharey=True, constrained_layout=True)  # fmt: skip
    ratio = _taylor_speed_per_sigma_w(spec)  # V at which Taylor just holds, per m/s of sigma_w
    contour = X.shape[0] >= 2 and X.shape[1] >= 2
    for ax, c in zip(axes.flat, ctrls, strict=False):
        v = np.ma.masked_invalid(vals[c])
        im = ax.pcolormesh(_edges(x), _edges(y), v, norm=norm, cmap="viridis")
        if contour and np.isfinite(vals[c]).sum() >= 4:
            lv = levels
            if lv is None:
                fin = vals[c][np.isfinite(vals[c]) & (vals[c] > 0)]
                lv = [d * m for d in 10.0 ** np.arange(-4, 4) for m in (1, 3)
                      if fin.min() < d * m < fin.max()]  # fmt: skip
            if lv:
                cs = ax.contour(X, Y, v, levels=lv, colors="w", linewidths=0.6)
                ax.clabel(cs, fontsize=6, fmt="%.3g")
            f = np.ma.masked_array(fail[c], ~flown)
            if f.min() < MAX_FAILURE_RATE < f.max():
                ax.contour(X, Y, f, levels=[MAX_FAILURE_RATE], colors="k", linewidths=1.4)
        if ratio is not None and (~flown).any():  # below V = 3 sigma_u(sigma_w): not flown
            xs = np.linspace(_edges(x)[0], _edges(x)[-1], 50)
            ax.fill_between(xs, y.min() - 1.0, ratio * xs, facecolor="none", hatch="///",
                            edgecolor="0.5", linewidth=0.0)  # fmt: skip
            ax.set_ylim(_edges(y)[0], _edges(y)[-1])
        ax.set_title(label(c), fontsize=9)
    for ax in axes.flat[len(ctrls) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("gust intensity sigma_w [m/s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("mean wind [m/s at the vehicle]")
    fig.colorbar(im, ax=axes, shrink=0.8, label=what)
    fig.suptitle(f"{what} per cell ({g0} gains, {ds.sizes['realisation']} realisations per "
                 "cell)\nblack line: P(failure) = 1 %; hatched: V < 3 sigma_u, Taylor's "
                 "hypothesis fails (not flown)", fontsize=9)  # fmt: skip
    return save_figure(fig, path)


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges around the grid values v (ascending): midway between neighbours, half a
    spacing beyond the ends (0.25 on each side of a single value)."""
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] - 0.25, v[0] + 0.25])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def _taylor_speed_per_sigma_w(spec: Any) -> float | None:
    """3 sigma_u / sigma_w [-]: the mean wind [m/s] below which Taylor's hypothesis fails, per
    m/s of sigma_w (None for a gust model without it)."""
    from coaxjax.gusts import TURBULENCE, gust_parameters, mil

    if spec.gust not in TURBULENCE:
        return None
    sc = spec.scenario
    p = gust_parameters(spec.gust, 1.0, **{"altitude": sc.path.altitude, "airspeed": 1.0,
                                           **dict(sc.gust_options)})  # fmt: skip
    return mil.TAYLOR_MIN_RATIO * float(p["sigma"][0])


def wind_map_figures(ds, spec: Any, out: Path) -> list[Path]:
    """The maps of a mean wind x intensity sweep: P(failure), and the mean roll and pitch L2
    errors (wind_map_<quantity>.png)."""
    out = Path(out)
    return [wind_map(ds, q, spec, out / f"wind_map_{q}.png")
            for q in ("failed", "l2_error_roll", "l2_error_pitch")]  # fmt: skip
