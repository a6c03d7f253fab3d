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
