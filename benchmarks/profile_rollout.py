"""Profile of the JAX closed loop: ablations and prototypes of faster layouts.

`coaxjax.rollout.make_batch_rollout` is `vmap(scan(control_step))` over a (12,) state per
realisation. This module rebuilds the same loop from the same coaxjax pieces (guidance,
controllers, gusts, dynamics equations) with switches, so each design choice can be timed on
its own, in the same process, interleaved with the baseline:

  path    "autodiff": p_d, p_d', p_d'' by jvp-of-jvp per realisation and step (as rollout.py);
          "table": computed once for all steps outside the scan and fed as scan xs, shared by
          all realisations (the path does not depend on the realisation).
  layout  "aos": vmap of the one-realisation step (rollout.py, state (N, 12) after batching);
          "soa": the step written on a tuple of 12 (N,) arrays and (2, N) controller leaves,
          with the dynamics as scalar elementwise formulas (no 3x3 matmul, no stack/concat).
  gust    "model": the scenario's GustModel stepped in the loop; "none": zero wind (ablation).
  unroll  jax.lax.scan unroll factor.
  integrator "rk4" (the plant) or "euler" (ablation: one derivative evaluation instead of 4).

Run: `python -m benchmarks.profile_rollout --controller pd --n 4000 --duration 1` (from the
repository root). Every variant's metrics are checked against the baseline before timing.
Prototype only: nothing here is used by coaxjax itself.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax import guidance
from coaxjax.config import Scenario, load_scenario
from coaxjax.controllers import CONTROLLERS, make_axis_model, make_controller
from coaxjax.controllers.base import AxisMeasurement, AxisReference
from coaxjax.gusts import make_gust
from coaxjax.metrics import finalize_metrics, init_metrics, update_metrics
from coaxjax.rollout import make_batch_rollout, plant_vehicle, realisation_keys

COS_THETA_FLOOR = 1e-3


def _path_table(scenario: Scenario) -> tuple[jnp.ndarray, ...]:
    """(t, pos, vel, acc) for every control step, (n,), (n, 3) x 3: computed once."""
    path = guidance.make_path(scenario.path)
    t = jnp.arange(scenario.n_steps, dtype=jnp.int32) * scenario.control_dt
    pos, vel, acc = jax.vmap(lambda s: guidance.path_derivatives(path, s))(t)
    return t, pos, vel, acc


def soa_derivative(v: Any, x: tuple, thrust, tau: tuple, wind: tuple) -> tuple:
    """(1)-(4) with (11)-(13) on a tuple of 12 arrays (any shape), elementwise formulas."""
    _, _, _, vx, vy, vz, phi, th, psi, p, q, r = x
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(th), jnp.sin(th)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    a = thrust / v.mass
    ax = a * (cf * st * cp + sf * sp) + v.drag_xy * (wind[0] - vx) / v.mass  # (2)
    ay = a * (cf * st * sp - sf * cp) + v.drag_xy * (wind[1] - vy) / v.mass
    az = a * (cf * ct) - v.g + v.drag_z * (wind[2] - vz) / v.mass
    ct = jnp.where(
        jnp.abs(ct) < COS_THETA_FLOOR, jnp.where(ct < 0, -1.0, 1.0) * COS_THETA_FLOOR, ct
    )
    sq_cr = sf * q + cf * r
    h = v.rotor_momentum
    dp = (tau[0] + q * h + v.L_bar + q * r * (v.Iyy - v.Izz) + v.k_star * wind[0]) / v.Ixx
    dq = (tau[1] - p * h + v.M_bar - p * r * (v.Ixx - v.Izz) + v.k_star * wind[1]) / v.Iyy
    dr = (tau[2] + v.N_bar + p * q * (v.Ixx - v.Iyy) + v.k_star * wind[2]) / v.Izz
    return (vx, vy, vz, ax, ay, az, p + st / ct * sq_cr, cf * q - sf * r, sq_cr / ct, dp, dq, dr)


def elementwise_dryden(scenario: Scenario):
    """coaxjax's Dryden GustModel re-expressed with broadcast sums (prototype; same matrices,
    same key use as coaxjax/gusts/turbulence.py, so the same wind up to float32 rounding)."""
    from coaxjax.gusts import filters, mil, turbulence
    from coaxjax.gusts.base import GustModel

    st = turbulence.settings(
        scenario.gust, None, scenario.path.altitude, **dict(scenario.gust_options)
    )
    system = mil.unit_system(st.family, st.lengths, st.airspeed)
    nf = filters.noise_filter(system, scenario.control_dt, turbulence.NOISE_INTENSITY, np.float32)
    Ad, Lq, C = (jnp.asarray(M, jnp.float32) for M in nf)
    ratios = jnp.asarray(st.ratios, jnp.float32)
    n = Ad.shape[0]

    def init(key, intensity):
        k0, kn = jax.random.split(key)
        x0 = jax.random.normal(k0, (n,), jnp.float32)
        return turbulence.TurbulenceState(
            kn, jnp.zeros((), jnp.int32), x0, jnp.asarray(intensity, jnp.float32) * ratios
        )

    def step(s):
        wind = s.sigma * jnp.sum(C * s.x[None, :], axis=1)
        noise = jax.random.normal(jax.random.fold_in(s.key, s.step), (n,), jnp.float32)
        x = jnp.sum(Ad * s.x[None, :], axis=1) + jnp.sum(Lq * noise[None, :], axis=1)
        return wind, turbulence.TurbulenceState(s.key, s.step + 1, x, s.sigma)

    model = GustModel(init, step)
    return _Dryden(model.init, model.step, Ad, Lq, C)


class _Dryden(NamedTuple):
    init: Any
    step: Any
    Ad: jnp.ndarray
    Lq: jnp.ndarray
    C: jnp.ndarray


def _rk4_tuple(f, x, h):
    k1 = f(x)
    k2 = f(tuple(a + 0.5 * h * b for a, b in zip(x, k1, strict=True)))
    k3 = f(tuple(a + 0.5 * h * b for a, b in zip(x, k2, strict=True)))
    k4 = f(tuple(a + h * b for a, b in zip(x, k3, strict=True)))
    return tuple(
        a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
    )


def make_variant(
    scenario: Scenario,
    controller: str,
    *,
    path: str = "autodiff",
    layout: str = "aos",
    gust: str = "model",
    unroll: int = 1,
    integrator: str = "rk4",
    derivative: str = "rollout",
    gust_impl: str = "model",
    block: int = 1,
):
    """f(gains, keys (N,), intensity) -> dict of (N,) metrics, for the chosen variant.

    derivative (aos): "rollout" = dynamics.state_derivative (Phi @ (0, 0, T) as a 3x3 matvec);
    "elementwise" = the same equations with the third column of Phi written out (soa_derivative).
    gust_impl: "model" = the scenario's GustModel; "elementwise" = the same Dryden filter, the
    same matrices and the same keys, with the 5x5 products written as broadcast sums instead of
    matmuls (numerically the same gust up to float32 rounding); "block" = as "elementwise" but
    the normal noise of `block` steps is drawn at once per realisation (a different but
    equally distributed noise stream); "held" = MODEL CHANGE: the gust model discretised at
    block * dt and held for `block` control steps.
    block (aos, path="table" only): steps per outer scan iteration for "block" / "held".
    """
    dt, n_steps, t0 = scenario.control_dt, scenario.n_steps, scenario.t0
    nominal, plant = scenario.vehicle, plant_vehicle(scenario)
    law = make_controller(controller, nominal, **scenario.settings_for(controller))
    if layout == "soa":  # design-model leaves (2, 1) broadcast against (2, N) signals
        model = jax.tree.map(lambda a: jnp.asarray(a)[:, None], make_axis_model(nominal))
        law = CONTROLLERS[controller](model, **scenario.settings_for(controller))
    gm = make_gust(
        scenario.gust, dt=dt, altitude=scenario.path.altitude, **dict(scenario.gust_options)
    )
    path_fn = guidance.make_path(scenario.path)
    filt_init, filt_step = guidance.make_command_filter(
        scenario.filter_omega, scenario.filter_zeta, dt
    )
    outer, alt, yaw = scenario.outer_loop, scenario.altitude_loop, scenario.yaw_loop
    max_att = jnp.deg2rad(scenario.max_attitude_deg)
    max_pos = scenario.max_position_error
    u_limit = jnp.stack([nominal.tau_phi_max, nominal.tau_theta_max])
    h = dt / scenario.plant_substeps
    table = _path_table(scenario)

    def refs(k, xs):
        if path == "table":
            return xs
        t = k * dt
        return (t, *guidance.path_derivatives(path_fn, t))

    if gust_impl in ("elementwise", "block"):
        gm = elementwise_dryden(scenario)
    if gust_impl == "held":
        gm = make_gust(
            scenario.gust,
            dt=block * dt,
            altitude=scenario.path.altitude,
            **dict(scenario.gust_options),
        )

    def wind_of(gstate):
        if gust == "none":
            return jnp.zeros(3), gstate
        return gm.step(gstate)

    if layout == "aos":
        from coaxjax import dynamics

        def field(x, u):
            if derivative == "elementwise":
                th, tq, w = u
                d = soa_derivative(
                    plant,
                    tuple(x[i] for i in range(12)),
                    th,
                    (tq[0], tq[1], tq[2]),
                    (w[0], w[1], w[2]),
                )
                return jnp.stack(d)
            return dynamics.state_derivative(plant, x, u[0], u[1], u[2])

        def one(gains, key, intensity):
            def step(s, xs, wind=None, noise=None):
                x, cst, fst, gst, z_int, met, k = s
                t, pos_d, vel_d, acc_d = refs(k, xs)
                pos_err, vel_err = pos_d - x[0:3], vel_d - x[3:6]
                att_cmd = guidance.attitude_command(
                    pos_err, vel_err, acc_d, nominal.g, outer, nominal.tilt_max
                )
                (ang_d, rate_d, accel_d), fst = filt_step(fst, att_cmd)
                tau, cst = law.step(
                    gains,
                    cst,
                    AxisMeasurement(x[6:8], x[9:11]),
                    AxisReference(ang_d, rate_d, accel_d),
                    dt,
                )
                tau_psi = jnp.clip(
                    nominal.Izz * (-yaw.kp * x[8] - yaw.kd * x[11]),
                    -nominal.tau_psi_max,
                    nominal.tau_psi_max,
                )
                torque = jnp.concatenate([tau, tau_psi[None]])
                thrust = guidance.altitude_thrust(
                    nominal.mass,
                    nominal.g,
                    pos_err[2],
                    z_int,
                    vel_err[2],
                    acc_d[2],
                    jnp.cos(x[6]) * jnp.cos(x[7]),
                    alt,
                    nominal.thrust_max,
                )
                z_int = jnp.clip(z_int + pos_err[2] * dt, -2.0, 2.0)
                if noise is not None:  # "block": the noise of this step was drawn with its block
                    wind = gst.sigma * jnp.sum(gm.C * gst.x[None, :], axis=1)
                    gx = jnp.sum(gm.Ad * gst.x[None, :], 1) + jnp.sum(gm.Lq * noise[None, :], 1)
                    gst = gst._replace(x=gx)
                elif wind is None:
                    wind, gst = wind_of(gst)
                xn = x
                for _ in range(scenario.plant_substeps):
                    if integrator == "rk4":
                        from coaxjax.integrators import rk4_step

                        xn = rk4_step(field, xn, (thrust, torque, wind), h)
                    else:
                        xn = xn + h * field(xn, (thrust, torque, wind))
                failed_now = (
                    ~jnp.all(jnp.isfinite(xn))
                    | jnp.any(jnp.abs(xn[6:8]) > max_att)
                    | (jnp.sqrt(jnp.sum(pos_err**2)) > max_pos)
                    | (jnp.abs(jnp.cos(xn[7])) < 1e-2)
                )
                met = update_metrics(
                    met, t, dt, t0, ang_d - x[6:8], tau, pos_err, u_limit, failed_now
                )
                xn = jnp.where(met.failed, x, xn)
                return (xn, cst, fst, gst, z_int, met, k + 1), None

            p0, v0, _ = guidance.path_derivatives(path_fn, jnp.zeros(()))
            x0 = jnp.zeros(12).at[0:3].set(p0).at[3:6].set(v0)
            s0 = (
                x0,
                law.init(gains),
                filt_init(jnp.zeros(2)),
                gm.init(key, intensity),
                jnp.zeros(()),
                init_metrics(),
                jnp.zeros((), jnp.int32),
            )
            xs = table if path == "table" else None
            if gust_impl in ("block", "held"):
                nb = n_steps // block
                xs = jax.tree.map(lambda a: a.reshape(nb, block, *a.shape[1:]), table)

                def outer_step(s, inp):
                    b, rows = inp
                    if gust_impl == "held":
                        wind, gst = gm.step(s[3])
                        s = (*s[:3], gst, *s[4:])
                        return jax.lax.scan(
                            lambda c, r: step(c, r, wind=wind), s, rows, unroll=unroll
                        )[0], None
                    gkey = jax.random.fold_in(s[3].key, b)
                    noise = jax.random.normal(gkey, (block, gm.Ad.shape[0]), jnp.float32)
                    return jax.lax.scan(
                        lambda c, r: step(c, r[0], noise=r[1]), s, (rows, noise), unroll=unroll
                    )[0], None

                s, _ = jax.lax.scan(outer_step, s0, (jnp.arange(nb), xs))
            else:
                s, _ = jax.lax.scan(step, s0, xs, length=n_steps, unroll=unroll)
            return finalize_metrics(s[5], n_steps * dt, t0, dt)._asdict()

        def batch(gains, keys, intensity):
            return jax.vmap(lambda k: one(gains, k, intensity))(keys)

        return batch

    # ---- structure of arrays: tuple of 12 (N,) arrays, controller leaves (2, N) ----------
    def batch_soa(gains, keys, intensity):
        n = keys.shape[0]
        g2 = jax.tree.map(lambda a: jnp.asarray(a)[:, None], gains)  # (2, 1): broadcasts

        def field(x, thrust, tau, wind):
            return soa_derivative(plant, x, thrust, tau, wind)

        def step(s, xs):
            x, cst, fst, gst, z_int, met, k = s
            t, pos_d, vel_d, acc_d = refs(k[0], xs) if path != "table" else xs
            pos_err = tuple(pos_d[i] - x[i] for i in range(3))
            vel_err = tuple(vel_d[i] - x[3 + i] for i in range(3))
            # outer loop as guidance.attitude_command, elementwise
            ax = acc_d[0] + outer.kp * pos_err[0] + outer.kd * vel_err[0]
            ay = acc_d[1] + outer.kp * pos_err[1] + outer.kd * vel_err[1]
            th_c = jnp.clip(jnp.arctan(ax / nominal.g), -nominal.tilt_max, nominal.tilt_max)
            ph_c = jnp.clip(
                jnp.arctan(-ay * jnp.cos(th_c) / nominal.g), -nominal.tilt_max, nominal.tilt_max
            )
            (ang_d, rate_d, accel_d), fst = filt_step(fst, jnp.stack([ph_c, th_c]))
            ang, rate = jnp.stack([x[6], x[7]]), jnp.stack([x[9], x[10]])
            tau, cst = law.step(
                g2, cst, AxisMeasurement(ang, rate), AxisReference(ang_d, rate_d, accel_d), dt
            )
            tau_psi = jnp.clip(
                nominal.Izz * (-yaw.kp * x[8] - yaw.kd * x[11]),
                -nominal.tau_psi_max,
                nominal.tau_psi_max,
            )
            thrust = guidance.altitude_thrust(
                nominal.mass,
                nominal.g,
                pos_err[2],
                z_int,
                vel_err[2],
                acc_d[2],
                jnp.cos(x[6]) * jnp.cos(x[7]),
                alt,
                nominal.thrust_max,
            )
            z_int = jnp.clip(z_int + pos_err[2] * dt, -2.0, 2.0)
            if gust == "none":
                wind = (jnp.zeros(n),) * 3
            else:
                w, gst = jax.vmap(gm.step)(gst)
                wind = (w[:, 0], w[:, 1], w[:, 2])
            xn = x
            for _ in range(scenario.plant_substeps):
                if integrator == "rk4":
                    xn = _rk4_tuple(
                        lambda y: field(y, thrust, (tau[0], tau[1], tau_psi), wind), xn, h
                    )
                else:
                    d = field(xn, thrust, (tau[0], tau[1], tau_psi), wind)
                    xn = tuple(a + h * b for a, b in zip(xn, d, strict=True))
            finite = jnp.all(jnp.stack([jnp.isfinite(a) for a in xn]), axis=0)
            pe2 = pos_err[0] ** 2 + pos_err[1] ** 2 + pos_err[2] ** 2
            failed_now = (
                ~finite
                | (jnp.abs(xn[6]) > max_att)
                | (jnp.abs(xn[7]) > max_att)
                | (jnp.sqrt(pe2) > max_pos)
                | (jnp.abs(jnp.cos(xn[7])) < 1e-2)
            )
            met = jax.vmap(update_metrics, in_axes=(0, None, None, None, 1, 1, 1, None, 0))(
                met, t, dt, t0, ang_d - ang, tau, jnp.stack(pos_err), u_limit, failed_now
            )
            xn = tuple(jnp.where(met.failed, a, b) for a, b in zip(x, xn, strict=True))
            return (xn, cst, fst, gst, z_int, met, k + 1), None

        p0, v0, _ = guidance.path_derivatives(path_fn, jnp.zeros(()))
        x0 = tuple(jnp.full(n, c) for c in (*p0, *v0)) + (jnp.zeros(n),) * 6
        c0 = jax.tree.map(lambda a: jnp.broadcast_to(a, (2, n)), law.init(g2))
        f0 = filt_init(jnp.zeros((2, n)))
        s0 = (
            x0,
            c0,
            f0,
            jax.vmap(gm.init, in_axes=(0, None))(keys, intensity),
            jnp.zeros(n),
            jax.vmap(lambda _: init_metrics())(jnp.arange(n)),
            jnp.zeros(n, jnp.int32),
        )
        if path == "table":
            xs = (table[0], table[1], table[2], table[3])
            s, _ = jax.lax.scan(
                lambda c, r: step(c, (r[0], r[1], r[2], r[3])), s0, xs, unroll=unroll
            )
        else:
            s, _ = jax.lax.scan(step, s0, None, length=n_steps, unroll=unroll)
        return jax.vmap(lambda m: finalize_metrics(m, n_steps * dt, t0, dt)._asdict())(s[5])

    if layout != "soa":
        raise ValueError(f"unknown layout {layout!r}")
    return batch_soa


def time_fn(fn, args, repeats: int = 3) -> dict[str, float]:
    """Compile, warm up, then the median wall and process-CPU time of `repeats` calls."""
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t
    jax.block_until_ready(compiled(*args))
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return {
        "compile_s": compile_s,
        "wall_s": float(np.median(walls)),
        "cpu_s": float(np.median(cpus)),
    }


VARIANTS = {
    "baseline (rollout.py)": None,
    "aos, path table": dict(path="table"),
    "aos, path table, unroll 4": dict(path="table", unroll=4),
    "aos, euler (ablation)": dict(integrator="euler"),
    "aos, elementwise derivative": dict(derivative="elementwise"),
    "aos, elementwise gust": dict(gust_impl="elementwise"),
    "aos, elementwise derivative + gust, path table": dict(
        derivative="elementwise", gust_impl="elementwise", path="table"
    ),
    "aos, elementwise, path table, noise drawn per 50-step block": dict(
        derivative="elementwise", gust_impl="block", block=50, path="table"
    ),
    "aos, elementwise, path table, gust held 10 steps (model change)": dict(
        derivative="elementwise", gust_impl="held", block=10, path="table"
    ),
    "soa, path table": dict(layout="soa", path="table"),
    "soa, path table, unroll 4": dict(layout="soa", path="table", unroll=4),
    "soa, path table, no gust (ablation)": dict(layout="soa", path="table", gust="none"),
    "soa, path table, euler (ablation)": dict(layout="soa", path="table", integrator="euler"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pd")
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS))
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    sc = load_scenario("paper").replace(duration=a.duration)
    from coaxjax import controllers as ctl

    gains = ctl.default_gains(a.controller)
    keys = realisation_keys(0, 0, np.arange(a.n))
    args = (gains, keys, jnp.float32(sc.intensity))
    base_fn = make_batch_rollout(sc, a.controller)
    base = {k: np.asarray(v) for k, v in jax.jit(base_fn)(*args)._asdict().items()}
    steps = a.n * sc.n_steps
    rows = []
    for name in a.variants:
        opts = VARIANTS[name]
        fn = base_fn if opts is None else make_variant(sc, a.controller, **opts)
        if opts is not None and not any(w in name for w in ("ablation", "block", "held")):
            m = jax.jit(fn)(*args)
            err = max(
                float(np.max(np.abs(np.asarray(m[k]) - base[k]) / (np.abs(base[k]) + 1e-6)))
                for k in ("l2_error_roll", "l2_effort_pitch", "rms_position_error")
            )
        else:
            err = 0.0
        t = time_fn(fn, args, a.repeats)
        row = {
            "variant": name,
            "steps_per_s": steps / t["wall_s"],
            "steps_per_cpu_s": steps / t["cpu_s"],
            "max_rel_diff": err,
            **t,
        }
        rows.append(row)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
