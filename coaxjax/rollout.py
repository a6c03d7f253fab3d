"""The closed loop of paper section 3, on N realisations at once: one `lax.scan`.

`make_batch_rollout(scenario, controller)` closes over every static setting and returns a pure
function `batch(gains, keys (N,), intensity, vehicles=None) -> Metrics` with (N,) leaves:
  gains      the attitude law's gain pytree, leaves (2,) = (roll, pitch), or (N, 2) with
             gains_axis=0 (one gain set per realisation)
  keys       PRNG keys of the gust realisations (`realisation_keys`)
  intensity  () gust intensity (m/s, see docs/gusts.md)
  vehicles   VehicleParams of the plant with (N,) leaves (defaults to the scenario's; the
             controllers keep the nominal design model, so perturbations are model uncertainty)
`make_rollout(scenario, controller)` is the same loop with one lane, `rollout(gains, key,
intensity, vehicle) -> RolloutOutput`, which can also record the trajectory.

The realisations are the lanes of one loop, not a vmap of a one-realisation loop: every signal
is component-major and lane-minor (state (12, N), roll/pitch signals (2, N)), so each step is a
few dozen elementwise kernels over contiguous rows that XLA vectorises (docs/performance.md).
Control is sample-and-hold at `control_dt`; the plant integrates `plant_substeps` RK4 (or
semi-implicit Euler) sub-steps per control period with the torque, thrust and gust held.
Metrics accumulate inside the scan; the trajectory is stored only when `record_every > 0`,
decimated by that many control steps. The gust is sampled every `scenario.gust_dt` (a multiple
of the control period; the gust filters are discretised exactly at that step) and held in
between; the scenario's mean wind (`[wind]`, docs/gusts.md) is added to it, so drag and k_* w
see mean plus turbulence.

Burn-in (`scenario.burn_in` > 0, docs/closed_loop.md "Metric window"): the scan starts at
t = -burn_in on the lead-in p_d(t) = p_d(0) + t p_d'(0) (the path's tangent, constant velocity:
for a path that starts at rest, holding its start point), in the same wind and turbulence with
every controller, filter and integrator state running, so the vehicle reaches p_d(0) with the
path's velocity, as it used to start; metrics accumulate only from t0 >= 0, so no law is judged
on the transient from its zero-initialised states.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from coaxjax import dynamics, guidance, integrators
from coaxjax.config import Scenario
from coaxjax.controllers import CONTROLLERS, make_axis_model, make_controller
from coaxjax.controllers.base import AxisMeasurement, AxisReference
from coaxjax.gusts import make_gust
from coaxjax.metrics import Metrics, MetricState, finalize_metrics, init_metrics, update_metrics
from coaxjax.vehicle import VehicleParams

TRAJECTORY_FIELDS = ("t", "state", "pos_ref", "att_ref", "torque", "thrust", "wind")


class LoopState(NamedTuple):
    """Carry of the closed-loop scan, lane-minor: every leaf has the lanes as its LAST axis."""

    x: jnp.ndarray  # (12, N) plant state
    ctrl: Any  # attitude controller state, leaves (2, N)
    filt: guidance.CommandFilterState  # leaves (2, N)
    gust: Any  # gust model state, leaves (..., N)
    z_int: jnp.ndarray  # (N,) altitude-error integral [m s]
    metrics: MetricState  # leaves (2, N) or (N,)


class Trajectory(NamedTuple):
    """Decimated record, each leaf with leading axis n_records. Units as in dynamics."""

    t: jnp.ndarray  # (n,) s, time of the control sample
    state: jnp.ndarray  # (n, 12)
    pos_ref: jnp.ndarray  # (n, 3) desired position [m]
    att_ref: jnp.ndarray  # (n, 2) filtered desired roll, pitch [rad]
    torque: jnp.ndarray  # (n, 3) applied torques [N m]
    thrust: jnp.ndarray  # (n,) [N]
    wind: jnp.ndarray  # (n, 3) gust [m/s]


class RolloutOutput(NamedTuple):
    metrics: Metrics
    final_state: jnp.ndarray  # (12,)
    trajectory: Trajectory | None


def plant_vehicle(scenario: Scenario) -> VehicleParams:
    """The scenario's plant: drag switched off when the scenario says so (docs/model.md E4)."""
    v = scenario.vehicle
    return v if scenario.gust_drag else v.replace(drag_xy=0.0, drag_z=0.0)


def _lanes_last(tree: Any) -> Any:
    """(N, ...) leaves -> (..., N): the realisation axis becomes the minor (contiguous) one."""
    return jax.tree.map(lambda a: jnp.moveaxis(a, 0, -1), tree)


