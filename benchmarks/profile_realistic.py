"""Cost of the realistic loop over the ideal one: pinned, interleaved timings and ablations.

For each controller, in ONE process on ONE CPU device (pin it to one core), this compiles
`make_batch_rollout` of the paper scenario with the ideal loop, with the simple realistic loop
(configs/scenarios/paper_realistic_complementary.toml) and, with --ablations, with that loop
less one stage at a time (each a change of the scenario's LoopSpec only, the same code path):

  ideal                 the paper scenario (no realism stage)
  realistic             servos, rotor lag, IMU, complementary filter, 2-step delay
  realistic, no delay   delay_steps = 0
  realistic, no actuators
  realistic, truth      no sensors and no estimator: the controller sees the true state

and, with --estimators, the loop with each attitude filter on the position system
(configs/scenarios/paper_realistic_mahony.toml, paper_realistic_ekf.toml, and the realistic
preset's paper_realistic.toml):

  realistic, mahony     Mahony's filter, yaw-rate gyro and position system
  realistic, ekf        the error-state EKF on the same sensors, navigation, outer-loop integral
  realistic, preset     the same on the calibrated ICM-20602 (the realistic preset)

then runs them interleaved (ideal, realistic, ..., ideal, realistic, ...) `--repeats` times
and keeps the minimum CPU time (`time.process_time`) of each: the ratios of those minima are
what a quiet core would give, since the load of a shared machine only ever adds time and
affects the interleaved variants alike. It also reports, from the optimised HLO, the kernels
(fusions) and copies of one control step of each variant (`profile_rollout.kernel_report`).

  taskset -c 1 python -m benchmarks.profile_realistic --controller all --n 4096 --duration 0.5

Profiling aid only: nothing in coaxjax imports it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.profile_rollout import kernel_report  # noqa: E402
from coaxjax import controllers as ctl  # noqa: E402
from coaxjax.config import Scenario, load_scenario  # noqa: E402
from coaxjax.rollout import make_batch_rollout, realisation_keys  # noqa: E402


def variants(duration: float, ablations: bool, estimators: bool = False) -> dict[str, Scenario]:
    """The ideal and realistic paper scenarios (no burn-in, as `coaxjax bench`), ablations and
    the attitude filters' scenarios."""
    ideal = load_scenario("paper").replace(duration=duration, burn_in=0.0)
    real = load_scenario("paper_realistic_complementary").replace(duration=duration, burn_in=0.0)
    out = {"ideal": ideal, "realistic": real}
    if ablations:
        spec = real.loop
        off = {
            "realistic, no delay": {"delay_steps": 0},
            "realistic, no actuators": {"actuators": False},
            "realistic, truth": {"sensors": False, "estimator": "truth"},
        }
        for name, change in off.items():
            out[name] = real.replace(loop=dataclasses.replace(spec, **change))
    if estimators:
        for kind, name in (("mahony", "paper_realistic_mahony"), ("ekf", "paper_realistic_ekf"),
                           ("preset", "paper_realistic")):  # fmt: skip
            out[f"realistic, {kind}"] = load_scenario(name).replace(duration=duration, burn_in=0.0)
    return out


def compile_variant(sc: Scenario, controller: str, n: int):
    gains = ctl.default_gains(controller, sc.settings_for(controller).get("form"))
    keys = realisation_keys(0, 0, np.arange(n))
    args = (gains, keys, jnp.float32(sc.intensity))
    compiled = jax.jit(make_batch_rollout(sc, controller)).lower(*args).compile()
    report = kernel_report(compiled.as_text(), sc.gust_every, n)
    jax.block_until_ready(compiled(*args))  # warm-up
    return compiled, args, report


def profile(
    controller: str, n: int, duration: float, repeats: int, ablations: bool, estimators: bool
) -> dict:
    """{variant: {cpu_s_min, over_ideal, kernels_per_control_step, copies_per_control_step}}."""
    scs = variants(duration, ablations, estimators)
    built = {name: compile_variant(sc, controller, n) for name, sc in scs.items()}
    cpu = {name: [] for name in scs}
    for _ in range(repeats):
        for name, (compiled, args, _) in built.items():
            c = time.process_time()
            jax.block_until_ready(compiled(*args))
            cpu[name].append(time.process_time() - c)
    base = min(cpu["ideal"])
    return {
        name: {
            "cpu_s_min": min(cpu[name]),
            "over_ideal": min(cpu[name]) / base,
            "kernels_per_control_step": built[name][2]["kernels_per_control_step"],
            "copies_per_control_step": built[name][2]["copies_per_control_step"],
        }
        for name in scs
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="all", choices=["all", *ctl.CONTROLLERS])
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--ablations", action="store_true")
    ap.add_argument("--estimators", action="store_true")
    a = ap.parse_args()
    names = list(ctl.CONTROLLERS) if a.controller == "all" else [a.controller]
    for name in names:
        rows = profile(name, a.n, a.duration, a.repeats, a.ablations, a.estimators)
        steps = a.n * a.duration / 1e-3
        for variant, row in rows.items():
            row = {"controller": name, "variant": variant, **row}
            row["steps_per_s_one_core"] = steps / row["cpu_s_min"]
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
