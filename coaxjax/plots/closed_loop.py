"""Closed-loop figures in the style of the paper's Figures 2-21."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from coaxjax.laws import LAWS, REGISTRY
from coaxjax.results import save_figure

RAD2DEG = 180.0 / np.pi
AXES = {"roll": (6, 0, r"$\phi$"), "pitch": (7, 1, r"$\theta$")}


def label(name: str) -> str:
    """Display name of controller `name` (the registry's label; an unknown name as it is)."""
    spec = REGISTRY.get(name)
    return name if spec is None else spec.label


def law_label(name: str, form: str | None = None) -> str:
    """Display name of controller `name` in `form` (None: the factory's default form): what
    the law is in that form (registry form labels; controllers/smc2.py, hosm.py)."""
    from coaxjax import controllers as ctl

    if name not in REGISTRY:
        return name
    form = ctl.default_form(name) if form is None else form
    return REGISTRY[name].form_label(form)


def attitude_responses(
    trajs: Mapping[str, Mapping[str, np.ndarray]],
    axis: str,
    path: Path,
    labels: Mapping[str, str] | None = None,
):
    """Every controller's roll (Fig. 2) or pitch (Fig. 10) response against ITS OWN reference
    (each law's outer loop and command filter produce their own desired angle): one panel per
    controller (small multiples, shared axes, legible for seven laws), angle solid, its desired
    angle dashed, and the tracking error angle - desired on the lower panel of each pair."""
    i_state, i_ref, sym = AXES[axis]
    names = list(trajs)
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 1.5 * len(names) + 0.8), sharex=True,
                             squeeze=False)  # fmt: skip
    for row, name in zip(axes, names, strict=True):
        tr = trajs[name]
        ang, ref = tr["state"][:, i_state] * RAD2DEG, tr["att_ref"][:, i_ref] * RAD2DEG
        row[0].plot(tr["t"], ref, "k--", lw=1.0, label="its desired")
        row[0].plot(tr["t"], ang, lw=0.9, label=(labels or {}).get(name, label(name)))
        row[0].set_ylabel(f"{sym} [deg]", fontsize=7)
        row[0].legend(fontsize=6, loc="upper right")
        row[1].plot(tr["t"], ang - ref, lw=0.8, color="C3")
        row[1].set_ylabel("error [deg]", fontsize=7)
        row[1].set_title((labels or {}).get(name, label(name)), fontsize=7, loc="left")
        for a in row:
            a.grid(alpha=0.3)
            a.tick_params(labelsize=6)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(f"Response in {axis} angle (with gusts): each law against its own reference")
    fig.tight_layout()
    return save_figure(fig, path)


def control_signal(
    tr: Mapping[str, np.ndarray],
    name: str,
    axis: str,
    path: Path,
    labels: Mapping[str, str] | None = None,
):
    """One controller's torque in one axis (Figs. 3-9, 11-17)."""
    i = AXES[axis][1]
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(tr["t"], tr["torque"][:, i] * 1e3, lw=0.7)
    tau = r"$\tau_\phi$" if axis == "roll" else r"$\tau_\theta$"
    ax.set(
        xlabel="t [s]",
        ylabel=f"{tau} [mN m]",
        title=f"{(labels or {}).get(name, label(name))}: control in {axis}",
    )
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def position_responses(
    trajs: Mapping[str, Mapping[str, np.ndarray]],
    path: Path,
    labels: Mapping[str, str] | None = None,
):
    """x, y, z responses of every controller against the path (Figs. 18-20)."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    first = next(iter(trajs.values()))
    for j, (ax, coord) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(first["t"], first["pos_ref"][:, j], "k--", lw=1.2, label="desired")
        for name, tr in trajs.items():
            ax.plot(tr["t"], tr["state"][:, j], lw=0.9, label=(labels or {}).get(name, label(name)))
        ax.set_ylabel(f"{coord} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Position responses (with gusts)")
    return save_figure(fig, path)


def path_3d(
    trajs: Mapping[str, Mapping[str, np.ndarray]],
    path: Path,
    labels: Mapping[str, str] | None = None,
):
    """The flown paths in 3D (Fig. 21)."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    first = next(iter(trajs.values()))
    ref = first["pos_ref"]
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.2, label="desired")
    for name, tr in trajs.items():
        s = tr["state"]
        ax.plot(s[:, 0], s[:, 1], s[:, 2], lw=0.8, label=(labels or {}).get(name, label(name)))
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="Trajectory in 3D (with gusts)")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def closed_loop_figures(
    trajs: Mapping[str, Mapping[str, np.ndarray]],
    out: Path,
    forms: Mapping[str, str | None] | None = None,
) -> list[Path]:
    """Every paper-style figure for the given trajectories; returns the files written.
    forms: controller -> its form in the run (None / missing: the default form), for labels
    that say what each law is (`law_label`)."""
    out = Path(out)
    labels = {n: law_label(n, (forms or {}).get(n)) for n in trajs}
    files = [
        attitude_responses(trajs, "roll", out / "fig02_roll.png", labels),
        attitude_responses(trajs, "pitch", out / "fig10_pitch.png", labels),
    ]
    order = [spec.name for spec in LAWS]
    for axis, start in (("roll", 3), ("pitch", 11)):
        for name in trajs:
            n = start + (order.index(name) if name in order else len(order))
            files.append(
                control_signal(
                    trajs[name], name, axis, out / f"fig{n:02d}_{axis}_{name}.png", labels
                )
            )
    files.append(position_responses(trajs, out / "fig18-20_xyz.png", labels))
    files.append(path_3d(trajs, out / "fig21_path3d.png", labels))
    return files