def _make_lane_loop(scenario: Scenario, controller: str, eps: float, record_every: int):
    """loop(gains, keys (N,), intensity, vehicles, gains_axis) -> (Metrics (N,), x (12, N),
    Trajectory with (n, ..., N) leaves or None), the closed loop on N lanes at once.

    Layout (the point of this function, docs/performance.md): every signal is component-major,
    lane-minor, e.g. the state is (12, N) and the roll/pitch signals (2, N), so each step is a
    few elementwise kernels over contiguous (N,) rows that XLA vectorises; the realisation-
    independent parts (the path, its derivatives, the gust discretisation) are computed once per
    step for all lanes. A gust model whose `step` is not written for lanes (`lane_minor`
    False: the deterministic and 1-cosine models) runs under `vmap(..., in_axes=-1,
    out_axes=-1)` once per gust period.
    """
    dt = scenario.control_dt
    n_steps = scenario.n_steps
    duration = n_steps * dt
    t0 = scenario.t0
    gust_every = scenario.gust_every
    n_burn = scenario.n_burn_steps  # control steps before t = 0 (burn-in), metrics off
    if record_every < 0:
        raise ValueError(f"record_every={record_every} must be >= 0")
    if n_steps % gust_every or n_burn % gust_every:
        raise ValueError(f"gust_dt must divide the duration and burn-in ({n_steps} steps)")
    n_blocks = (n_burn + n_steps) // gust_every

    nominal = scenario.vehicle
    settings = scenario.settings_for(controller)
    law_one = make_controller(controller, nominal, eps=eps, **settings)  # (2,) leaves: init
    # the same law on lane-minor signals: design-model leaves (2, 1) broadcast against (2, N)
    model = jax.tree.map(lambda a: a[:, None], make_axis_model(nominal))
    law = CONTROLLERS[controller](model, eps=eps, **settings)
    gust_options = {"altitude": scenario.path.altitude, **dict(scenario.gust_options)}
    gust_model = make_gust(scenario.gust, dt=gust_every * dt, **gust_options)
    has_mean_wind = any(v != 0.0 for v in scenario.mean_wind)  # static: no cost without wind
    mean_wind = jnp.asarray(scenario.mean_wind)[:, None]  # (3, 1) [m/s], inertial
    path = guidance.make_path(scenario.path)
    pos_start, vel_start = (c[:, None] for c in guidance.path_derivatives(path, jnp.zeros(()))[:2])
    filt_init, filt_step = guidance.make_command_filter(
        scenario.filter_omega, scenario.filter_zeta, dt
    )
    outer, alt, yaw = scenario.outer_loop, scenario.altitude_loop, scenario.yaw_loop
    max_att = jnp.deg2rad(scenario.max_attitude_deg)
    max_pos = scenario.max_position_error
    substeps = scenario.plant_substeps
    u_limit = jnp.stack([nominal.tau_phi_max, nominal.tau_theta_max])[:, None]  # (2, 1)
    lanes_step = lambda f: jax.vmap(f, in_axes=-1, out_axes=-1)  # noqa: E731
    gust_step = gust_model.step if gust_model.lane_minor else lanes_step(gust_model.step)

    def init_one(gains, key, intensity):
        # start on the path (or its lead-in at t = -burn_in) with its velocity, level, at rest
        # in rotation
        pos0, vel0, _ = guidance.path_derivatives(path, jnp.zeros(()))
        x0 = jnp.zeros(12).at[0:3].set(pos0 - n_burn * dt * vel0).at[3:6].set(vel0)
        return LoopState(
            x=x0,
            ctrl=law_one.init(gains),
            filt=filt_init(jnp.zeros(2)),
            gust=gust_model.init(key, intensity),
            z_int=jnp.zeros(()),
            metrics=init_metrics(x0.dtype),
        )

    def loop(gains, keys, intensity, vehicles, gains_axis):
        plant = plant_vehicle(scenario) if vehicles is None else vehicles  # leaves () or (N,)
        init = jax.vmap(init_one, in_axes=(gains_axis, 0, None), out_axes=-1)
        s0 = init(gains, keys, intensity)
        # gains as (2, 1) (shared) or (2, N) (one set per lane)
        g = jax.tree.map(lambda a: a[:, None], gains) if gains_axis is None else _lanes_last(gains)
        field = lambda x, u: dynamics.state_derivative(plant, x, u[0], u[1], u[2])  # noqa: E731

        def plant_step(x, u, trig):
            """One control period with u held; trig: the sines of x (the step has them)."""
            if scenario.integrator != "rk4":
                stepper = integrators.semi_implicit_euler_12
                return integrators.hold_and_substep(stepper, field, x, u, dt, substeps)
            if substeps == 1:  # RK4 with the stage sines shared (dynamics.rk4_step)
                return dynamics.rk4_step(plant, x, u, dt, trig)
            rk4 = lambda _, xi, ui, h: dynamics.rk4_step(plant, xi, ui, h)  # noqa: E731
            return integrators.hold_and_substep(rk4, field, x, u, dt, substeps)

        def control_step(s: LoopState, k, wind):
            x = s.x
            t = k * dt
            # the path does not depend on the realisation: once per step, (3, 1) columns
            pos_d, vel_d, acc_d = (c[:, None] for c in guidance.path_derivatives(path, t))
            if n_burn:  # burn-in (t < 0): the tangent lead-in p_d(0) + t p_d'(0)
                lead = t < 0
                pos_d = jnp.where(lead, pos_start + t * vel_start, pos_d)
                vel_d = jnp.where(lead, vel_start, vel_d)
                acc_d = jnp.where(lead, 0.0, acc_d)
            pos_err = pos_d - x[0:3]
            vel_err = vel_d - x[3:6]
            # outer position loop -> desired roll/pitch, then the command filter (section 5)
            trig = dynamics.angle_trig(x)  # sin, cos of (phi, theta, psi), once per step
            att_cmd = guidance.attitude_command(
                pos_err, vel_err, acc_d, nominal.g, outer, nominal.tilt_max,
                (trig.sin[2], trig.cos[2]),
            )  # fmt: skip
            (ang_d, rate_d, accel_d), filt = filt_step(s.filt, att_cmd)
            meas = AxisMeasurement(angle=x[6:8], rate=x[9:11])
            ref = AxisReference(angle=ang_d, rate=rate_d, accel=accel_d)
            tau, ctrl = law.step(g, s.ctrl, meas, ref, dt)
            # yaw held at zero by a PD on (psi, r)
            tau_psi = jnp.clip(
                nominal.Izz * (-yaw.kp * x[8] - yaw.kd * x[11]),
                -nominal.tau_psi_max,
                nominal.tau_psi_max,
            )
            torque = jnp.concatenate([tau, tau_psi[None]])
            tilt_cos = trig.cos[0] * trig.cos[1]
            thrust = guidance.altitude_thrust(
                nominal.mass, nominal.g, pos_err[2], s.z_int, vel_err[2], acc_d[2],
                tilt_cos, alt, nominal.thrust_max,
            )  # fmt: skip
            z_int = jnp.clip(s.z_int + pos_err[2] * dt, -2.0, 2.0)  # anti-windup clamp
            x_new = plant_step(x, (thrust, torque, wind), trig)
            att_err = ang_d - x[6:8]
            failed_now = (
                ~jnp.all(jnp.isfinite(x_new), axis=0)
                | jnp.any(jnp.abs(x_new[6:8]) > max_att, axis=0)
                | (jnp.sqrt(jnp.sum(pos_err**2, axis=0)) > max_pos)
                | dynamics.gimbal_singular(x_new)
            )
            metrics = update_metrics(
                s.metrics, t, dt, t0, att_err, tau, pos_err, u_limit, failed_now
            )
            # a failed realisation keeps its last finite state: it cannot poison anything
            x_new = jnp.where(metrics.failed, x, x_new)
            rec = None
            if record_every:
                lanes = x.shape[1:]
                rec = Trajectory(
                    t, x, jnp.broadcast_to(pos_d, (3, *lanes)),
                    jnp.broadcast_to(ang_d, (2, *lanes)), torque, thrust, wind,
                )  # fmt: skip
            return LoopState(x_new, ctrl, filt, s.gust, z_int, metrics), rec

        def gust_block(s: LoopState, b):
            # one gust sample, held over gust_every control periods (sample-and-hold)
            wind, gust = gust_step(s.gust)
            if has_mean_wind:  # mean wind + turbulence (docs/gusts.md, "Mean wind")
                wind = wind + mean_wind
            s = s._replace(gust=gust)
            ks = b * gust_every + jnp.arange(gust_every, dtype=jnp.int32) - n_burn
            return jax.lax.scan(lambda c, k: control_step(c, k, wind), s, ks)

        s, traj = jax.lax.scan(gust_block, s0, jnp.arange(n_blocks, dtype=jnp.int32))
        metrics = finalize_metrics(s.metrics, duration, t0, dt)
        if record_every:  # (n_blocks, gust_every, ...) -> every record_every-th step from t = 0
            traj = jax.tree.map(
                lambda r: r.reshape((n_burn + n_steps, *r.shape[2:]))[n_burn::record_every], traj
            )
        return metrics, s.x, traj

    return loop


