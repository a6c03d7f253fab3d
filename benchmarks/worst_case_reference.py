"""Reference for `coaxjax worst-case` (docs/stress.md): the worst of many random gusts of the
same bounded 1-cosine family (1e5 per controller in the target) and, optionally, of a dense
product grid, evaluated with the exact laws on the realisation `coaxjax worst-case --seed S`
uses. Not a test (minutes to hours): run once and quote its numbers (docs/stress.md).

    python -m benchmarks.worst_case_reference --samples 100000 --out out/worst_case_reference
    python -m benchmarks.worst_case_reference --samples 0 --grid-levels 6,6,6,6,6,6 --out OUT

The dense grid is uniform in each parameter (`grid_variables`), the levels per active dimension
given by --grid-levels (or the same on every dimension, --grid-points).

Writes OUT/<controller>.json as each controller finishes ({random_worst, random_samples,
grid_worst, grid_points, wall_s}) and OUT/reference.json at the end. The random draws are
those of `coaxjax.worst_case.sample_variables` from a stream of their own (REFERENCE_STREAM),
so they are independent of the search's and of its equal-budget random search.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.config import load_scenario
from coaxjax.rollout import make_batch_rollout, realisation_keys
from coaxjax.simulate import resolve_controllers, resolve_gains
from coaxjax.worst_case import (
    DEFAULT_CONFIGS,
    family_gust,
    grid_variables,
    objective,
    one_minus_cosine_family,
    params_record,
    sample_variables,
    to_params,
    worst_case_scenario,
)
from coaxjax.worst_case.search import REFERENCE_STREAM, reported, stream

PASS_LANES = 1024  # lanes per evaluation pass (a multiple of rollout.LANE_BLOCK)


def worst_of(evaluate, z: np.ndarray) -> tuple[float, int, int]:
    """Worst ranking value (+inf: a failure) of the lanes z, its index and the number of
    lanes that failed."""
    best, arg, failed = -np.inf, -1, 0
    for i in range(0, len(z), PASS_LANES):
        part = z[i : i + PASS_LANES]
        pad = np.concatenate([part, np.repeat(part[:1], PASS_LANES - len(part), 0)])
        v = np.asarray(evaluate(jnp.asarray(pad, jnp.float32)))[: len(part)]
        v = np.where(np.isnan(v), -np.inf, v)
        failed += int(np.sum(v == np.inf))
        j = int(np.argmax(v))
        if v[j] > best:
            best, arg = float(v[j]), i + j
    return best, arg, failed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=DEFAULT_CONFIGS["one_minus_cosine"])
    ap.add_argument("--controller", default="all", help="all, a name or a comma-separated list")
    ap.add_argument("--metric", default="l2_error_roll")
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--grid-points", type=int, default=0, help="dense grid size (0: none)")
    ap.add_argument(
        "--grid-levels",
        default="",
        help="levels per active dimension, comma-separated (amplitude, length, hold, onset, "
        "azimuth, elevation), e.g. 6,6,6,6,6,6; overrides --grid-points",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    scenario = worst_case_scenario(load_scenario(a.config), "one_minus_cosine")
    family = one_minus_cosine_family(scenario)
    names = resolve_controllers(a.controller if a.controller == "all" else a.controller.split(","))
    gains = resolve_gains(names, scenario.gains, scenario)
    key = realisation_keys(a.seed, 0, np.arange(1))[0]
    gust = family_gust(scenario, family)
    draws = stream(a.seed, REFERENCE_STREAM)
    z_random = np.asarray(sample_variables(family, draws, a.samples))
    if a.grid_levels:
        levels = [int(v) for v in a.grid_levels.split(",")]
        z_grid = grid_variables(family, int(np.prod(levels)), levels)
    else:
        z_grid = grid_variables(family, a.grid_points) if a.grid_points else np.zeros((0, 7))
    a.out.mkdir(parents=True, exist_ok=True)
    report = {}
    keys = jnp.broadcast_to(key, (PASS_LANES,))
    for name in names:
        done = a.out / f"{name}.json"
        if done.exists():  # resumable: a controller already written is kept
            report[name] = json.loads(done.read_text())
            continue
        batch = make_batch_rollout(scenario, name, gust_model=gust)

        @jax.jit
        def evaluate(z, batch=batch, g=gains[name]):
            m = batch(g, keys, family.intensity, gust_inputs=to_params(family, z))
            return objective(m, a.metric)

        t = time.perf_counter()
        rw, ri, rf = worst_of(evaluate, z_random) if len(z_random) else (float("nan"), -1, 0)
        gw, gi, gf = worst_of(evaluate, z_grid) if len(z_grid) else (float("nan"), -1, 0)
        rec = {
            "metric": a.metric,
            "random_worst": (reported(rw, a.metric) if np.isfinite(rw) else "failed")
            if ri >= 0
            else None,
            "random_samples": a.samples,
            "random_failed": rf,
            "random_worst_variables": z_random[ri].tolist() if ri >= 0 else None,
            "grid_worst": (reported(gw, a.metric) if np.isfinite(gw) else "failed")
            if gi >= 0
            else None,
            "grid_points": len(z_grid),
            "grid_failed": gf,
            "grid_levels": a.grid_levels or None,
            "random_worst_gust": params_record(family, z_random[ri]) if ri >= 0 else None,
            "grid_worst_gust": params_record(family, z_grid[gi]) if gi >= 0 else None,
            "wall_s": time.perf_counter() - t,
        }
        (a.out / f"{name}.json").write_text(json.dumps(rec, indent=1))
        report[name] = rec
        print(name, json.dumps({k: rec[k] for k in ("random_worst", "grid_worst", "wall_s")}))
    (a.out / "reference.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
