"""Sensor stage: a strapdown IMU (roll/pitch gyro axes and a 3-axis accelerometer) sampled at
the control rate.

Noise model (Kalibr "IMU noise model", the one rotors_simulator's gazebo_imu_plugin implements):
each axis reads the truth plus a bias plus white noise,
  gyro   = omega + b_g + sigma_g / sqrt(dt) n,     b_g(k+1) = b_g(k) + sigma_bg sqrt(dt) n'
  accel  = f_b   + b_a + sigma_a / sqrt(dt) n'',   b_a(k+1) = b_a(k) + sigma_ba sqrt(dt) n'''
with sigma_g [rad/s/sqrt(Hz)] and sigma_a [m/s^2/sqrt(Hz)] the noise densities, sigma_bg
[rad/s^2/sqrt(Hz)] and sigma_ba [m/s^3/sqrt(Hz)] the bias random walks, the biases starting at a
turn-on value drawn N(0, sigma_on) per realisation, and n, n', ... independent standard normals.
The sampled white noise then has the two-sided PSD sigma^2 (one-sided 2 sigma^2 ... see
docs/closed_loop.md for the convention) and the bias an Allan deviation rising as tau^(1/2).
The accelerometer measures the specific force in body axes, f_b = R^T (a + g e_z), with the
inertial acceleration a taken as the mean over the last control period, (v_k - v_(k-1)) / dt.

Every draw comes from its own stream of the realisation key, fold_in(key, SENSOR_STREAM): the
gusts are unchanged by switching the sensors on and every controller sees the same sensor noise.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from coaxjax.gusts.noise import normal_at
from coaxjax.loop import Bus, Stage

SENSOR_STREAM = 0x5E4501  # fold_in tag of the sensor noise stream (never a realisation index)


class ImuParams(NamedTuple):
    """IMU noise settings (Kalibr / rotors_simulator names and units)."""

    gyro_noise_density: float  # rad/s/sqrt(Hz)
    gyro_random_walk: float  # rad/s^2/sqrt(Hz)
    gyro_turn_on_bias: float  # rad/s (1 sigma)
    accel_noise_density: float  # m/s^2/sqrt(Hz)
    accel_random_walk: float  # m/s^3/sqrt(Hz)
    accel_turn_on_bias: float  # m/s^2 (1 sigma)


class ImuState(NamedTuple):
    key: jax.Array  # () noise key of the realisation's sensor stream
    gyro_bias: jnp.ndarray  # (2,) rad/s (roll, pitch axes)
    accel_bias: jnp.ndarray  # (3,) m/s^2
    velocity: jnp.ndarray  # (3,) inertial velocity of the previous sample [m/s]


def specific_force(trig, accel, g: float) -> jnp.ndarray:
    """f_b = R^T (a + g e_z) (3, *lanes) [m/s^2]: what an ideal accelerometer reads; trig is
    dynamics.angle_trig of the attitude, accel the inertial acceleration (3, *lanes), z up."""
    (sf, st, sp), (cf, ct, cp) = trig.sin, trig.cos
    w = (accel[0], accel[1], accel[2] + g)
    # rows of R^T = columns of R (ZYX Euler angles, the matrix of dynamics.state_derivative)
    fx = ct * cp * w[0] + ct * sp * w[1] - st * w[2]
    fy = (sf * st * cp - cf * sp) * w[0] + (sf * st * sp + cf * cp) * w[1] + sf * ct * w[2]
    fz = (cf * st * cp + sf * sp) * w[0] + (cf * st * sp - sf * cp) * w[1] + cf * ct * w[2]
    return jnp.stack([fx, fy, fz])


def make_imu(params: ImuParams, dt: float, g: float, velocity0, draw=None) -> Stage:
    """IMU stage. velocity0: (3,) initial inertial velocity [m/s] (the first sample sees no
    acceleration). draw(key, name, value) -> per-realisation setting, or None.

    Reads k, x (12, N), trig; writes gyro (2, N) [rad/s] and accel (3, N) [m/s^2].
    """
    names = ImuParams._fields
    root_dt = math.sqrt(dt)

    def init(gains, key, intensity):
        skey = jax.random.fold_in(key, SENSOR_STREAM)
        k_on, k_noise = jax.random.split(skey)
        p = (
            params
            if draw is None
            else ImuParams(*(draw(key, n, getattr(params, n)) for n in names))
        )
        z = jax.random.normal(k_on, (5,))
        bias_g = p.gyro_turn_on_bias * z[0:2]
        bias_a = p.accel_turn_on_bias * z[2:5]
        v0 = jnp.asarray(velocity0, z.dtype)
        return ImuState(k_noise, bias_g, bias_a, v0), _scales(p)

    def _scales(p):
        # per-sample standard deviations: white noise sigma / sqrt(dt), bias step sigma sqrt(dt)
        return jnp.stack([
            p.gyro_noise_density / root_dt, p.gyro_random_walk * root_dt,
            p.accel_noise_density / root_dt, p.accel_random_walk * root_dt,
        ])  # fmt: skip

    def step(bus: Bus, state):
        s, sc = state
        x = bus["x"]
        n = normal_at(s.key, bus["k"], 10, x.dtype)  # (10, N): this step's draws
        gyro = x[9:11] + s.gyro_bias + sc[0] * n[0:2]
        vel = x[3:6]
        f = specific_force(bus["trig"], (vel - s.velocity) / dt, g)
        accel = f + s.accel_bias + sc[2] * n[2:5]
        new = ImuState(s.key, s.gyro_bias + sc[1] * n[5:7], s.accel_bias + sc[3] * n[7:10], vel)
        return bus | {"gyro": gyro, "accel": accel}, (new, sc)

    return Stage(init, step)