def make_rollout(
    scenario: Scenario,
    controller: str,
    *,
    eps: float = 0.0,
    record_every: int = 0,
) -> Callable[..., RolloutOutput]:
    """Build the one-realisation closed loop (see module docstring).

    eps > 0 smooths the sliding-mode sign functions (tuning only); record_every > 0 stores the
    trajectory every that many control steps. It is the lane loop of `make_batch_rollout` with
    one lane (the same code, so the same numbers up to float32 rounding).
    """
    loop = _make_lane_loop(scenario, controller, eps, record_every)

    def rollout(gains, key, intensity, vehicle: VehicleParams | None = None) -> RolloutOutput:
        m, x, traj = loop(gains, jnp.asarray(key)[None], intensity, vehicle, None)
        one = lambda a: a[..., 0]  # noqa: E731  drop the lane axis (of size 1)
        if traj is not None:
            traj = traj._replace(**{f: one(getattr(traj, f)) for f in TRAJECTORY_FIELDS[1:]})
        return RolloutOutput(jax.tree.map(one, m), one(x), traj)

    return rollout


# Lanes per pass of the loop: the ~90 kernels of a control step stream the (12, N) state and
# the (2, N) signals; up to a few thousand lanes per core they stay in the L2/L3 caches
# (measured on this machine: 8.1e6 realisation-steps/s per core at 4096 lanes, 3.5e6 at
# 50 000, docs/performance.md). Larger batches run as sequential passes of LANE_CHUNK lanes.
LANE_CHUNK = 4096
# XLA's CPU code for a lane count that is not a multiple of the vector width ends in scalar
# tail code that rounds differently; lane counts that are multiples of LANE_BLOCK keep every
# realisation in full-width vector code, so its numbers do not depend on the batch size
LANE_BLOCK = 64


