"""Streaming closed-loop metrics, accumulated inside the scan (no trajectory stored).

L2[e] = sqrt(1/(T - t0) int_t0^T |e|^2 dt)  (paper eq. 54), the same for the effort (eq. 55).
Integrals are sums over the control samples in [t0, T) times dt: exact for the effort, which is
held constant over each control period, and a left-rectangle rule for the error (O(dt)).

Clearance metrics (docs/closed_loop.md, "Metrics"): max_attitude = max over the window of
max(|phi|, |theta|) of the true attitude [deg], and the failure margin, how far the flight
stayed from the failure limits (dimensionless, 1 at rest on the path, 0 at a limit):

  failure_margin = min_t min(1 - max(|phi|, |theta|) / max_attitude_deg,
                             1 - |p_d - p| / max_position_error)
                 = min(1 - max_attitude / max_attitude_deg,
                       1 - max_position_error / max_position_error_limit)

(the min over t of a min of decreasing functions of two maxima is the same expression of the
maxima, so no accumulator is needed beyond max_attitude).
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
    "failed": "bool",
    "failure_time": "s",
}


# Units of the human-readable tables (summary.md, README, paper tables): efforts in mN m, every
# other metric in its UNITS. Machine-readable files (results.nc, CSV, JSON) keep UNITS (SI).
DISPLAY_UNITS = {"l2_effort_roll": (1e3, "mN m"), "l2_effort_pitch": (1e3, "mN m")}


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
    return MetricState(z2, z2, z, z2, z, z2, z2, z2, z2, jnp.array(False), nan, z)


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
) -> MetricState:
    """Add one control sample at time t (s): att_err (2, *lanes) rad, u (2, *lanes) N m (the
    torque applied to the plant), pos_err (3, *lanes) m (lanes: none for one realisation, or
    N); rate_limited (2, *lanes) bool: the servo was at its rate limit (None: no servo);
    attitude (2, *lanes) rad: the true (phi, theta) (None: max_attitude not accumulated)."""
    active = (t >= t0 - 0.5 * dt) & ~m.failed
    w = jnp.where(active, dt, 0.0)
    pe2 = squared_norm3(pos_err)
    first = t < t0 + 0.5 * dt  # no variation counted across the start of the window
    tv_inc = jnp.where(active & ~first, jnp.abs(u - m.prev_u), 0.0)
    newly = failed_now & ~m.failed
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
    )


def finalize_metrics(
    m: MetricState,
    duration: float,
    t0: float,
    dt: float,
    max_attitude_deg: float,
    max_position_error: float,
) -> Metrics:
    """Normalise the sums over the window T - t0 (eqs. 54-55); angles reported in degrees.
    The failure limits (the scenario's max_attitude_deg [deg], max_position_error [m]) scale
    the failure margin (module docstring). Every metric is NaN where the realisation failed
    (`failed`, `failure_time` kept)."""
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
    margin = jnp.minimum(1.0 - max_att_deg / max_attitude_deg, 1.0 - m.max_pos / max_position_error)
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
        failed=m.failed,
        failure_time=m.failure_time,
    )
