"""Streaming closed-loop metrics, accumulated inside the scan (no trajectory stored).

L2[e] = sqrt(1/(T - t0) int_t0^T |e|^2 dt)  (paper eq. 54), the same for the effort (eq. 55).
Integrals are sums over the control samples in [t0, T) times dt: exact for the effort, which is
held constant over each control period, and a left-rectangle rule for the error (O(dt)).

Clearance metrics (docs/closed_loop.md, "Metrics"): max_attitude = max over the window of
max(|phi|, |theta|) of the true attitude [deg], and the failure margin, how far the flight
stayed from the failure limits (dimensionless, 1 at rest on the path, 0 at a limit), over the
whole flight, burn-in included, as the failure check itself:

  failure_margin = min_t min(1 - max(|phi|, |theta|) / max_attitude_deg,
                             1 - |p_d - p| / max_position_error)
                 = min(1 - flight_att / max_attitude_deg, 1 - flight_pos / max_position_error)

(the min over t of a min of decreasing functions of two maxima is the same expression of the
maxima: flight_att, flight_pos are running maxima from the start of the burn-in).

Estimation and control (docs/closed_loop.md, "Metrics"): the tracking error e = ref - x splits
at the attitude the law sees, x_hat (the estimator's; the true state in the ideal loop), into
  estimation_error = L2[x_hat - x],   control_error = L2[ref - x_hat]   (e = control - estimation)
per axis; in a loop without an estimator the first is 0 and the second is l2_error. Their
mean squares need not add up to the tracking error's (the cross term), but where the
estimation error is the larger part of the mean-square error, the law is tracking its estimate.

Dynamic effort: the L2 of the torque about its window mean, sqrt(mean(u^2) - mean(u)^2) per
axis, accumulated on d = u - u(t0) (the torque at the window's first sample) so that the
steady wind torque does not cancel in float32: sqrt(mean(d^2) - mean(d)^2). The total effort
(55) of a law in a steady wind is mostly its trim torque; the dynamic effort is what it spends
on the gusts and the path.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

RAD2DEG = 57.29577951308232

METRIC_KEYS = (
    "l2_error_roll",
    "l2_error_pitch",
    "l2_effort_roll",
    "l2_effort_pitch",
    "rms_position_error",
    "max_error_roll",
    "max_error_pitch",
    "max_position_error",
    "max_attitude",
    "failure_margin",
    "chattering_roll",
    "chattering_pitch",
    "saturation_roll",
    "saturation_pitch",
    "rate_limit_roll",
    "rate_limit_pitch",
    "estimation_error_roll",
    "estimation_error_pitch",
    "control_error_roll",
    "control_error_pitch",
    "dynamic_effort_roll",
    "dynamic_effort_pitch",
    "failed",
    "failure_time",
)

# The paper's table metrics (eqs. 54-55) and the position error: the sweep summary's sections
# and figures (coaxjax.sweep, coaxjax.plots.sweep).
SUMMARY_METRICS = (
    "l2_error_roll",
    "l2_error_pitch",
    "l2_effort_roll",
    "l2_effort_pitch",
    "rms_position_error",
)
DYNAMIC_METRICS = ("dynamic_effort_roll", "dynamic_effort_pitch")
SPLIT_METRICS = ("estimation_error_roll", "estimation_error_pitch", "control_error_roll",
                 "control_error_pitch")  # fmt: skip


def summary_metrics(estimated: bool) -> tuple[str, ...]:
    """The sweep summary's metrics: SUMMARY_METRICS, the dynamic efforts, and the split at the
    estimate where the laws see one (`Scenario.estimated`; without an estimator it is 0 and
    the tracking error)."""
    return SUMMARY_METRICS + DYNAMIC_METRICS + (SPLIT_METRICS if estimated else ())


# Every per-realisation metric except the failure flag and time: tuning reports (coaxjax.tune).
REPORT_METRICS = tuple(k for k in METRIC_KEYS if k not in ("failed", "failure_time"))

UNITS = {
    "l2_error_roll": "deg",
    "l2_error_pitch": "deg",
    "l2_effort_roll": "N m",
    "l2_effort_pitch": "N m",
    "rms_position_error": "m",
    "max_error_roll": "deg",
    "max_error_pitch": "deg",
    "max_position_error": "m",
    "max_attitude": "deg",
    "failure_margin": "1",
    "chattering_roll": "N m / s",
    "chattering_pitch": "N m / s",
    "saturation_roll": "fraction",
    "saturation_pitch": "fraction",
    "rate_limit_roll": "fraction",
    "rate_limit_pitch": "fraction",
    "estimation_error_roll": "deg",
    "estimation_error_pitch": "deg",
    "control_error_roll": "deg",
    "control_error_pitch": "deg",
    "dynamic_effort_roll": "N m",
    "dynamic_effort_pitch": "N m",
    "failed": "bool",
    "failure_time": "s",
}


# Units of the human-readable tables (summary.md, README, paper tables): efforts in mN m, every
# other metric in its UNITS. Machine-readable files (results.nc, CSV, JSON) keep UNITS (SI).
DISPLAY_UNITS = {
    k: (1e3, "mN m")
    for k in ("l2_effort_roll", "l2_effort_pitch", "dynamic_effort_roll", "dynamic_effort_pitch")
}


def display_unit(key: str) -> tuple[float, str]:
    """(scale, unit) of metric `key` in reports: value_shown = scale * value in UNITS[key]."""
    return DISPLAY_UNITS.get(key, (1.0, UNITS[key]))


class MetricState(NamedTuple):
    """Accumulators; (2,) leaves are (roll, pitch). Angles in rad, torques in N m."""

    err2: jnp.ndarray  # (2,) sum e^2 dt over [t0, T)
    eff2: jnp.ndarray  # (2,) sum u^2 dt
    pos2: jnp.ndarray  # () sum |p_d - p|^2 dt
    max_err: jnp.ndarray  # (2,) max |e| over [t0, T)
    max_pos: jnp.ndarray  # () max |p_d - p|
    tv: jnp.ndarray  # (2,) total variation sum |u_k - u_{k-1}| over [t0, T)
    prev_u: jnp.ndarray  # (2,) last control (for the total variation)
    sat: jnp.ndarray  # (2,) number of saturated samples in [t0, T)
    rate_lim: jnp.ndarray  # (2,) number of samples with the servo at its rate limit
    failed: jnp.ndarray  # () bool
    failure_time: jnp.ndarray  # () s, NaN while not failed
    max_att: jnp.ndarray  # () max over [t0, T) of max(|phi|, |theta|), rad
    est2: jnp.ndarray  # (2,) sum (x_hat - x)^2 dt (0 without an estimator)
    ctl2: jnp.ndarray  # (2,) sum (ref - x_hat)^2 dt (0 without an estimator: err2 then)
    shift: jnp.ndarray  # (2,) the torque at the window's first sample [N m]
    dsum: jnp.ndarray  # (2,) sum (u - shift) dt
    dsq: jnp.ndarray  # (2,) sum (u - shift)^2 dt
    flight_att: jnp.ndarray  # () max of max(|phi|, |theta|) over the flight, burn-in included
    flight_pos: jnp.ndarray  # () max |p_d - p| over the flight, burn-in included


class Metrics(NamedTuple):
    """Final metrics of one realisation (scalars); units in `UNITS`."""

    l2_error_roll: jnp.ndarray
    l2_error_pitch: jnp.ndarray
    l2_effort_roll: jnp.ndarray
    l2_effort_pitch: jnp.ndarray
    rms_position_error: jnp.ndarray
    max_error_roll: jnp.ndarray
    max_error_pitch: jnp.ndarray
    max_position_error: jnp.ndarray
    max_attitude: jnp.ndarray
    failure_margin: jnp.ndarray
    chattering_roll: jnp.ndarray
    chattering_pitch: jnp.ndarray
    saturation_roll: jnp.ndarray
    saturation_pitch: jnp.ndarray
    rate_limit_roll: jnp.ndarray
    rate_limit_pitch: jnp.ndarray
    estimation_error_roll: jnp.ndarray
    estimation_error_pitch: jnp.ndarray
    control_error_roll: jnp.ndarray
    control_error_pitch: jnp.ndarray
    dynamic_effort_roll: jnp.ndarray
    dynamic_effort_pitch: jnp.ndarray
    failed: jnp.ndarray
    failure_time: jnp.ndarray


def squared_norm3(v: jnp.ndarray) -> jnp.ndarray:
    """|v|^2 of a (3, *lanes) vector, written out as v0^2 + v1^2 + v2^2.

    Not jnp.sum(v**2, axis=0): XLA's CPU reduce over the component axis is emitted differently
    above about 600 lanes per device, which would make the position metrics differ by 1 ulp
    with the lane count (so with the sweep's chunk size); the elementwise sum is the same code for
    every lane count and equals the reduce's bits below that size
    (tests/test_sweep.py::test_position_metrics_do_not_depend_on_the_lane_count)."""
    return v[0] ** 2 + v[1] ** 2 + v[2] ** 2


def init_metrics(dtype=jnp.float32) -> MetricState:
    z2 = jnp.zeros(2, dtype)
    z = jnp.zeros((), dtype)
    nan = jnp.array(jnp.nan, dtype)
    return MetricState(z2, z2, z, z2, z, z2, z2, z2, z2, jnp.array(False), nan, z, z2, z2, z2,
                       z2, z2, z, z)  # fmt: skip


def update_metrics(
    m: MetricState,
    t: jnp.ndarray,
    dt: float,
    t0: float,
    att_err: jnp.ndarray,
    u: jnp.ndarray,
    pos_err: jnp.ndarray,
    u_limit: jnp.ndarray,
    failed_now: jnp.ndarray,
    rate_limited: jnp.ndarray | None = None,
    attitude: jnp.ndarray | None = None,
    est_err: jnp.ndarray | None = None,
    ctl_err: jnp.ndarray | None = None,
) -> MetricState:
    """Add one control sample at time t (s): att_err (2, *lanes) rad, u (2, *lanes) N m (the
    torque applied to the plant), pos_err (3, *lanes) m (lanes: none for one realisation, or
    N); rate_limited (2, *lanes) bool: the servo was at its rate limit (None: no servo);
    attitude (2, *lanes) rad: the true (phi, theta) (None: max_attitude not accumulated);
    est_err = x_hat - x and ctl_err = ref - x_hat (2, *lanes) rad: the split at the estimate
    (None: no estimator, the law sees the true state)."""
    active = (t >= t0 - 0.5 * dt) & ~m.failed
    w = jnp.where(active, dt, 0.0)
    pe2 = squared_norm3(pos_err)
    first = t < t0 + 0.5 * dt  # no variation counted across the start of the window
    tv_inc = jnp.where(active & ~first, jnp.abs(u - m.prev_u), 0.0)
    newly = failed_now & ~m.failed
    shift = jnp.where(active & first, u, m.shift)  # u(t0): the dynamic effort's offset
    d = u - shift
    return MetricState(
        err2=m.err2 + w * att_err**2,
        eff2=m.eff2 + w * u**2,
        pos2=m.pos2 + w * pe2,
        max_err=jnp.where(active, jnp.maximum(m.max_err, jnp.abs(att_err)), m.max_err),
        max_pos=jnp.where(active, jnp.maximum(m.max_pos, jnp.sqrt(pe2)), m.max_pos),
        tv=m.tv + tv_inc,
        prev_u=u,
        sat=m.sat + jnp.where(active & (jnp.abs(u) >= 0.999 * u_limit), 1.0, 0.0),
        rate_lim=m.rate_lim
        if rate_limited is None
        else m.rate_lim + jnp.where(active & rate_limited, 1.0, 0.0),
        failed=m.failed | failed_now,
        failure_time=jnp.where(newly, t, m.failure_time),
        max_att=m.max_att
        if attitude is None
        else jnp.where(
            active, jnp.maximum(m.max_att, jnp.max(jnp.abs(attitude), axis=0)), m.max_att
        ),
        est2=m.est2 if est_err is None else m.est2 + w * est_err**2,
        ctl2=m.ctl2 if ctl_err is None else m.ctl2 + w * ctl_err**2,
        shift=shift,
        dsum=m.dsum + w * d,
        dsq=m.dsq + w * d**2,
        flight_att=m.flight_att
        if attitude is None
        else jnp.where(
            m.failed, m.flight_att, jnp.maximum(m.flight_att, jnp.max(jnp.abs(attitude), axis=0))
        ),
        flight_pos=jnp.where(m.failed, m.flight_pos, jnp.maximum(m.flight_pos, jnp.sqrt(pe2))),
    )


def finalize_metrics(
    m: MetricState,
    duration: float,
    t0: float,
    dt: float,
    max_attitude_deg: float,
    max_position_error: float,
    estimated: bool = False,
) -> Metrics:
    """Normalise the sums over the window T - t0 (eqs. 54-55); angles reported in degrees.
    The failure limits (the scenario's max_attitude_deg [deg], max_position_error [m]) scale
    the failure margin (module docstring). `estimated`: the law saw an estimate (est2, ctl2
    accumulated); otherwise the estimation error is 0 and the control error the tracking error.
    Every metric is NaN where the realisation failed (`failed`, `failure_time` kept)."""
    span = duration - t0
    n = span / dt
    l2e = jnp.sqrt(m.err2 / span) * RAD2DEG
    l2u = jnp.sqrt(m.eff2 / span)
    chat = m.tv / span
    # A failed realisation reports NaN for every metric (docs/statistics.md section 2): its
    # partial sums over a cut-short window would otherwise look small; `failed` and
    # `failure_time` say what happened.
    nan_if_failed = lambda x: jnp.where(m.failed, jnp.nan, x)  # noqa: E731
    max_att_deg = m.max_att * RAD2DEG
    margin = jnp.minimum(  # over the whole flight (module docstring)
        1.0 - m.flight_att * RAD2DEG / max_attitude_deg, 1.0 - m.flight_pos / max_position_error
    )
    l2x = jnp.sqrt(m.est2 / span) * RAD2DEG if estimated else jnp.zeros_like(l2e)
    l2c = jnp.sqrt(m.ctl2 / span) * RAD2DEG if estimated else l2e
    mean_d = m.dsum / span
    dyn = jnp.sqrt(jnp.maximum(m.dsq / span - mean_d**2, 0.0))
    return Metrics(
        l2_error_roll=nan_if_failed(l2e[0]),
        l2_error_pitch=nan_if_failed(l2e[1]),
        l2_effort_roll=nan_if_failed(l2u[0]),
        l2_effort_pitch=nan_if_failed(l2u[1]),
        rms_position_error=nan_if_failed(jnp.sqrt(m.pos2 / span)),
        max_error_roll=nan_if_failed(m.max_err[0] * RAD2DEG),
        max_error_pitch=nan_if_failed(m.max_err[1] * RAD2DEG),
        max_position_error=nan_if_failed(m.max_pos),
        max_attitude=nan_if_failed(max_att_deg),
        failure_margin=nan_if_failed(margin),
        chattering_roll=nan_if_failed(chat[0]),
        chattering_pitch=nan_if_failed(chat[1]),
        saturation_roll=nan_if_failed(m.sat[0] / n),
        saturation_pitch=nan_if_failed(m.sat[1] / n),
        rate_limit_roll=nan_if_failed(m.rate_lim[0] / n),
        rate_limit_pitch=nan_if_failed(m.rate_lim[1] / n),
        estimation_error_roll=nan_if_failed(l2x[0]),
        estimation_error_pitch=nan_if_failed(l2x[1]),
        control_error_roll=nan_if_failed(l2c[0]),
        control_error_pitch=nan_if_failed(l2c[1]),
        dynamic_effort_roll=nan_if_failed(dyn[0]),
        dynamic_effort_pitch=nan_if_failed(dyn[1]),
        failed=m.failed,
        failure_time=m.failure_time,
    )
