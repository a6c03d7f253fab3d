"""Why the printed HOSM (34) fails on the realistic loop: the stage table and the margins of
docs/closed_loop.md ("Why the printed (34) fails on the realistic loop").

For `hosm` in the scenario's form (paper_continuous) with its hand gains (`--config`: the simple
loop paper_realistic_complementary, the table's, by default; paper_realistic for the preset), on
N realisations of the scenario (its 5 s burn-in, then `--duration` s), this prints the failure
fraction and median failure time with the realistic stages switched on one at a time, off one
at a time, and with single IMU terms; with --margins, the failure fraction against the gyro
white-noise density and against the servo lag. Each variant is a change of the scenario's
LoopSpec only (the same code path as every study).

  python -m benchmarks.hosm_realistic --n 32 --duration 1 [--margins] [--config NAME]

Diagnostic aid only: nothing in coaxjax imports it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax import controllers as ctl
from coaxjax import realism
from coaxjax.config import load_scenario
from coaxjax.rollout import make_batch_rollout, realisation_keys
from coaxjax.sensors import ImuParams

QUIET_IMU = {f: 0.0 for f in ImuParams._fields}


def stage_variants(spec: realism.LoopSpec) -> dict[str, realism.LoopSpec]:
    """Loop settings: ideal, realistic, each stage alone, each stage off, single IMU terms."""
    ideal = realism.LoopSpec()
    on = lambda **kw: dataclasses.replace(spec, **kw)  # noqa: E731
    only_imu = lambda *names: on(**{**QUIET_IMU, **{n: getattr(spec, n) for n in names}})  # noqa: E731
    return {
        "ideal": ideal,
        "realistic": spec,
        "only the actuators": dataclasses.replace(ideal, actuators=True),
        "only the delay": dataclasses.replace(ideal, delay_steps=spec.delay_steps),
        "only sensors + filter": on(actuators=False, delay_steps=0),
        "only sensors + filter, noise-free IMU": on(actuators=False, delay_steps=0, **QUIET_IMU),
        "only sensors + filter, gyro white noise only": dataclasses.replace(
            only_imu("gyro_noise_density"), actuators=False, delay_steps=0
        ),
        "realistic, noise-free IMU": on(**QUIET_IMU),
        "realistic without sensors and filter": on(
            sensors=False, estimator="truth", navigation=False
        ),
        "realistic without the actuators": on(actuators=False),
        "realistic without the delay": on(delay_steps=0),
        "realistic, servo rate limit off": on(servo_rate=1e6),
        "realistic, servo lag 0.1 ms": on(servo_tau=1e-4),
        "realistic, rotor lag 1 ms": on(rotor_tau_up=1e-3, rotor_tau_down=1e-3),
        "realistic, IMU: gyro white noise only": only_imu("gyro_noise_density"),
        "realistic, IMU: gyro turn-on bias only": only_imu("gyro_turn_on_bias"),
        "realistic, IMU: accelerometer noise only": only_imu("accel_noise_density"),
        "realistic, IMU: accelerometer bias only": only_imu("accel_turn_on_bias"),
        "realistic, IMU: bias walks only": only_imu("gyro_random_walk", "accel_random_walk"),
    } | (position_variants(spec) if spec.estimator in realism.POSITION_ESTIMATORS else {})


def position_variants(spec: realism.LoopSpec) -> dict[str, realism.LoopSpec]:
    """The loops on the position system (EKF, Mahony's filter): its noise, the navigation."""
    on = lambda **kw: dataclasses.replace(spec, **kw)  # noqa: E731
    quiet_fixes = {"position_noise": 0.0, "position_yaw_noise": 0.0}
    return {
        "realistic, noise-free position fixes": on(**quiet_fixes),
        "realistic, noise-free IMU and position fixes": on(**QUIET_IMU, **quiet_fixes),
        "realistic, outer loop on the true state (no navigation)": on(navigation=False),
        "realistic, complementary filter for the EKF (no navigation)": on(
            estimator="complementary", navigation=False
        ),
    }


def margin_variants(spec: realism.LoopSpec) -> dict[str, realism.LoopSpec]:
    """The realistic loop with the gyro noise density scaled, or with another servo lag."""
    out = {}
    for f in (0.05, 0.1, 0.2, 0.3, 0.5, 0.7):
        d = spec.gyro_noise_density * f
        out[f"gyro noise density x {f}"] = dataclasses.replace(spec, gyro_noise_density=d)
    for tau in (0.002, 0.005, 0.01, 0.015, 0.02):
        out[f"servo lag {tau * 1e3:g} ms"] = dataclasses.replace(spec, servo_tau=tau)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--margins", action="store_true")
    ap.add_argument("--config", default="paper_realistic_complementary")
    a = ap.parse_args()
    real = load_scenario(a.config).replace(duration=a.duration)
    gains = ctl.default_gains("hosm", real.settings_for("hosm").get("form"))
    keys = realisation_keys(0, 0, np.arange(a.n))
    variants = stage_variants(real.loop) | (margin_variants(real.loop) if a.margins else {})
    for name, loop in variants.items():
        sc = real.replace(loop=loop)
        m = jax.jit(make_batch_rollout(sc, "hosm"))(gains, keys, jnp.float32(sc.intensity))
        failed = np.asarray(m.failed)
        t_fail = np.asarray(m.failure_time)[failed]
        row = {
            "variant": name,
            "failed": f"{int(failed.sum())} of {a.n}",
            "median_failure_time_s": float(np.median(t_fail)) if failed.any() else None,
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
