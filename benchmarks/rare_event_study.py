"""The rare-event studies quoted in docs/results.md and docs/rare_events.md (with their targets).

  python benchmarks/rare_event_study.py agreement OUT.json   # p ~ 1e-2..1e-3 vs crude MC
  python benchmarks/rare_event_study.py tail OUT.json [pd,smc]  # p <= 1e-6, CoV, simulations
  python benchmarks/rare_event_study.py check RUN_DIR OUT.json [N]  # a rare-event run vs crude MC

check: every controller of a `coaxjax rare-event` run directory against crude Monte Carlo of
the same event on N (default 4096) flights of the run's scenario with seed 9 (independent of
the run's): where the event is too rare for N flights to see it, crude Monte Carlo's Wilson
interval still bounds it from above.

Scenario: paper (ideal loop, light MIL wind, Dryden at the light intensity), shortened to
FLIGHT s without burn-in, so crude Monte Carlo of 1e-3 events fits a shared 2-core machine.
Thresholds come from pilot runs with their own seeds, so the compared estimates (subset
simulation seed 4, crude MC seed 9) are independent of them and of each other.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from coaxjax import rare_event
from coaxjax.rare_study import (
    Event,
    closed_loop_space,
    crude_monte_carlo,
    event_score,
    study_scenario,
)
from coaxjax.rollout import make_batch_rollout, realisation_keys
from coaxjax.simulate import resolve_gains

FLIGHT = 2.0  # s
METRIC = "rms_position_error"


def setup(name):
    sc = study_scenario("paper", "light", FLIGHT, 0.0)
    return sc, resolve_gains([name], sc.gains, sc)[name]


def pilot_quantile(sc, name, gains, q, n=4096, seed=1):
    import jax

    y = event_score(
        jax.jit(make_batch_rollout(sc, name))(
            gains, realisation_keys(seed, 0, np.arange(n)), sc.intensity
        ),
        METRIC,
    )  # noqa: E501
    return float(np.quantile(y, q))


def estimate(method, sc, name, gains, threshold, n, budget, seed):
    """One rare-event run (rare_event.METHODS[method]) as the CLI makes it, with wall time."""
    space = closed_loop_space(sc, name, gains, sc.intensity, seed, Event(METRIC, threshold, ""))
    t = time.time()
    e = rare_event.METHODS[method](space.performance, space.draw, threshold, n=n, budget=budget)
    return {"probability": e.probability, "cov": e.cov, "ci": list(e.ci),
            "simulations": e.simulations, "converged": e.converged, "levels": e.levels,
            "wall_s": time.time() - t, "seed": seed, **e.extra}  # fmt: skip


def subset(*args):
    return estimate("subset", *args)


def cross_entropy(*args):
    return estimate("cross_entropy", *args)


def agreement(out):
    res = {"flight_s": FLIGHT, "metric": METRIC, "controllers": {}}
    for name in ("pd", "smc", "pid"):
        sc, gains = setup(name)
        thr = round(pilot_quantile(sc, name, gains, 0.997), 3)
        ev = Event(METRIC, thr, f"{METRIC} > {thr:g}")
        r = {"threshold": thr, "subset": subset(sc, name, gains, thr, 2000, 20000, 4)}
        t = time.time()
        r["crude_mc"] = crude_monte_carlo(sc, name, gains, sc.intensity, 9, ev, 40960)
        r["crude_mc"]["wall_s"] = time.time() - t
        if name == "pd":
            r["cross_entropy"] = cross_entropy(sc, name, gains, thr, 2000, 20000, 4)
        res["controllers"][name] = r
        print(name, json.dumps(r)[:600], flush=True)
        json.dump(res, open(out, "w"), indent=1)


def tail(out):
    res = {"flight_s": FLIGHT, "metric": METRIC, "controllers": {}}
    for name in sys.argv[3].split(",") if len(sys.argv) > 3 else ("pd", "smc"):
        sc, gains = setup(name)
        # pilot: subset levels towards a far threshold give P(Y > b_j) ~ 0.1^j; take midway
        # between b_6 and b_7 (p ~ 3e-7, safely below 1e-6)
        pilot = subset(sc, name, gains, math.inf, 2000, 2000 + 6 * 1800, 1)
        lv = pilot["levels"]
        thr = round(0.5 * (lv[5]["threshold"] + lv[6]["threshold"]), 3)
        r = {"threshold": thr, "pilot_levels": [lv["threshold"] for lv in pilot["levels"]],
             "runs": []}  # fmt: skip
        for seed in (4, 5, 6):
            r["runs"].append(subset(sc, name, gains, thr, 5000, 50000, seed))
            print(name, json.dumps(r["runs"][-1])[:400], flush=True)
            res["controllers"][name] = r
            json.dump(res, open(out, "w"), indent=1)


def _run_event(run_dir, intensity=None):
    """(run.json settings, scenario at the run's or the given intensity, Event) of a
    `coaxjax rare-event` run directory."""
    from pathlib import Path

    from coaxjax.rare_study import parse_event

    s = json.loads((Path(run_dir) / "run.json").read_text())
    inten = s["intensity"] if intensity is None else intensity
    sc = study_scenario(s["config"], inten, s["duration"], s["burn_in"])
    text = s["event"]
    ev = parse_event([text.removesuffix(" or failed")] + (["failed"] * text.endswith("failed")),
                     sc)  # fmt: skip
    return s, sc, ev


def crude(run_dir, out, name, intensity, n):
    s, sc, ev = _run_event(run_dir, intensity)
    gains = resolve_gains([name], s["gains"] or sc.gains, sc)[name]
    t = time.time()
    r = crude_monte_carlo(sc, name, gains, sc.intensity, 9, ev, int(n))
    r |= {"wall_s": time.time() - t, "intensity": sc.intensity, "controller": name,
          "run": str(run_dir), "seed": 9}  # fmt: skip
    print(json.dumps(r), flush=True)
    json.dump(r, open(out, "w"), indent=1)


def check(run_dir, out):
    from pathlib import Path

    run = Path(run_dir)
    n = int(sys.argv[4]) if len(sys.argv) > 4 else 4096
    s, sc, ev = _run_event(run)
    summary = json.loads((run / "summary.json").read_text())
    text = s["event"]
    res = {"run": str(run), "event": text, "samples": n, "seed": 9, "controllers": {}}
    for name in s["controllers"]:
        gains = resolve_gains([name], s["gains"] or sc.gains, sc)[name]
        t = time.time()
        mc = crude_monte_carlo(sc, name, gains, sc.intensity, 9, ev, n)
        mc["wall_s"] = time.time() - t
        r = summary["controllers"][name]
        overlap = r["ci"][0] <= mc["ci"][1] and mc["ci"][0] <= r["ci"][1]
        res["controllers"][name] = {"rare_event": {k: r[k] for k in ("probability", "cov", "ci",
                                    "simulations", "converged")},
                                    "crude_mc": mc, "cis_overlap": overlap}  # fmt: skip
        print(name, json.dumps(res["controllers"][name]), flush=True)
        json.dump(res, open(out, "w"), indent=1)


if __name__ == "__main__":
    if sys.argv[1] == "check":
        check(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "crude":
        crude(*sys.argv[2:7])
    else:
        {"agreement": agreement, "tail": tail}[sys.argv[1]](sys.argv[2])
