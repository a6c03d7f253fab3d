"""Profile of the JAX closed loop: ablations of `make_batch_rollout` and its compiled kernels.

For one controller and N lanes on ONE CPU device, in one process, this times the rollout of
the scenario as configured and of ablated copies of it, each a change of the Scenario only
(the same code path):

  baseline        the scenario as given (paper: RK4, gust every 10 ms)
  euler           semi-implicit Euler: 2 derivative evaluations per step instead of RK4's 4
  no gust         gust model "none": no RNG, no gust filter
  gust every 1 ms the gust sampled at every control step (10x the RNG and filter work)

and reports, from the optimised HLO of the baseline, what one control step costs XLA: the
number of kernels (fusions) in the loop body, how many float32 range reductions of
`fastmath.sincos` it evaluates (round-nearest-even ops) and the ops that XLA's CPU backend
would send to scalar libm calls (sine, cosine, atan2, power, cbrt, tan): 0 is the goal.

Run pinned to one core so that the shared machine's load and XLA's threading stay out:
  taskset -c 1 python -m benchmarks.profile_rollout --controller pd --n 4096 --duration 0.5
Each rate is N x steps / the median wall time of `--repeats` runs after a warm-up run.
Profiling aid only: nothing in coaxjax imports it.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from coaxjax import controllers as ctl  # noqa: E402
from coaxjax.config import Scenario, load_scenario  # noqa: E402
from coaxjax.rollout import make_batch_rollout, realisation_keys  # noqa: E402

LIBM_OPS = ("sine", "cosine", "atan2", "power", "cbrt", "tan")


def variants(sc: Scenario) -> dict[str, Scenario]:
    """The baseline and its ablations (module docstring)."""
    return {
        "baseline": sc,
        "euler": sc.replace(integrator="semi_implicit_euler"),
        "no gust": sc.replace(gust="none", gust_options=()),
        "gust every 1 ms": sc.replace(gust_dt=sc.control_dt),
    }


def kernel_report(hlo: str, gust_every: int, n: int) -> dict[str, int]:
    """Counts in the optimised HLO text of the rollout: the control-step loop body (the while
    loop with trip count gust_every) and the whole module; libm ops are counted on arrays
    with a lane axis of size n (the scalar path evaluation once per step is cheap)."""
    loop = next(
        line
        for line in hlo.splitlines()
        if f'"known_trip_count":{{"n":"{gust_every}"}}' in line and " while(" in line
    )
    body = re.search(r"body=%?([\w.\-]+)", loop).group(1)
    text = re.search(r"\n%?" + re.escape(body) + r" \([^\n]*\{\n(.*?)\n\}", hlo, re.S).group(1)
    return {
        "kernels_per_control_step": len(re.findall(r" fusion\(", text)),
        "copies_per_control_step": len(re.findall(r" copy\(", text)),
        "sincos_range_reductions": hlo.count("round-nearest-even("),
        "libm_ops_on_lanes": sum(
            len(re.findall(rf"= \w+\[(?:[\d,]*,)?{n}(?:,[\d,]*)?\]\S* {op}\(", hlo))
            for op in LIBM_OPS
        ),
    }


def time_rollout(sc: Scenario, controller: str, n: int, repeats: int) -> dict[str, float]:
    gains = ctl.default_gains(controller, sc.settings_for(controller).get("form"))
    keys = realisation_keys(0, 0, np.arange(n))
    fn = jax.jit(make_batch_rollout(sc, controller))
    t = time.perf_counter()
    compiled = fn.lower(gains, keys, jnp.float32(sc.intensity)).compile()
    compile_s = time.perf_counter() - t
    args = (gains, keys, jnp.float32(sc.intensity))
    jax.block_until_ready(compiled(*args))
    walls = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - t)
    wall = float(np.median(walls))
    return {"steps_per_s": n * sc.n_steps / wall, "wall_s": wall, "compile_s": compile_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pd", choices=list(ctl.CONTROLLERS))
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    sc = load_scenario("paper").replace(duration=a.duration)
    keys = realisation_keys(0, 0, np.arange(a.n))
    hlo = (
        jax.jit(make_batch_rollout(sc, a.controller))
        .lower(
            ctl.default_gains(a.controller, sc.settings_for(a.controller).get("form")),
            keys,
            jnp.float32(sc.intensity),
        )
        .compile()
        .as_text()
    )
    print(
        json.dumps({"controller": a.controller, "n": a.n, **kernel_report(hlo, sc.gust_every, a.n)})
    )
    for name, variant in variants(sc).items():
        row = {"variant": name, **time_rollout(variant, a.controller, a.n, a.repeats)}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
