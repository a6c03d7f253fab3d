"""Estimator stages: what the attitude laws see.

Complementary filter (per axis; e.g. Mahony, Hamel and Pflimlin, IEEE TAC 53(5) 2008, in its
linear one-axis form; Colton, "The balance filter", MIT 2007):
  angle(k+1) = a (angle(k) + dt gyro(k)) + (1 - a) angle_acc(k),   a = tau / (tau + dt),
with the accelerometer's tilt angle_acc = (atan2(f_y, f_z), atan2(-f_x, sqrt(f_y^2 + f_z^2))).
Its transfer functions are, in z, a dt z / (z - a) from the gyro and (1 - a) z / (z - a) from
the accelerometer angle (`complementary_transfer`); for dt << tau they approach tau / (tau s + 1)
from the gyro rate (i.e. s tau / (tau s + 1) from the angle it integrates) and 1 / (tau s + 1)
from the accelerometer: the gyro above 1 / (2 pi tau) Hz, the accelerometer below.
The body rates p, q stand in for the Euler rates (small-angle form; the yaw rate is small here,
docs/closed_loop.md). The rates the laws see are the gyro's, bias included: the Levant
differentiators then differentiate noisy signals, as on the vehicle.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

from coaxjax import fastmath
from coaxjax.controllers.base import AxisMeasurement
from coaxjax.loop import Bus, Stage


def accel_tilt(f: jnp.ndarray) -> jnp.ndarray:
    """(roll, pitch) (2, *lanes) [rad] of the gravity direction in a specific force f (3, *lanes),
    exact when the vehicle does not accelerate: f = R^T g e_z = g (-s_theta, s_phi c_theta,
    c_phi c_theta). atan2(f_y, f_z) and atan2(-f_x, |(f_y, f_z)|) written as atan of the ratio
    (fastmath.atan vectorises; atan2 is a scalar libm call on XLA's CPU backend): the same for
    f_z > 0, i.e. |roll| < 90 deg, which the failure test enforces (max_attitude_deg < 90)."""
    roll = fastmath.atan(f[1] / f[2])
    pitch = fastmath.atan(-f[0] / jnp.sqrt(f[1] ** 2 + f[2] ** 2))
    return jnp.stack([roll, pitch])


def complementary_update(angle, gyro, tilt, a, dt: float):
    """One step of the complementary filter (module docstring); leaves (2, *lanes)."""
    return a * (angle + dt * gyro) + (1.0 - a) * tilt


def complementary_transfer(a: float, dt: float):
    """(num, den) in z of angle(k) from gyro(k) and from the accelerometer angle(k) (the filter
    output is the updated angle, so both have the delay-free form b z / (z - a)):
    gyro: a dt z / (z - a), accelerometer: (1 - a) z / (z - a)."""
    return ([a * dt, 0.0], [1.0, -a]), ([1.0 - a, 0.0], [1.0, -a])


class ComplementaryState(NamedTuple):
    angle: jnp.ndarray  # (2,) estimated roll, pitch [rad]
    a: jnp.ndarray  # () blending coefficient tau / (tau + dt)


def make_complementary_filter(time_constant: float, dt: float, draw=None) -> Stage:
    """Complementary-filter stage with crossover time constant `time_constant` [s], starting at
    level (the vehicle starts level). Reads gyro (2, N), accel (3, N); writes meas."""

    def init(gains, key, intensity):
        tau = time_constant if draw is None else draw(key, "time_constant", time_constant)
        return ComplementaryState(jnp.zeros(2), jnp.asarray(tau / (tau + dt)))

    def step(bus: Bus, s: ComplementaryState):
        angle = complementary_update(s.angle, bus["gyro"], accel_tilt(bus["accel"]), s.a, dt)
        angle = fastmath.materialize(angle)
        meas = AxisMeasurement(angle=angle, rate=bus["gyro"])
        return bus | {"meas": meas}, s._replace(angle=angle)

    return Stage(init, step)


def butterworth2(cutoff_hz: float, dt: float) -> tuple[tuple[float, float, float], tuple]:
    """(b, a) of the second-order Butterworth low-pass at `cutoff_hz` [Hz] for samples `dt`
    [s] apart: the bilinear transform with the cutoff pre-warped, K = tan(pi f_c dt),
    b = K^2 (1, 2, 1) / n, a = (1, 2 (K^2 - 1) / n, (1 - sqrt(2) K + K^2) / n),
    n = 1 + sqrt(2) K + K^2 (scipy.signal.butter(2, f_c, fs=1/dt) gives the same)."""
    k = math.tan(math.pi * cutoff_hz * dt)
    n = 1.0 + math.sqrt(2.0) * k + k * k
    b0 = k * k / n
    a1 = 2.0 * (k * k - 1.0) / n
    a2 = (1.0 - math.sqrt(2.0) * k + k * k) / n
    return (b0, 2.0 * b0, b0), (1.0, a1, a2)


class LowpassState(NamedTuple):
    z: jnp.ndarray  # (2, 2) transposed direct form II states of the two rate axes


def make_gyro_lowpass(cutoff_hz: float, dt: float) -> Stage:
    """The rate low-pass before the laws (and their Levant differentiators): the rates of
    `meas` through `butterworth2(cutoff_hz, dt)` per axis, as an autopilot filters its gyro
    before the rate loop (PX4's IMU_GYRO_CUTOFF, ArduPilot's INS_GYRO_FILTER); the angle
    estimate is left as the estimator made it (it integrates the unfiltered gyro). Starts
    at rest (zero rate). Reads meas; writes meas with its rate filtered."""
    (b0, b1, b2), (_, a1, a2) = butterworth2(cutoff_hz, dt)

    def init(gains, key, intensity):
        return LowpassState(jnp.zeros((2, 2)))

    def step(bus: Bus, s: LowpassState):
        x = bus["meas"].rate
        y = b0 * x + s.z[0]  # transposed direct form II (scipy.signal.lfilter's structure)
        z0 = b1 * x - a1 * y + s.z[1]
        z1 = b2 * x - a2 * y
        y = fastmath.materialize(y)
        meas = bus["meas"]._replace(rate=y)
        return bus | {"meas": meas}, LowpassState(jnp.stack([z0, z1]))

    return Stage(init, step)


class MahonyState(NamedTuple):
    q: jnp.ndarray  # (4,) attitude quaternion (w, x, y, z), body to inertial (z up)
    bias: jnp.ndarray  # (3,) gyro bias correction [rad/s], added to the gyro (PX4's sign)


def quaternion_euler(q) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """(roll, pitch, yaw) [rad] of a unit quaternion (w, x, y, z) (leaves (*lanes)), ZYX as
    the plant's Euler angles (dynamics.py). atan2(y, x) with x > 0 written as atan(y / x)
    (fastmath.atan vectorises): exact for |roll| < 90 deg, which the failure test enforces;
    pitch = asin(s) as atan(s / sqrt(1 - s^2))."""
    w, x, y, z = q
    roll = fastmath.atan(2.0 * (w * x + y * z) / (1.0 - 2.0 * (x * x + y * y)))
    s = jnp.clip(2.0 * (w * y - z * x), -1.0, 1.0)
    pitch = fastmath.atan(s / jnp.sqrt(jnp.maximum(1.0 - s * s, 1e-12)))
    yaw = jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rotate_to_body(q, v) -> jnp.ndarray:
    """R(q)^T v (3, *lanes): an inertial vector in body axes (R(q) body to inertial)."""
    w, x, y, z = q
    r = (
        (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)),
        (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)),
        (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)),
    )  # rows of R^T
    return jnp.stack([r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2] for i in range(3)])


def mahony_update(s: MahonyState, gyro, accel, acc_lin, yaw_meas, gains, dt: float):
    """One step of the nonlinear complementary filter on SO(3) with the gyro-bias integral
    (Mahony, Hamel and Pflimlin, IEEE TAC 53(5) 2008, the explicit complementary filter), in
    PX4's attitude_estimator_q form: with k = R^T e_z (up in body axes) and the accelerometer's
    direction once the known linear acceleration is removed, m = (f - R^T a) / |f - R^T a|,
      corr = w_acc (m x k) + w_hdg wrap(psi_meas - psi) k           (gravity, heading)
      bias += w_bias corr dt, clipped to +-bias_max;  rates = gyro + bias
      q += 1/2 q (x) (0, corr + rates) dt, normalised.
    gyro (3, *lanes) [rad/s], accel (3, *lanes) specific force [m/s^2], acc_lin (3, *lanes)
    inertial linear acceleration [m/s^2], yaw_meas (*lanes) [rad]; gains (w_acc, w_hdg,
    w_bias, bias_max). Returns (state, rates)."""
    w_acc, w_hdg, w_bias, bias_max = gains
    q = s.q
    w, x, y, z = q
    k = jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])  # R^T e_z
    m = accel - rotate_to_body(q, acc_lin)
    m = m / jnp.sqrt(jnp.sum(m * m, axis=0))
    corr = w_acc * jnp.stack([m[1] * k[2] - m[2] * k[1], m[2] * k[0] - m[0] * k[2],
                              m[0] * k[1] - m[1] * k[0]])  # fmt: skip
    yaw = quaternion_euler(q)[2]
    err = jnp.remainder(yaw_meas - yaw + math.pi, 2.0 * math.pi) - math.pi
    corr = corr + w_hdg * err * k
    bias = jnp.clip(s.bias + w_bias * corr * dt, -bias_max, bias_max)
    rates = gyro + bias
    o = corr + rates
    dq = 0.5 * jnp.stack([
        -x * o[0] - y * o[1] - z * o[2],
        w * o[0] + y * o[2] - z * o[1],
        w * o[1] - x * o[2] + z * o[0],
        w * o[2] + x * o[1] - y * o[0],
    ])  # fmt: skip
    q = q + dt * dq
    q = q / jnp.sqrt(jnp.sum(q * q, axis=0))
    return MahonyState(q, bias), rates


def make_mahony(w_acc: float, w_heading: float, w_bias: float, bias_max: float, dt: float):
    """Mahony's filter stage (`mahony_update`), starting level with zero bias (the burn-in is
    its start-up: the bias integral runs from the burn-in's first step). Reads gyro (2, N),
    gyro_r (N,), accel (3, N), acc_meas (3, N), yaw_meas (N,); writes meas: the estimate's
    roll and pitch and the bias-corrected body rates p, q (what PX4 feeds its rate loops)."""
    gains = (w_acc, w_heading, w_bias, bias_max)

    def init(gains_, key, intensity):
        return MahonyState(jnp.array([1.0, 0.0, 0.0, 0.0]), jnp.zeros(3))

    def step(bus: Bus, s: MahonyState):
        gyro = jnp.concatenate([bus["gyro"], bus["gyro_r"][None]])
        s, rates = mahony_update(s, gyro, bus["accel"], bus["acc_meas"], bus["yaw_meas"],
                                 gains, dt)  # fmt: skip
        roll, pitch, _ = quaternion_euler(s.q)
        angle = fastmath.materialize(jnp.stack([roll, pitch]))
        return bus | {"meas": AxisMeasurement(angle=angle, rate=rates[0:2])}, s

    return Stage(init, step)
