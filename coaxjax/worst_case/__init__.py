"""Worst-case gust search through the differentiable loop: `coaxjax worst-case`.

Certification-style clearance (COFCLUO's optimisation-based clearance, Menon et al. 2007;
J. G. Jones's statistical discrete gust): within a bounded gust family, find the gust that
maximises a metric of the closed loop, and compare with random search (and, for the 1-cosine
family, a product grid) at the same budget of simulations (docs/stress.md).

Families:
* `one_minus_cosine` (`discrete`): the family a sweep with the scenario's 1-cosine gust draws
  (amplitude fraction, length d_m, hold h, onset t_0 in their option intervals; the direction
  option), sigmoid-bounded variables, forward-mode gradients;
* `dryden` (`turbulence`): the design point of inverse FORM, the filters' standard-normal input
  xi maximising the metric on the sphere ||xi|| = beta = Phi^-1(1 - p), reverse-mode
  gradients; and the failure's design point along the worst direction.
The search itself (`search`): global samples, multi-start Adam ascent with smoothed signs,
refinement; every reported value comes from the exact law (eps = 0). The worst 1-cosine gust is
written as a scenario TOML that `coaxjax simulate --config` replays, and the reported
`worst_metric` is that replay's value; the worst turbulence as its xi (.npy) and a scenario
TOML whose `[gust] noise_file` names it, replayed the same way.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coaxjax.config import Scenario
from coaxjax.metrics import UNITS
from coaxjax.rollout import realisation_keys
from coaxjax.studies import Run, Study, run_study
from coaxjax.validation import ConfigError
from coaxjax.worst_case import turbulence
from coaxjax.worst_case.discrete import (
    Family,
    active_variables,
    discrete_space,
    family_gust,
    family_record,
    grid_variables,
    make_discrete_functions,
    one_minus_cosine_family,
    params_record,
    replay_toml,
    sample_variables,
    to_params,
)
from coaxjax.worst_case.replay import turbulence_replay_toml
from coaxjax.worst_case.search import (
    DERIVED_METRICS,
    METRICS,
    check_metric,
    objective,
    point_search,
    random_search,
    reported,
    search,
    sense,
    split_budget,
)

__all__ = [
    "GUSTS",
    "REPLAY_TOLERANCE",
    "METRICS",
    "Family",
    "active_variables",
    "check_metric",
    "family_gust",
    "grid_variables",
    "make_discrete_functions",
    "objective",
    "one_minus_cosine_family",
    "replay_difference",
    "replay_warnings",
    "run_worst_case",
    "sample_variables",
    "split_budget",
    "to_params",
]

GUSTS = ("one_minus_cosine", "dryden")
DEFAULT_CONFIGS = {"one_minus_cosine": "worst_case_realistic", "dryden": "worst_case_turbulence"}
DEFAULT_METRIC = "l2_error_roll"
DEFAULT_BUDGET = 1000


def worst_case_scenario(scenario: Scenario, gust: str) -> Scenario:
    """The scenario whose family is searched: its own gust when it is `gust`, otherwise
    `gust` with its defaults at the scenario's intensity number (as `simulate --gust`)."""
    from coaxjax.simulate import override_gust

    if gust not in GUSTS:
        raise ConfigError("--gust", "", f"unknown gust {gust!r} (allowed: {', '.join(GUSTS)})")
    return override_gust(scenario, gust if scenario.gust != gust else None, None)


def _metric_of(metrics: dict[str, Any], metric: str) -> float:
    if metric in DERIVED_METRICS:
        return max(metrics[k] for k in DERIVED_METRICS[metric])
    return metrics[metric]


def _finite(v: float) -> float | None:  # JSON has no inf
    return v if math.isfinite(v) else None


def _comparison(found: dict, rnd: dict, grid: dict | None, metric: str) -> dict[str, Any]:
    """The summary fields comparing the search with random search (and the grid), as values
    of the metric (ranking values converted back: `search.reported`)."""
    rec = {
        "search_worst": reported(found["value"], metric),
        "search_failed": found["value"] == math.inf,
        "simulations": found["simulations"],
        "search_phases": {k: reported(v, metric) for k, v in found["phases"].items()},
        "budget_split": found["budget_split"],
        "random_search_worst": reported(rnd["value"], metric),
        "random_search_failed": rnd["value"] == math.inf,
        "random_search_simulations": rnd["simulations"],
        "grid_worst": None if grid is None else reported(grid["value"], metric),
        "grid_failed": None if grid is None else grid["value"] == math.inf,
        "grid_simulations": 0 if grid is None else grid["simulations"],
    }
    return rec


