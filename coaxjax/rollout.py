"""The closed loop of paper section 3: one realisation, one `lax.scan`.

`make_rollout(scenario, controller)` closes over every static setting and returns a pure
function `rollout(gains, key, intensity, vehicle) -> RolloutOutput` for ONE realisation:
  gains     the attitude law's gain pytree, leaves (2,) = (roll, pitch)
  key       PRNG key of the gust realisation
  intensity () gust intensity (m/s, see docs/gusts.md)
  vehicle   VehicleParams of the plant (defaults to the scenario's; the controllers keep the
            nominal design model, so vehicle perturbations are model uncertainty)
Batch it with `jax.vmap` (see `make_batch_rollout`). Control is sample-and-hold at
`control_dt`; the plant integrates `plant_substeps` RK4 (or semi-implicit Euler) sub-steps per
control period with the torque, thrust and gust held. Metrics accumulate inside the scan; the
trajectory is stored only when `record_every > 0`, decimated by that many control steps. The
gust is sampled every `scenario.gust_dt` (a multiple of the control period; the gust filters
are discretised exactly at that step) and held in between.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from coaxjax import dynamics, guidance, integrators
from coaxjax.config import Scenario
from coaxjax.controllers import make_controller
from coaxjax.controllers.base import AxisMeasurement, AxisReference
from coaxjax.gusts import make_gust
from coaxjax.metrics import Metrics, MetricState, finalize_metrics, init_metrics, update_metrics
from coaxjax.vehicle import VehicleParams

TRAJECTORY_FIELDS = ("t", "state", "pos_ref", "att_ref", "torque", "thrust", "wind")


class LoopState(NamedTuple):
    """Carry of the closed-loop scan."""

    x: jnp.ndarray  # (12,) plant state
    ctrl: Any  # attitude controller state
    filt: guidance.CommandFilterState
    gust: Any  # gust model state
    z_int: jnp.ndarray  # () altitude-error integral [m s]
    metrics: MetricState
    k: jnp.ndarray  # () int32 control step index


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


def make_rollout(
    scenario: Scenario,
    controller: str,
    *,
    eps: float = 0.0,
    record_every: int = 0,
) -> Callable[..., RolloutOutput]:
    """Build the one-realisation closed loop (see module docstring).

    eps > 0 smooths the sliding-mode sign functions (tuning only); record_every > 0 stores the
    trajectory every that many control steps.
    """
    dt = scenario.control_dt
    n_steps = scenario.n_steps
    duration = n_steps * dt
    t0 = scenario.t0
    gust_every = scenario.gust_every
    if record_every < 0:
        raise ValueError(f"record_every={record_every} must be >= 0")
    if n_steps % gust_every:
        raise ValueError(f"gust_dt must divide the duration ({n_steps} control steps)")
    n_blocks = n_steps // gust_every

    nominal = scenario.vehicle
    law = make_controller(controller, nominal, eps=eps, **scenario.settings_for(controller))
    gust_options = {"altitude": scenario.path.altitude, **dict(scenario.gust_options)}
    gust_model = make_gust(scenario.gust, dt=gust_every * dt, **gust_options)
    path = guidance.make_path(scenario.path)
    filt_init, filt_step = guidance.make_command_filter(
        scenario.filter_omega, scenario.filter_zeta, dt
    )
    stepper = {
        "rk4": integrators.rk4_step,
        "semi_implicit_euler": integrators.semi_implicit_euler_12,
    }[scenario.integrator]
    outer, alt, yaw = scenario.outer_loop, scenario.altitude_loop, scenario.yaw_loop
    max_att = jnp.deg2rad(scenario.max_attitude_deg)
    max_pos = scenario.max_position_error
    substeps = scenario.plant_substeps

    def rollout(gains, key, intensity, vehicle: VehicleParams | None = None) -> RolloutOutput:
        plant = plant_vehicle(scenario) if vehicle is None else vehicle
        u_limit = jnp.stack([nominal.tau_phi_max, nominal.tau_theta_max])
        field = lambda x, u: dynamics.state_derivative(plant, x, u[0], u[1], u[2])

        def control_step(s: LoopState, wind):
            x = s.x
            t = s.k * dt
            pos_d, vel_d, acc_d = guidance.path_derivatives(path, t)
            pos_err = pos_d - x[0:3]
            vel_err = vel_d - x[3:6]
            # outer position loop -> desired roll/pitch, then the command filter (section 5)
            att_cmd = guidance.attitude_command(
                pos_err, vel_err, acc_d, nominal.g, outer, nominal.tilt_max, x[8]
            )
            (ang_d, rate_d, accel_d), filt = filt_step(s.filt, att_cmd)
            meas = AxisMeasurement(angle=x[6:8], rate=x[9:11])
            ref = AxisReference(angle=ang_d, rate=rate_d, accel=accel_d)
            tau, ctrl = law.step(gains, s.ctrl, meas, ref, dt)
            # yaw held at zero by a PD on (psi, r)
            tau_psi = jnp.clip(
                nominal.Izz * (-yaw.kp * x[8] - yaw.kd * x[11]),
                -nominal.tau_psi_max,
                nominal.tau_psi_max,
            )
            torque = jnp.concatenate([tau, tau_psi[None]])
            tilt_cos = jnp.cos(x[6]) * jnp.cos(x[7])
            thrust = guidance.altitude_thrust(
                nominal.mass, nominal.g, pos_err[2], s.z_int, vel_err[2], acc_d[2],
                tilt_cos, alt, nominal.thrust_max,
            )  # fmt: skip
            z_int = jnp.clip(s.z_int + pos_err[2] * dt, -2.0, 2.0)  # anti-windup clamp
            x_new = integrators.hold_and_substep(
                stepper, field, x, (thrust, torque, wind), dt, substeps
            )
            att_err = ang_d - x[6:8]
            finite = jnp.all(jnp.isfinite(x_new))
            failed_now = (
                ~finite
                | jnp.any(jnp.abs(x_new[6:8]) > max_att)
                | (jnp.sqrt(jnp.sum(pos_err**2)) > max_pos)
                | dynamics.gimbal_singular(x_new)
            )
            metrics = update_metrics(
                s.metrics, t, dt, t0, att_err, tau, pos_err, u_limit, failed_now
            )
            # a failed realisation keeps its last finite state: it cannot poison anything
            x_new = jnp.where(metrics.failed, x, x_new)
            rec = Trajectory(t, x, pos_d, ang_d, torque, thrust, wind)
            s = LoopState(x_new, ctrl, filt, s.gust, z_int, metrics, s.k + 1)
            return s, (rec if record_every else None)

        def gust_block(s: LoopState, _):
            # one gust sample, held over gust_every control periods (sample-and-hold)
            wind, gust = gust_model.step(s.gust)
            s = s._replace(gust=gust)
            return jax.lax.scan(lambda c, _: control_step(c, wind), s, None, length=gust_every)

        # start on the path with its velocity, level, at rest in rotation
        pos0, vel0, _ = guidance.path_derivatives(path, jnp.zeros(()))
        x0 = jnp.zeros(12).at[0:3].set(pos0).at[3:6].set(vel0)
        s0 = LoopState(
            x=x0,
            ctrl=law.init(gains),
            filt=filt_init(jnp.zeros(2)),
            gust=gust_model.init(key, intensity),
            z_int=jnp.zeros(()),
            metrics=init_metrics(x0.dtype),
            k=jnp.zeros((), jnp.int32),
        )
        s, traj = jax.lax.scan(gust_block, s0, None, length=n_blocks)
        metrics = finalize_metrics(s.metrics, duration, t0, dt)
        if record_every:  # (n_blocks, gust_every, ...) -> every record_every-th control step
            traj = jax.tree.map(lambda r: r.reshape((n_steps, *r.shape[2:]))[::record_every], traj)
        return RolloutOutput(metrics, s.x, traj if record_every else None)

    return rollout


def make_batch_rollout(
    scenario: Scenario, controller: str, *, eps: float = 0.0, gains_axis: int | None = None
) -> Callable[..., Metrics]:
    """Vectorised metrics over realisations: f(gains, keys (N,), intensity, vehicles=None).

    gains_axis=0 maps a leading gain-set axis alongside the keys; vehicles (if given) carry a
    leading axis N too. Returns Metrics with (N,) leaves.
    """
    one = make_rollout(scenario, controller, eps=eps)

    def metrics_only(gains, key, intensity, vehicle):
        return one(gains, key, intensity, vehicle).metrics

    def batch(gains, keys, intensity, vehicles=None):
        if vehicles is None:
            f = lambda g, k: metrics_only(g, k, intensity, None)
            return jax.vmap(f, in_axes=(gains_axis, 0))(gains, keys)
        return jax.vmap(metrics_only, in_axes=(gains_axis, 0, None, 0))(
            gains, keys, intensity, vehicles
        )

    return batch


def realisation_keys(seed: int, intensity_index: int, indices: jnp.ndarray) -> jnp.ndarray:
    """Key of realisation i at intensity j from (seed, j, i) alone (DESIGN.md section 9).

    The same keys serve every controller and gain set: common random numbers.
    """
    base = jax.random.fold_in(jax.random.key(seed), intensity_index)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(indices, jnp.uint32))
