"""The closed loop of paper section 3, on N realisations at once: one `lax.scan`.

`make_batch_rollout(scenario, controller)` closes over every static setting and returns a pure
function `batch(gains, keys (N,), intensity, vehicles=None) -> Metrics` with (N,) leaves:
  gains      the attitude law's gain pytree, leaves (2,) = (roll, pitch), or (N, 2) with
             gains_axis=0 (one gain set per realisation)
  keys       PRNG keys of the gust realisations (`realisation_keys`)
  intensity  () gust intensity (m/s, see docs/gusts.md), or (N,): one per realisation (lane), so
             several intensities can share one batch
  vehicles   VehicleParams of the plant with (N,) leaves (defaults to the scenario's; the
             controllers keep the nominal design model, so perturbations are model uncertainty)
`make_rollout(scenario, controller)` is the same loop with one lane, `rollout(gains, key,
intensity, vehicle) -> RolloutOutput`, which can also record the trajectory.

Gust override (worst-case search, rare events): both factories take `gust_model=` (a
`GustModel` sampled at `scenario.gust_dt`, e.g. a noise-driven or explicitly parameterised gust)
in place of the scenario's; its `init(lane_input, intensity)` then receives the per-lane
`gust_inputs` argument (a pytree with leading axis N, or one lane's for `rollout`) instead of
the PRNG key. The keys still seed everything else (sensor noise, stage initialisation).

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
path's velocity, the state a run without burn-in starts in; metrics accumulate only from
t0 >= 0, so no law is judged on the transient from its zero-initialised states.

One control period is a chain of stages (coaxjax.loop, composed like optax.chain), each an
(init, step) pair with its own state in the carry: guidance -> [sensors -> estimator] ->
controller -> [PWM -> servo -> rotor lag -> delay] -> plant -> metrics. The bracketed stages
come from the scenario's `loop` (coaxjax.realism: presets `ideal`, where they are absent and
the results are those of the idealised loop bit for bit, and `realistic`); a stage's optional
`block` runs once per gust period. Adding a stage is adding it to the chain in `_make_lane_loop`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from coaxjax import dynamics, guidance, integrators, noise_space, realism
from coaxjax.config import Scenario
from coaxjax.controllers import CONTROLLERS, make_axis_model, make_controller
from coaxjax.controllers.base import AxisMeasurement, AxisReference
from coaxjax.gusts import make_lane_gust
from coaxjax.gusts.base import GustModel
from coaxjax.loop import Bus, Stage, chain, stateless
from coaxjax.metrics import (
    Metrics,
    MetricState,
    finalize_metrics,
    init_metrics,
    squared_norm3,
    update_metrics,
)
from coaxjax.vehicle import VehicleParams

TRAJECTORY_FIELDS = (
    "t", "state", "pos_ref", "att_ref", "torque", "thrust", "wind",
    "meas_angle", "meas_rate", "torque_cmd",
)  # fmt: skip


class LoopState(NamedTuple):
    """Carry of the closed-loop scan, lane-minor: every leaf has the lanes as its LAST axis."""

    x: jnp.ndarray  # (12, N) plant state
    stages: tuple  # the states of the chained stages (guidance, ..., metrics), coaxjax.loop
    gust: Any  # gust model state, leaves (..., N)


class Trajectory(NamedTuple):
    """Decimated record, each leaf with leading axis n_records. Units as in dynamics."""

    t: jnp.ndarray  # (n,) s, time of the control sample
    state: jnp.ndarray  # (n, 12) true state
    pos_ref: jnp.ndarray  # (n, 3) desired position [m]
    att_ref: jnp.ndarray  # (n, 2) filtered desired roll, pitch [rad]
    torque: jnp.ndarray  # (n, 3) torques applied to the plant [N m]
    thrust: jnp.ndarray  # (n,) thrust applied to the plant [N]
    wind: jnp.ndarray  # (n, 3) gust [m/s]
    meas_angle: jnp.ndarray  # (n, 2) roll, pitch the controller saw [rad]
    meas_rate: jnp.ndarray  # (n, 2) p, q the controller saw [rad/s]
    torque_cmd: jnp.ndarray  # (n, 3) torques the controllers commanded [N m]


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


def _guidance_stage(scenario: Scenario) -> Stage:
    """Path, outer position loop, command filter, yaw PD and altitude PID (docs/closed_loop.md
    steps 1-3, 5, 6), on the true position and velocity or, where the bus has them, on the
    navigation estimate (pos_hat, vel_hat: coaxjax.navigation), and on the true yaw.

    Reads k, t, x (and pos_hat, vel_hat, trig where present). Writes pos_d (3, 1), pos_err,
    vel_err (3, N) (the true errors: the metrics'), trig (the sines and cosines of the true
    angles, shared with the plant's RK4), ref (AxisReference (2, N)), tau_psi (N,),
    thrust_cmd (N,). State: (command filter state (2,), altitude-error integral () m s,
    horizontal position-error integral (2,) m s: zero unless the outer loop has ki > 0).
    """
    dt = scenario.control_dt
    nominal = scenario.vehicle
    path = guidance.make_path(scenario.path)
    filt_init, filt_step = guidance.make_command_filter(
        scenario.filter_omega, scenario.filter_zeta, dt
    )
    outer, alt, yaw = scenario.outer_loop, scenario.altitude_loop, scenario.yaw_loop
    n_burn = scenario.n_burn_steps
    pos_start, vel_start = (c[:, None] for c in guidance.path_derivatives(path, jnp.zeros(()))[:2])
    xy_limit = guidance.integral_limit(outer, nominal.g, nominal.tilt_max)

    def init(gains, key, intensity):
        xy = (jnp.zeros(2),) if outer.ki else ()  # the PD carries no integral
        return filt_init(jnp.zeros(2)), jnp.zeros(()), *xy

    def step(bus: Bus, state):
        filt, z_int, *xy = state
        xy_int = xy[0] if xy else None
        x = bus["x"]
        # the path does not depend on the realisation: once per step, (3, 1) columns
        t = bus["t"]
        pos_d, vel_d, acc_d = (c[:, None] for c in guidance.path_derivatives(path, t))
        if n_burn:  # burn-in (t < 0): the tangent lead-in p_d(0) + t p_d'(0)
            lead = t < 0
            pos_d = jnp.where(lead, pos_start + t * vel_start, pos_d)
            vel_d = jnp.where(lead, vel_start, vel_d)
            acc_d = jnp.where(lead, 0.0, acc_d)
        pos_err = pos_d - x[0:3]
        vel_err = vel_d - x[3:6]
        # what the position and altitude loops fly on: the truth, or the navigation estimate
        fly_pos, fly_vel = (pos_err, vel_err) if "pos_hat" not in bus else (
            pos_d - bus["pos_hat"], vel_d - bus["vel_hat"])  # fmt: skip
        # outer position loop -> desired roll/pitch, then the command filter (section 5)
        trig = bus["trig"] if "trig" in bus else dynamics.angle_trig(x)  # once per step
        att_cmd = guidance.attitude_command(
            fly_pos, fly_vel, acc_d, nominal.g, outer, nominal.tilt_max,
            (trig.sin[2], trig.cos[2]), xy_int,
        )  # fmt: skip
        if xy:  # the outer loop's integral, clamped (guidance.integral_limit)
            xy = (jnp.clip(xy_int + fly_pos[0:2] * dt, -xy_limit, xy_limit),)
        (ang_d, rate_d, accel_d), filt = filt_step(filt, att_cmd)
        # yaw held at zero by a PD on (psi, r)
        tau_psi = jnp.clip(
            nominal.Izz * (-yaw.kp * x[8] - yaw.kd * x[11]),
            -nominal.tau_psi_max,
            nominal.tau_psi_max,
        )
        tilt_cos = trig.cos[0] * trig.cos[1]
        thrust = guidance.altitude_thrust(
            nominal.mass, nominal.g, fly_pos[2], z_int, fly_vel[2], acc_d[2],
            tilt_cos, alt, nominal.thrust_max,
        )  # fmt: skip
        z_int = jnp.clip(z_int + fly_pos[2] * dt, -2.0, 2.0)  # anti-windup clamp
        ref = AxisReference(angle=ang_d, rate=rate_d, accel=accel_d)
        bus = bus | {
            "pos_d": pos_d, "pos_err": pos_err, "vel_err": vel_err, "trig": trig,
            "ref": ref, "tau_psi": tau_psi, "thrust_cmd": thrust,
        }  # fmt: skip
        return bus, (filt, z_int, *xy)

    return Stage(init, step)


def _trig_stage() -> Stage:
    """The sines and cosines of the true angles (dynamics.angle_trig), for the loops whose
    sensors run before guidance (the IMU's specific force, then guidance and the plant read
    them). Reads x; writes trig."""
    return stateless(lambda bus: bus | {"trig": dynamics.angle_trig(bus["x"])})


def _truth_estimator() -> Stage:
    """The idealised loop's 'estimator': the controller sees the true (phi, theta), (p, q).
    Reads x; writes meas (AxisMeasurement (2, N))."""
    return stateless(lambda bus: bus | {"meas": AxisMeasurement(bus["x"][6:8], bus["x"][9:11])})


def _controller_stage(law_one, law, g, nominal: VehicleParams, yaw, dt: float) -> Stage:
    """The attitude law on what the estimator gives. Reads meas, ref, tau_psi, thrust_cmd;
    writes torque_cmd (3, N) and, until an actuator stage overwrites them, torque (3, N) and
    thrust (N,): what reaches the plant. State: the law's own (leaves (2,))."""

    def step(bus: Bus, ctrl):
        tau, ctrl = law.step(g, ctrl, bus["meas"], bus["ref"], dt)
        torque = jnp.concatenate([tau, bus["tau_psi"][None]])
        return bus | {"torque_cmd": torque, "torque": torque, "thrust": bus["thrust_cmd"]}, ctrl

    return Stage(lambda gains, key, intensity: law_one.init(gains), step)


def _plant_stage(scenario: Scenario, plant: VehicleParams) -> Stage:
    """One control period of the full model with thrust, torque and gust held (RK4 or semi-
    implicit Euler sub-steps). Reads x, thrust, torque, wind, trig; writes x_next (12, N)."""
    dt, substeps = scenario.control_dt, scenario.plant_substeps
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

    def step(bus: Bus) -> Bus:
        u = (bus["thrust"], bus["torque"], bus["wind"])
        return bus | {"x_next": plant_step(bus["x"], u, bus["trig"])}

    return stateless(step)


def _metrics_stage(scenario: Scenario, nominal: VehicleParams) -> Stage:
    """Streaming metrics (coaxjax.metrics) and the failure test on the next state. Reads t,
    x, x_next, ref, torque, pos_err and, when an actuator stage runs, rate_limited (2, N);
    writes failed (N,). State: MetricState."""
    dt, t0 = scenario.control_dt, scenario.t0
    max_att = jnp.deg2rad(scenario.max_attitude_deg)
    max_pos = scenario.max_position_error
    u_limit = jnp.stack([nominal.tau_phi_max, nominal.tau_theta_max])[:, None]  # (2, 1)

    estimated = scenario.estimated

    def step(bus: Bus, m: MetricState):
        x, x_new, pos_err = bus["x"], bus["x_next"], bus["pos_err"]
        att_err = bus["ref"].angle - x[6:8]
        # the split at the attitude the law saw (metrics module docstring)
        seen = bus["meas"].angle if estimated else None
        est_err = None if seen is None else seen - x[6:8]
        ctl_err = None if seen is None else bus["ref"].angle - seen
        failed_now = (
            ~jnp.all(jnp.isfinite(x_new), axis=0)
            | jnp.any(jnp.abs(x_new[6:8]) > max_att, axis=0)
            | (jnp.sqrt(squared_norm3(pos_err)) > max_pos)
            | dynamics.gimbal_singular(x_new)
        )
        m = update_metrics(
            m, bus["t"], dt, t0, att_err, bus["torque"][0:2], pos_err, u_limit, failed_now,
            bus.get("rate_limited"), attitude=x[6:8],  # true (phi, theta): failure margin
            est_err=est_err, ctl_err=ctl_err,
        )  # fmt: skip
        return bus | {"failed": m.failed}, m

    return Stage(lambda gains, key, intensity: init_metrics(jnp.zeros(()).dtype), step)


def _record(bus: Bus) -> Trajectory:
    """One control sample of the trajectory record (leaves (..., N))."""
    x = bus["x"]
    lanes = x.shape[1:]
    return Trajectory(
        bus["t"], x, jnp.broadcast_to(bus["pos_d"], (3, *lanes)),
        jnp.broadcast_to(bus["ref"].angle, (2, *lanes)), bus["torque"], bus["thrust"],
        bus["wind"], bus["meas"].angle, bus["meas"].rate, bus["torque_cmd"],
    )  # fmt: skip


def _make_lane_loop(
    scenario: Scenario,
    controller: str,
    eps: float,
    record_every: int,
    gust_model: GustModel | None = None,
    winds: tuple[Scenario, ...] | None = None,
):
    """loop(gains, keys (N,), intensity () or (N,), vehicles, gains_axis, gust_inputs=None,
    wind_index=None) ->
    (Metrics (N,), x (12, N), Trajectory with (n, ..., N) leaves or None), the closed loop on N
    lanes at once. gust_model (optional) replaces the scenario's gust; its init then takes the
    per-lane gust_inputs (leading axis N) in place of the keys. winds (optional): K > 1
    scenarios that pin the winds a batch mixes (`Scenario.at_intensity`: mean wind and gust
    airspeed; every other setting is `scenario`'s); wind_index (N,) int then picks each lane's
    (gusts.make_lane_gust), and a lane's numbers are those of a run of its pinned scenario.

    Layout (the point of this function, docs/performance.md): every signal is component-major,
    lane-minor, e.g. the state is (12, N) and the roll/pitch signals (2, N), so each step is a
    few elementwise kernels over contiguous (N,) rows that XLA vectorises; the realisation-
    independent parts (the path, its derivatives, the gust discretisation) are computed once per
    step for all lanes. A gust model whose `step` is not written for lanes (`lane_minor`
    False: the deterministic and 1-cosine models) runs under `vmap(..., in_axes=-1,
    out_axes=-1)` once per gust period.

    One control period is the chain (coaxjax.loop) guidance -> [sensors -> estimator] ->
    controller -> [actuator -> delay] -> plant -> metrics; the bracketed stages come from the
    scenario's `loop` settings (coaxjax.realism) and are absent under the `ideal` preset, where
    the controller sees the true state and its torque acts at once.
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
    cells = tuple(winds) if winds else (scenario,)  # the winds of the batch (K of them)
    override = gust_model is not None
    if len(cells) > 1 and scenario.gust_noise_file:
        raise ValueError("winds needs a gust model per wind (no noise_file)")
    if not override and scenario.gust_noise_file:  # [gust] noise_file: that one realisation
        gust_model = noise_space.replayed_gust(scenario)
    elif not override:
        opts = [{"altitude": c.path.altitude, **dict(c.gust_options)} for c in cells]
        gust_model = make_lane_gust(scenario.gust, dt=gust_every * dt, cells=opts)
    lanes_step = lambda f: jax.vmap(f, in_axes=-1, out_axes=-1)  # noqa: E731
    gust_step = gust_model.step if gust_model.lane_minor else lanes_step(gust_model.step)
    guidance_stage = _guidance_stage(scenario)
    pos0, vel0, _ = guidance.path_derivatives(guidance.make_path(scenario.path), jnp.zeros(()))
    spec = scenario.loop or realism.LoopSpec()  # None: the ideal loop
    start = pos0 - scenario.n_burn_steps * dt * vel0  # where the burn-in starts (x0 below)
    sensing = realism.sensing_stages(
        spec, nominal, dt, vel0, gust_every * dt, start
    )  # (sensors, estimator) or ()
    actuation = realism.actuation_stages(spec, nominal, dt)  # (PWM, servo, rotor, delay) or ()
    metrics_stage = _metrics_stage(scenario, nominal)
    has_mean_wind = any(v != 0.0 for c in cells for v in c.mean_wind)  # static: no cost without
    mean_winds = jnp.asarray([c.mean_wind for c in cells]).T  # (3, K) [m/s], inertial

    def loop(gains, keys, intensity, vehicles, gains_axis, gust_inputs=None, wind_index=None):
        if override == (gust_inputs is None):
            raise ValueError("gust_inputs must be given exactly when a gust_model override is")
        if (len(cells) > 1) != (wind_index is not None):
            raise ValueError("wind_index must be given exactly when winds are (K > 1)")
        int_axis = None if jnp.ndim(intensity) == 0 else 0  # one intensity, or one per lane
        plant = plant_vehicle(scenario) if vehicles is None else vehicles  # leaves () or (N,)
        # gains as (2, 1) (shared) or (2, N) (one set per lane)
        g = jax.tree.map(lambda a: a[:, None], gains) if gains_axis is None else _lanes_last(gains)
        if spec.navigation:  # the outer loop flies on the estimate: sensing before guidance
            front = (_trig_stage(), *sensing, guidance_stage)
        else:
            front = (guidance_stage, *(sensing or (_truth_estimator(),)))
        closed_loop = chain(
            *front,
            _controller_stage(law_one, law, g, nominal, scenario.yaw_loop, dt),
            *actuation,
            _plant_stage(scenario, plant),
            metrics_stage,
        )
        init = jax.vmap(closed_loop.init, in_axes=(gains_axis, 0, int_axis), out_axes=-1)
        pos0, vel0, _ = guidance.path_derivatives(guidance.make_path(scenario.path), jnp.zeros(()))
        # start on the path (or its lead-in at t = -burn_in) with its velocity, level, at rest
        # in rotation
        x0 = jnp.zeros(12).at[0:3].set(pos0 - n_burn * dt * vel0).at[3:6].set(vel0)
        n = keys.shape[0]
        if wind_index is None:  # one wind: (3, 1), broadcast over the lanes
            gust_lane, lane_axis, mean_wind = intensity, int_axis, mean_winds
        else:  # each lane's own wind (3, N), its gust model chosen by wind_index
            gust_lane, lane_axis = (intensity, wind_index), (int_axis, 0)
            mean_wind = mean_winds[:, wind_index]
        s0 = LoopState(
            x=jnp.broadcast_to(x0[:, None], (12, n)),
            stages=init(gains, keys, intensity),
            gust=jax.vmap(gust_model.init, in_axes=(0, lane_axis), out_axes=-1)(
                keys if gust_inputs is None else gust_inputs, gust_lane
            ),
        )

        def control_step(s: LoopState, k, wind):
            bus = {"k": k, "t": k * dt, "x": s.x, "wind": wind}
            bus, stages = closed_loop.step(bus, s.stages)
            # a failed realisation keeps its last finite state: it cannot poison anything
            x_new = jnp.where(bus["failed"], s.x, bus["x_next"])
            rec = _record(bus) if record_every else None
            return LoopState(x_new, stages, s.gust), rec

        def gust_block(s: LoopState, b):
            # one gust sample, held over gust_every control periods (sample-and-hold)
            wind, gust = gust_step(s.gust)
            if has_mean_wind:  # mean wind + turbulence (docs/gusts.md, "Mean wind")
                wind = wind + mean_wind
            s = s._replace(gust=gust, stages=closed_loop.block(s.stages))
            ks = b * gust_every + jnp.arange(gust_every, dtype=jnp.int32) - n_burn
            return jax.lax.scan(lambda c, k: control_step(c, k, wind), s, ks)

        s, traj = jax.lax.scan(gust_block, s0, jnp.arange(n_blocks, dtype=jnp.int32))
        metrics = finalize_metrics(s.stages[-1], duration, t0, dt, scenario.max_attitude_deg,
                                   scenario.max_position_error, scenario.estimated)  # fmt: skip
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
    gust_model: GustModel | None = None,
) -> Callable[..., RolloutOutput]:
    """Build the one-realisation closed loop (see module docstring).

    eps > 0 smooths the sliding-mode sign functions (tuning only); record_every > 0 stores the
    trajectory every that many control steps. It is the lane loop of `make_batch_rollout` with
    one lane (the same code, so the same numbers up to float32 rounding). With gust_model,
    `rollout(gains, key, intensity, vehicle, gust_input)` takes that gust's one-lane input.
    """
    loop = _make_lane_loop(scenario, controller, eps, record_every, gust_model)

    def rollout(
        gains, key, intensity, vehicle: VehicleParams | None = None, gust_input: Any = None
    ) -> RolloutOutput:
        lane = (
            None if gust_input is None else jax.tree.map(lambda a: jnp.asarray(a)[None], gust_input)
        )
        m, x, traj = loop(gains, jnp.asarray(key)[None], intensity, vehicle, None, lane)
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
# On a GPU the lanes are its threads: sequential passes of a few thousand lanes would leave most
# of it idle, so accelerators run up to 2^20 lanes per pass (chosen without a measurement;
# benchmarks/gpu_check.sh measures it). CPU results are unaffected by this setting.
ACCELERATOR_LANE_CHUNK = 1 << 20


def lane_chunk() -> int:
    """Lanes per pass on the default backend: LANE_CHUNK on CPU, ACCELERATOR_LANE_CHUNK else."""
    return LANE_CHUNK if jax.default_backend() == "cpu" else ACCELERATOR_LANE_CHUNK


# XLA's CPU code for a lane count that is not a multiple of the vector width ends in scalar
# tail code that rounds differently; lane counts that are multiples of LANE_BLOCK keep every
# realisation in full-width vector code, so its numbers do not depend on the batch size
LANE_BLOCK = 64


def make_batch_rollout(
    scenario: Scenario,
    controller: str,
    *,
    eps: float = 0.0,
    gains_axis: int | None = None,
    gust_model: GustModel | None = None,
    winds: tuple[Scenario, ...] | None = None,
) -> Callable[..., Metrics]:
    """Vectorised metrics over realisations: f(gains, keys (N,), intensity, vehicles=None,
    gust_inputs=None, wind_index=None).

    gains_axis=0 maps a leading gain-set axis alongside the keys; vehicles (if given) carry a
    leading axis N too; intensity is () or (N,) (one per realisation); gust_inputs (leading axis
    N) feed a gust_model override (module docstring); winds (K > 1 pinned scenarios,
    `Scenario.at_intensity`) with wind_index (N,) int give each lane the wind of its intensity
    (`_make_lane_loop`; a gust_model override then takes init(inputs, (intensity, index)), e.g.
    `noise_space.make_noise_driven_gust(scenario, winds)`). Returns Metrics with (N,) leaves. The N
    realisations are lanes of one loop (`_make_lane_loop`), not a vmap of the one-realisation
    rollout: see its docstring.
    N > LANE_CHUNK runs as n = ceil(N / LANE_CHUNK) sequential passes (`lax.map`) of
    ceil(N / n) lanes rounded up to a multiple of LANE_BLOCK (padded by repeating
    realisations whose results are dropped): memory and cache use stay those of one pass.
    Under `jax.jit` with the keys sharded, call it inside `shard_map` (`sweep.sharded_batch`),
    so that each device runs its own passes.
    """
    if gains_axis not in (None, 0):
        raise ValueError(f"gains_axis must be None or 0, got {gains_axis}")
    loop = _make_lane_loop(scenario, controller, eps, 0, gust_model, winds)

    def batch(gains, keys, intensity, vehicles=None, gust_inputs=None, wind_index=None):
        n = keys.shape[0]
        chunk = lane_chunk()
        if n <= chunk:
            return loop(gains, keys, intensity, vehicles, gains_axis, gust_inputs, wind_index)[0]
        n_pass = -(-n // chunk)
        width = -(-n // (n_pass * LANE_BLOCK)) * LANE_BLOCK  # <= chunk, little padding
        lane = jnp.arange(n_pass * width) % n  # padding repeats the first realisations
        per_lane_intensity = intensity if jnp.ndim(intensity) else None
        per_lane = (keys, vehicles, gains if gains_axis == 0 else None, per_lane_intensity)
        per_lane = per_lane + (gust_inputs, wind_index)
        blocks = jax.tree.map(lambda a: a[lane].reshape(n_pass, width, *a.shape[1:]), per_lane)

        def one_pass(b):
            k, v, g, i, gi, w = b
            g = gains if gains_axis is None else g
            return loop(g, k, intensity if i is None else i, v, gains_axis, gi, w)[0]

        out = jax.lax.map(one_pass, blocks)
        return jax.tree.map(lambda a: a.reshape(-1)[:n], out)

    return batch


def realisation_keys(seed: int, intensity_index: int, indices: jnp.ndarray) -> jnp.ndarray:
    """Key of realisation i at intensity j from (seed, j, i) alone (docs/statistics.md section 1).

    The same keys serve every controller and gain set: common random numbers.
    """
    base = jax.random.fold_in(jax.random.key(seed), intensity_index)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(indices, jnp.uint32))