# relative: the replay and the search's own flight of one gust agree to 1e-4 (float32 rounding
# of two programs; tests/test_worst_case.py) unless the flight is chaotic in the gust
REPLAY_TOLERANCE = 1e-3


def replay_difference(replayed: float | None, found: float | None) -> float | None:
    """(replay - found) / |found| of the worst metric: the replay's value (`worst_metric`)
    against the value the search found for the same gust, None where either failed."""
    if replayed is None or found is None or found == 0:
        return None
    return (replayed - found) / abs(found)


def replay_warnings(per: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """A warning per controller whose replay differs from its search's value by more than
    REPLAY_TOLERANCE: its worst case is resolved only to about that difference."""
    out = []
    for name, r in per.items():
        d = r.get("replay_difference")
        if d is not None and abs(d) > REPLAY_TOLERANCE:
            out.append(f"{name}: the replay of its worst gust gives {r['metric']} = "
                       f"{r['worst_metric']:.4g} {r['unit']}, {d:+.1%} from the value the "
                       "search found for that gust: the flight is that sensitive to float32 "
                       "rounding, so its worst case is resolved only to about that "
                       '(docs/stress.md, "Replay")')  # fmt: skip
    return out


def _replayed(metrics: dict[str, Any], metric: str, found: float) -> dict[str, Any]:
    """The summary fields of the replay's `metrics` (found: the ranking value the search had
    for the replayed gust)."""
    failed = bool(metrics["failed"])
    worst = None if failed else _metric_of(metrics, metric)
    return {
        "metric": metric,
        "unit": UNITS[DERIVED_METRICS[metric][0]] if metric in DERIVED_METRICS else UNITS[metric],
        "worst_metric": worst,
        "failed": failed,
        "failure_time": _finite(metrics["failure_time"]) if failed else None,
        "replay_difference": replay_difference(worst, reported(found, metric)),
    }


def _search_and_random(fns, space, budget: int, seed: int, progress) -> tuple[dict, dict, dict]:
    """The search and random search at the same budget, with their wall times [s]."""
    t = time.perf_counter()
    found = search(fns, space, budget, seed, progress)
    t_search = time.perf_counter() - t
    rnd = random_search(fns, space, budget, seed)
    wall = {"search": t_search, "random_search": time.perf_counter() - t - t_search}
    return found, rnd, wall


def discrete_controller(
    scenario: Scenario, controller: str, gains: Any, metric: str, budget: int, seed: int,
    out: Path, progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Search, compare and replay one controller on the 1-cosine family; writes
    DIR/worst_<controller>.toml. Returns its summary record (plus '_arrays' for the npz)."""
    from coaxjax import results
    from coaxjax.config import load_scenario
    from coaxjax.simulate import simulate_one

    family = one_minus_cosine_family(scenario)
    key = realisation_keys(seed, 0, np.arange(1))[0]  # the realisation `simulate --seed` runs
    fns = make_discrete_functions(scenario, controller, gains, family, metric, key)
    space = discrete_space(family)
    found, rnd, wall = _search_and_random(fns, space, budget, seed, progress)
    grid = point_search(fns, grid_variables(family, budget))
    best = max((found, rnd, grid), key=lambda r: r["value"])  # report the worst seen
    data = replay_toml(scenario, family, best["z"], controller)
    path = results.write_toml(out / f"worst_{controller}.toml", data)
    metrics, traj = simulate_one(load_scenario(path), controller, gains, seed)
    return {
        **_replayed(metrics, metric, best["value"]),
        "found_by": "search" if best is found else ("random" if best is rnd else "grid"),
        **_comparison(found, rnd, grid, metric),
        **params_record(family, best["z"]),
        "replay": {"config": path.name, "seed": seed, "metrics": metrics},
        "wall_s": wall,
        "_arrays": {**traj, "search_history": sense(metric) * found["history"]},
    }


def turbulence_controller(
    scenario: Scenario, controller: str, gains: Any, metric: str, budget: int, seed: int,
    out: Path, progress: Callable[[int], None] | None = None,
    exceedance: float = turbulence.DEFAULT_EXCEEDANCE,
) -> dict[str, Any]:  # fmt: skip
    """The turbulence design point (inverse FORM) and the failure's along its direction for one
    controller;
    writes DIR/worst_<controller>_xi.npy and DIR/worst_<controller>.toml (its `[gust]
    noise_file` replays it with `coaxjax simulate --config`). Returns its summary record
    (plus '_arrays')."""
    from coaxjax import results
    from coaxjax.config import load_scenario
    from coaxjax.noise_space import gust_noise_shape
    from coaxjax.simulate import simulate_one

    shape = gust_noise_shape(scenario)
    dim = int(np.prod(shape))
    radius = turbulence.reliability_index(exceedance)  # inverse FORM: beta = Phi^-1(1 - p)
    key = realisation_keys(seed, 0, np.arange(1))[0]
    fns = turbulence.make_turbulence_functions(scenario, controller, gains, metric, key)
    space = turbulence.turbulence_space(shape, radius)
    found, rnd, wall = _search_and_random(fns, space, budget, seed, progress)
    best = max((found, rnd), key=lambda r: r["value"])
    failure = turbulence.most_probable_failure(fns, best["z"])
    xi_path = out / f"worst_{controller}_xi.npy"
    with results.atomic_path(xi_path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, np.asarray(best["z"], np.float32))
    data = turbulence_replay_toml(scenario, controller, xi_path.name)
    path = results.write_toml(out / f"worst_{controller}.toml", data)
    metrics, traj = simulate_one(load_scenario(path), controller, gains, seed)
    r_fail = failure["failure_beta"]
    return {
        **_replayed(metrics, metric, best["value"]),
        "found_by": "search" if best is found else "random",
        **_comparison(found, rnd, None, metric),
        "beta": radius,
        "form_probability": turbulence.form_probability(radius),
        "noise_dimension": dim,
        "failure_beta": r_fail,
        "failure_form_probability": None if r_fail is None else turbulence.form_probability(r_fail),
        "failure_search_simulations": failure["simulations"],
        "replay": {"config": path.name, "noise": xi_path.name, "seed": seed, "metrics": metrics},
        "wall_s": wall,
        "_arrays": {**traj, "search_history": sense(metric) * found["history"]},
    }


def summary_table(summary: dict[str, Any]) -> str:
    """summary.md: one row per controller, the worst case found by the search beside random
    search (and the grid) at the same budget, and the worst gust."""
    from coaxjax import results

    def val(v: Any, failed: Any) -> Any:
        return "failed" if failed else ("-" if v is None else float(v))

    per = summary["controllers"]
    turb = summary["request"]["gust"] == "dryden"
    head = ["controller", f"worst {summary['metric']}", "search", "random search"]
    head += ["failure beta (FORM P)"] if turb else ["grid", "V_m [m/s]", "d_m [m]", "h [m]",
                                               "t_0 [s]", "direction"]  # fmt: skip
    rows = []
    for n, r in per.items():
        row = [n, val(r["worst_metric"], r["failed"]), val(r["search_worst"], r["search_failed"]),
               val(r["random_search_worst"], r["random_search_failed"])]  # fmt: skip
        if turb:
            f = r["failure_beta"]
            row.append("none" if f is None else f"{f:.4g} ({r['failure_form_probability']:.2g})")
        else:
            d = ", ".join(f"{c:+.2f}" for c in r["direction"])
            row += [val(r["grid_worst"], r["grid_failed"]), r["amplitude"], r["length"],
                    r["hold"], r["onset"], f"({d})"]  # fmt: skip
        rows.append(row)
    return results.markdown_table(head, rows)


def _request(scenario: Scenario, gust: str, metric: str, budget: int, seed: int,
             exceedance: float) -> dict:  # fmt: skip
    """What a run computes (a resumed run must ask for the same)."""
    from coaxjax.rundir import file_digest

    src = scenario.source
    digest = file_digest(src) if src != "<defaults>" and Path(src).exists() else ""
    req = {"config": str(src), "config_sha256": digest, "gust": gust, "metric": metric,
           "budget": budget, "seed": seed}  # fmt: skip
    if scenario.gains:  # the scenario's gains file or --gains
        req |= {"gains": scenario.gains, "gains_sha256": file_digest(scenario.gains)}
    if gust == "dryden":
        req["exceedance"] = exceedance
    return req


def run_worst_case(
    controller: str | Sequence[str] = "all",
    gust: str = "one_minus_cosine",
    config: str | Path | None = None,
    budget: int = DEFAULT_BUDGET,
    metric: str = DEFAULT_METRIC,
    seed: int = 0,
    out: str | Path = "out/worst_case",
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    exceedance: float = turbulence.DEFAULT_EXCEEDANCE,
    gains: str | Path | None = None,
) -> dict[str, Any]:
    """`coaxjax worst-case`: the worst gust of the family for every requested controller.

    Writes DIR/summary.json, per controller DIR/worst_<controller>.toml (replayable by
    `coaxjax simulate --config`; turbulence: with the worst noise
    DIR/worst_<controller>_xi.npy as its `[gust] noise_file`), DIR/worst_case.npz (replayed
    trajectories and search histories, for the notebooks), DIR/worst_case.png and, per
    finished controller, DIR/controllers/<name>.npz; a `--resume` run keeps the finished
    controllers whose files are unchanged (coaxjax.studies: the record is in DIR/run.json).
    exceedance: the target probability p of the turbulence's design point
    (inverse FORM, beta = Phi^-1(1 - p)).
    gains (--gains): a gains TOML (e.g. a tuning's gains.toml or gains_w<i>.toml) replacing
    the scenario's `gains`; the replay TOML names it.
    """
    from tqdm.auto import tqdm

    from coaxjax import controllers as ctl
    from coaxjax import results
    from coaxjax.config import load_scenario
    from coaxjax.simulate import resolve_controllers, resolve_gains, write_trajectories
    from coaxjax.worker import call_interruptibly

    metric = check_metric(metric)
    if budget < 4:
        raise ConfigError("--budget", "", f"must be >= 4 simulations, got {budget}")
    names = resolve_controllers(controller)
    if gust not in GUSTS:
        raise ConfigError("--gust", "", f"unknown gust {gust!r} (allowed: {', '.join(GUSTS)})")
    if not 0.0 < exceedance < 0.5:  # p >= 1/2: beta <= 0, no design point (the sphere's min)
        raise ConfigError("--exceedance", "", f"must be a probability 0 < p < 0.5 (beta = "
                          f"Phi^-1(1 - p) > 0), got {exceedance}")  # fmt: skip
    scenario = worst_case_scenario(load_scenario(config or DEFAULT_CONFIGS[gust]), gust)
    if gains is not None:
        if not Path(gains).is_file():
            raise ConfigError("--gains", "", f"no gains file {gains}")
        scenario = scenario.replace(gains=str(gains))
    gains = resolve_gains(names, scenario.gains, scenario)
    request = _request(scenario, gust, metric, budget, seed, exceedance)
    bars: list = []  # made by the first search: a refused run prints no bar

    def bar() -> Any:
        if not bars:
            bars.append(tqdm(total=len(names) * budget, unit="sim", desc="worst-case search",
                             disable=not progress))  # fmt: skip
        return bars[0]

    def compute(name: str, run: Run) -> dict[str, Any]:
        bar().set_postfix_str(name)
        search = turbulence_controller if gust == "dryden" else discrete_controller
        extra = (exceedance,) if gust == "dryden" else ()
        rec = call_interruptibly(search, scenario, name, gains[name], metric, budget, seed,
                                 run.out, bar().update, *extra)  # fmt: skip
        results.write_npz(run.out / "controllers" / f"{name}.npz", **rec.pop("_arrays"))
        return rec

    def finish(per: dict[str, dict], run: Run) -> dict[str, Any]:
        for b in bars:
            b.close()
        arrays = {n: _arrays(run.out / "controllers" / f"{n}.npz") for n in names}
        write_trajectories(run.out / "worst_case.npz", arrays)
        from coaxjax.plots.worst_case import worst_case_figure

        fig = worst_case_figure(arrays, per, run.out / "worst_case.png")
        summary = {
            "command": "worst-case",
            "request": request,
            "scenario": scenario.to_dict(),
            "family": family_record(one_minus_cosine_family(scenario))
            if gust == "one_minus_cosine"
            else {
                "model": scenario.gust,
                "intensity": scenario.intensity,
                "form_probability": exceedance,
                "beta": turbulence.reliability_index(exceedance),
            },  # fmt: skip
            "metric": metric,
            "units": UNITS,
            "controllers": per,
            "gains": {n: ctl.gains_to_dict(n, gains[n]) for n in names},
            "files": [
                "worst_case.npz",
                fig.name,
                *[per[n]["replay"]["config"] for n in names],
                *[per[n]["replay"]["noise"] for n in names if "noise" in per[n]["replay"]],
                "summary.md",
            ],  # fmt: skip
            "replay": (
                f"coaxjax simulate --config DIR/worst_<controller>.toml --controller "
                f"<controller> --seed {seed}"
            ),
        }
        summary["warnings"] = replay_warnings(per)
        results.write_text(run.out / "summary.md", summary_table(summary))
        return summary

    study = Study("worst-case", request, tuple(names), compute, finish)
    try:
        return run_study(study, out, resume=resume, overwrite=overwrite)
    finally:
        for b in bars:
            b.close()


def _arrays(path: Path) -> dict[str, np.ndarray]:
    """The replayed trajectories and search history of one controller (its .npz; the driver
    has checked its sha256 when the controller was kept from an earlier run)."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}
