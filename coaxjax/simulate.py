"""`coaxjax simulate`: one closed-loop realisation per controller, its metrics and figures."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from coaxjax import controllers as ctl
from coaxjax.config import ConfigError, Scenario, load_scenario
from coaxjax.metrics import METRIC_KEYS, UNITS
from coaxjax.rollout import make_rollout, realisation_keys

RECORD_HZ = 100.0  # trajectory decimation for files and figures


def resolve_controllers(names: str | Sequence[str], source: str = "--controller") -> list[str]:
    """'all', one name, comma-separated names or a list of names -> validated list in the
    canonical order."""
    if isinstance(names, str):
        names = list(ctl.CONTROLLERS) if names == "all" else [n.strip() for n in names.split(",")]
    for n in names:
        if n not in ctl.CONTROLLERS:
            raise ConfigError(source, "", f"unknown controller {n!r} (allowed: all, "
                              + ", ".join(ctl.CONTROLLERS) + ")")  # fmt: skip
    return [n for n in ctl.CONTROLLERS if n in names]


def resolve_gains(
    names: Sequence[str], gains_file: str | Path | None, scenario: Scenario | None = None
) -> dict[str, Any]:
    """Gains per controller: all from `gains_file` when one is given (a controller it lacks
    raises ConfigError naming the file: never a silent fallback), else the defaults of the
    law's form in `scenario` (its `[controllers.<name>] form`; None: the default form)."""
    if not gains_file:

        def form(n: str) -> str | None:
            return None if scenario is None else scenario.settings_for(n).get("form")

        return {n: ctl.default_gains(n, form(n)) for n in names}
    loaded = ctl.load_gains(gains_file)
    missing = [n for n in names if n not in loaded]
    if missing:
        raise ConfigError(
            gains_file,
            "",
            f"no gains for {', '.join(missing)} (the file has: {', '.join(loaded) or 'none'}); "
            "add them, or choose controllers the file has",
        )
    return {n: loaded[n] for n in names}


def override_gust(scenario: Scenario, gust: str | None, intensity: str | None) -> Scenario:
    """Apply --gust / --intensity overrides (validated by the gust registry)."""
    from coaxjax.gusts import GUSTS, resolve_intensity

    name = scenario.gust
    if gust is not None:
        if gust not in GUSTS:
            raise ConfigError("--gust", "", f"unknown gust model {gust!r} (allowed: "
                              + ", ".join(GUSTS) + ")")  # fmt: skip
        name = gust
    value = scenario.intensity if intensity is None else intensity
    value = resolve_intensity(name, value, "--intensity")
    flag = "--intensity" if intensity is not None else "--gust"
    # the wind of that intensity (or the scenario's fixed one), Taylor's hypothesis at it
    return scenario.with_gust(name).at_intensity(value, flag, "")


def metrics_dict(metrics: Any) -> dict[str, Any]:
    """Metrics NamedTuple of scalars -> {key: python value}."""
    d = {k: np.asarray(getattr(metrics, k)).item() for k in METRIC_KEYS}
    d["failed"] = bool(d["failed"])
    return d


def simulate_one(
    scenario: Scenario, name: str, gains: Any, seed: int, record_hz: float = RECORD_HZ
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """One realisation (index 0 at intensity index 0 of `seed`): (metrics dict, trajectory)."""
    every = max(1, int(round(1.0 / (record_hz * scenario.control_dt))))
    while scenario.n_steps % every:
        every -= 1
    run = jax.jit(make_rollout(scenario, name, record_every=every))
    key = realisation_keys(seed, 0, np.arange(1))[0]
    out = run(gains, key, scenario.intensity)
    traj = {k: np.asarray(v) for k, v in out.trajectory._asdict().items()}
    return metrics_dict(out.metrics), traj


def run_simulate(
    config: str | Path = "paper",
    controller: str = "all",
    gust: str | None = None,
    intensity: str | None = None,
    seed: int = 0,
    gains: str | Path | None = None,
    out: str | Path = "out/simulate",
) -> dict[str, Any]:
    """Simulate every requested controller on one gust realisation; write files to `out`."""
    from coaxjax import results
    from coaxjax.plots.closed_loop import closed_loop_figures
    from coaxjax.rundir import make_out

    scenario = override_gust(load_scenario(config), gust, intensity)
    names = resolve_controllers(controller)
    gain_sets = resolve_gains(names, gains or scenario.gains, scenario)
    out = make_out(out)  # before the flights: an --out that cannot be created is refused
    per, trajs = {}, {}
    for name in names:
        per[name], trajs[name] = simulate_one(scenario, name, gain_sets[name], seed)
    write_trajectories(out / "trajectory.npz", trajs)
    figures = closed_loop_figures(
        trajs, out, {n: scenario.settings_for(n).get("form") for n in trajs}
    )
    summary = {
        "command": "simulate",
        "scenario": scenario.to_dict(),
        "turbulence": scenario.turbulence(),
        "seed": seed,
        "units": UNITS,
        "controllers": per,
        "gains": {n: ctl.gains_to_dict(n, gain_sets[n]) for n in names},
        "files": ["trajectory.npz", *[f.name for f in figures]],
    }
    results.write_summary(out, summary)
    return summary


def write_trajectories(path: Path, trajs: Mapping[str, Mapping[str, np.ndarray]]) -> Path:
    """trajectory.npz with arrays '<controller>/<field>' (fields of rollout.Trajectory)."""
    from coaxjax import results

    flat = {f"{n}/{k}": v for n, tr in trajs.items() for k, v in tr.items()}
    return results.write_npz(path, **flat)