def make_batch_rollout(
    scenario: Scenario, controller: str, *, eps: float = 0.0, gains_axis: int | None = None
) -> Callable[..., Metrics]:
    """Vectorised metrics over realisations: f(gains, keys (N,), intensity, vehicles=None).

    gains_axis=0 maps a leading gain-set axis alongside the keys; vehicles (if given) carry a
    leading axis N too. Returns Metrics with (N,) leaves. The N realisations are lanes of one
    loop (`_make_lane_loop`), not a vmap of the one-realisation rollout: see its docstring.
    N > LANE_CHUNK runs as n = ceil(N / LANE_CHUNK) sequential passes (`lax.map`) of
    ceil(N / n) lanes rounded up to a multiple of LANE_BLOCK (padded by repeating
    realisations whose results are dropped): memory and cache use stay those of one pass.
    Under `jax.jit` with the keys sharded, call it inside `shard_map` (`sweep.sharded_batch`),
    so that each device runs its own passes.
    """
    if gains_axis not in (None, 0):
        raise ValueError(f"gains_axis must be None or 0, got {gains_axis}")
    loop = _make_lane_loop(scenario, controller, eps, 0)

    def batch(gains, keys, intensity, vehicles=None):
        n = keys.shape[0]
        if n <= LANE_CHUNK:
            return loop(gains, keys, intensity, vehicles, gains_axis)[0]
        n_pass = -(-n // LANE_CHUNK)
        width = -(-n // (n_pass * LANE_BLOCK)) * LANE_BLOCK  # <= LANE_CHUNK, little padding
        lane = jnp.arange(n_pass * width) % n  # padding repeats the first realisations
        per_lane = (keys, vehicles, gains if gains_axis == 0 else None)
        blocks = jax.tree.map(lambda a: a[lane].reshape(n_pass, width, *a.shape[1:]), per_lane)

        def one_pass(b):
            k, v, g = b
            return loop(gains if gains_axis is None else g, k, intensity, v, gains_axis)[0]

        out = jax.lax.map(one_pass, blocks)
        return jax.tree.map(lambda a: a.reshape(-1)[:n], out)

    return batch


def realisation_keys(seed: int, intensity_index: int, indices: jnp.ndarray) -> jnp.ndarray:
    """Key of realisation i at intensity j from (seed, j, i) alone (DESIGN.md section 9).

    The same keys serve every controller and gain set: common random numbers.
    """
    base = jax.random.fold_in(jax.random.key(seed), intensity_index)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(indices, jnp.uint32))
