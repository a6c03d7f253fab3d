"""FORM against crude Monte Carlo or subset simulation for `coaxjax worst-case --gust dryden`
(docs/stress.md).

The worst-case run reports, per law, the level b = the largest metric on the sphere ||xi|| =
beta = Phi^-1(1 - p): FORM's estimate of P(metric > b) is p. This estimates P(metric > b) (a
failure counts as exceeding) for turbulence realisations xi ~ N(0, I) of the same noise space
(a stream of its own, REFERENCE_STREAM), evaluated with the exact law on the same sensor-noise
realisation as the search (the seed's realisation 0), so both estimate the same event:
  --method mc: crude Monte Carlo of --samples draws, Wilson 95 % interval;
  --method subset: subset simulation (coaxjax.rare_event.subset_simulation, Au & Beck 2001)
      with --samples per level and p0 = 0.1, its CoV and lognormal 95 % interval: the check
      where p is too small for crude Monte Carlo.
Not a test (minutes): run once and quote its numbers (docs/stress.md).

    python -m benchmarks.form_check --run out/wc_turb --controller pid,smc,adaptive_backstepping \
        --samples 4096
    python -m benchmarks.form_check --run out/wc_turb4 --controller pd,pid,adaptive_backstepping \
        --method subset --samples 1000
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from coaxjax.config import load_scenario
from coaxjax.noise_space import gust_noise_shape
from coaxjax.rare_event import subset_simulation
from coaxjax.rollout import realisation_keys
from coaxjax.simulate import resolve_gains
from coaxjax.stats import wilson_interval
from coaxjax.worst_case import worst_case_scenario
from coaxjax.worst_case.search import REFERENCE_STREAM, evaluate_many, sense, stream
from coaxjax.worst_case.turbulence import make_turbulence_functions

PASS = 1024  # realisations drawn per pass (evaluated in EVAL_LANES lanes)


def _subset(fns, shape, seed: int, b: float, n: int) -> dict:
    """Subset simulation of P(ranking value > b): draw(start, m) is the start..start+m-1-th
    normal vectors of the reference stream (a pure function of the sample numbers); the
    sensor-noise realisation is fixed (no auxiliary input)."""
    base = stream(seed, REFERENCE_STREAM)
    one = jax.jit(jax.vmap(lambda i: jax.random.normal(jax.random.fold_in(base, i), shape)))

    def draw(start: int, m: int):
        u = np.asarray(one(np.arange(start, start + m, dtype=np.uint32)), np.float32)
        return u, np.zeros((m, 0), np.float32)

    est = subset_simulation(lambda u, aux: evaluate_many(fns, u), draw, b, n=n, p0=0.1)
    return {
        "p": est.probability,
        "cov": est.cov,
        "ci95": list(est.ci),
        "simulations": est.simulations,
        "converged": est.converged,
        "levels": len(est.levels),
    }


def check(run: Path, name: str, samples: int, method: str = "mc") -> dict:
    summary = json.loads((run / "summary.json").read_text())
    req = summary["request"]
    scenario = worst_case_scenario(load_scenario(req["config"]), "dryden")
    metric, seed = summary["metric"], int(req["seed"])
    rec = summary["controllers"][name]
    if rec["failed"]:
        return {"controller": name, "skipped": "the design point fails (no level b)"}
    b = sense(metric) * float(rec["worst_metric"])  # ranking value of the level
    # the run's gains: its --gains file where it had one, else the scenario's
    gains = resolve_gains([name], req.get("gains") or scenario.gains, scenario)[name]
    key = realisation_keys(seed, 0, np.arange(1))[0]
    fns = make_turbulence_functions(scenario, name, gains, metric, key)
    shape = gust_noise_shape(scenario)
    t = time.perf_counter()
    p_form = summary["family"]["form_probability"]
    head = {"controller": name, "metric": metric, "level": float(rec["worst_metric"]),
            "beta": summary["family"]["beta"], "p_form": p_form}  # fmt: skip
    if method == "subset":
        r = _subset(fns, shape, seed, b, samples)
        form_over = p_form / r["p"] if r["p"] > 0 else None
        wall = time.perf_counter() - t
        return head | {"method": "subset", "p_subset": r["p"], "subset": r,
                       "form_over_subset": form_over, "wall_s": wall}  # fmt: skip
    hits = 0
    for i in range(0, samples, PASS):
        n = min(PASS, samples - i)
        xi = jax.random.normal(jax.random.fold_in(stream(seed, REFERENCE_STREAM), i), (n, *shape))
        v = evaluate_many(fns, np.asarray(xi))
        hits += int(np.sum(v >= b))  # +inf (a failure) exceeds every level
    lo, hi = wilson_interval(hits, samples)
    return head | {
        "method": "mc",
        "p_mc": hits / samples,
        "p_mc_ci95": [lo, hi],
        "samples": samples,
        "form_over_mc": p_form / (hits / samples) if hits else None,
        "wall_s": time.perf_counter() - t,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a `worst-case --gust dryden` DIR")
    ap.add_argument("--controller", required=True, help="comma-separated names")
    ap.add_argument("--samples", type=int, default=4096, help="mc: draws; subset: per level")
    ap.add_argument("--method", choices=("mc", "subset"), default="mc")
    a = ap.parse_args()
    out = {}
    for name in a.controller.split(","):
        out[name] = check(a.run, name, a.samples, a.method)
        print(json.dumps(out[name]), flush=True)
    (a.run / f"form_check_{a.method}.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
