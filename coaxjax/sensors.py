"""Sensor stage: a strapdown IMU (roll/pitch gyro axes and a 3-axis accelerometer) sampled at
the control rate.

Noise model (Kalibr "IMU noise model", the one rotors_simulator's gazebo_imu_plugin implements):
each axis reads the truth plus a bias plus white noise,
  gyro   = omega + b_g + sigma_g / sqrt(dt) n,     b_g(j+1) = b_g(j) + sigma_bg sqrt(T) n'
  accel  = f_b   + b_a + sigma_a / sqrt(T) n''_j,  b_a(j+1) = b_a(j) + sigma_ba sqrt(T) n'''
(the biases step once per period T, the gust period: `make_imu`; the gyro's white noise is
drawn at every control step, the accelerometer's once per period T and held over it)
with sigma_g [rad/s/sqrt(Hz)] and sigma_a [m/s^2/sqrt(Hz)] the noise densities, sigma_bg
[rad/s^2/sqrt(Hz)] and sigma_ba [m/s^3/sqrt(Hz)] the bias random walks, the biases starting at a
turn-on value drawn N(0, sigma_on) per realisation (after a calibration, N(0, its residual): the
gyro's at-rest average, `calibration_residual`; the accelerometer's, `accel_calibration_
residual`), and n, n', ... independent standard normals. `IMU_PRESETS` holds the settings of
named parts, with their datasheet sources.
The sampled white noise has the two-sided PSD sigma^2 (variance sigma^2 / dt over the band
+-1 / (2 dt); a one-sided estimate such as scipy.signal.welch's reads 2 sigma^2), and the bias
an Allan deviation rising as sigma_b (tau / 3)^(1/2) (IEEE Std 952, rate random walk).
The accelerometer's held noise (variance sigma_a^2 / T, held for T) has the PSD
sigma_a^2 sinc^2(f T): the configured density within 1 % below 0.055 / T (5.5 Hz for the
10 ms gust period), falling to 0 at 1 / T. The complementary filter passes the accelerometer
below 1 / (2 pi tau) = 0.32 Hz (tau = 0.5 s), where the two agree; the EKF and Mahony's filter
read it once per 10 ms position fix (a 100 Hz sample of the period's mean); drawing it per
period rather than per step saves three of the five normals per step, which were the largest
cost of the realistic loop (docs/closed_loop.md, docs/performance.md).
The accelerometer measures the specific force in body axes, f_b = R^T (a + g e_z), with the
inertial acceleration a taken as the mean over the last control period, (v_k - v_(k-1)) / dt.

Every draw comes from its own stream of the realisation key, fold_in(key, SENSOR_STREAM): the
gusts are unchanged by switching the sensors on and every controller sees the same sensor noise.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from coaxjax import fastmath
from coaxjax.estimators import butterworth2
from coaxjax.gusts.noise import box_muller_at, box_muller_at_words, key_words
from coaxjax.loop import Bus, Stage, frame_steps

SENSOR_STREAM = 0x5E4501  # fold_in tag of the sensor noise stream (never a realisation index)
CALIBRATION_STREAM = 0xCA1  # fold_in tag (of the sensor key) of the calibration residual
ACCEL_CALIBRATION_STREAM = 0xCA2  # fold_in tag (of the sensor key) of the accelerometer's residual


class ImuParams(NamedTuple):
    """IMU noise settings (Kalibr / rotors_simulator names and units)."""

    gyro_noise_density: float  # rad/s/sqrt(Hz)
    gyro_random_walk: float  # rad/s^2/sqrt(Hz)
    gyro_turn_on_bias: float  # rad/s (1 sigma)
    accel_noise_density: float  # m/s^2/sqrt(Hz)
    accel_random_walk: float  # m/s^3/sqrt(Hz)
    accel_turn_on_bias: float  # m/s^2 (1 sigma)
    gyro_calibration_time: float = 0.0  # s at rest averaged before the run (0: none)
    accel_calibration_residual: float = 0.0  # m/s^2 (1 sigma) left by a calibration (0: none)


DEG = math.pi / 180.0
G0 = 9.80665  # m/s^2 per g (the datasheets' mg and ug)

# rotors_simulator gazebo_imu_plugin.h "Default values for use with ADIS16448 IMU" (also PX4
# SITL's): twice the EuRoC VI-Sensor densities, 0.5 deg/s and 20 mg turn-on
ROTORS_SIMULATOR = {
    "gyro_noise_density": 3.3937e-4,  # 2 x 35 deg/h/sqrt(Hz)
    "gyro_random_walk": 3.8785e-5,  # 2 x 4 deg/h/sqrt(s)
    "gyro_turn_on_bias": 0.0087,  # 0.5 deg/s
    "accel_noise_density": 4.0e-3,  # 2 x 2.0e-3
    "accel_random_walk": 6.0e-3,  # 2 x 3.0e-3
    "accel_turn_on_bias": 0.196,  # 20 mg x 9.8
}
# the bias walks of the InvenSense parts (which publish none): PX4 SITL's
SITL_WALKS = {k: ROTORS_SIMULATOR[k] for k in ("gyro_random_walk", "accel_random_walk")}
# The six noise settings of ImuParams per IMU (`[sensors] imu`, docs/closed_loop.md, "IMU
# presets"): white-noise densities from the datasheets; the turn-on biases are the datasheets'
# typical initial tolerances, read as 1 sigma; the bias random walks, which InvenSense does
# not publish, are PX4 SITL's (rotors_simulator's gazebo_imu_plugin defaults).
IMU_PRESETS: dict[str, dict[str, float]] = {
    "rotors_simulator": ROTORS_SIMULATOR,
    # Analog Devices ADIS16448 datasheet: rate noise density 0.0135 deg/s/sqrt(Hz), accel
    # noise density 0.23 mg/sqrt(Hz); bias walks: the EuRoC VI-Sensor's Kalibr calibration of
    # its ADIS16448 (1.9393e-5 rad/s^2/sqrt(Hz), 3.0e-3 m/s^3/sqrt(Hz)); turn-on biases:
    # rotors_simulator's (the datasheet's initial-bias rows not at hand)
    "adis16448": {
        "gyro_noise_density": 0.0135 * DEG,
        "gyro_random_walk": 1.9393e-5,
        "gyro_turn_on_bias": ROTORS_SIMULATOR["gyro_turn_on_bias"],
        "accel_noise_density": 0.23e-3 * G0,
        "accel_random_walk": 3.0e-3,
        "accel_turn_on_bias": ROTORS_SIMULATOR["accel_turn_on_bias"],
    },
    # InvenSense MPU-6000 (PS-MPU-6000A-00 Rev 3.4, 6.1-6.2; Pixhawk 1): rate noise spectral
    # density 0.005 deg/s/sqrt(Hz), initial ZRO tolerance +-20 deg/s; accel power spectral
    # density 400 ug/sqrt(Hz), zero-g initial calibration tolerance +-50 mg (X, Y)
    "mpu6000": {
        "gyro_noise_density": 0.005 * DEG,
        "gyro_turn_on_bias": 20.0 * DEG,
        "accel_noise_density": 400e-6 * G0,
        "accel_turn_on_bias": 50e-3 * G0,
        **SITL_WALKS,
    },
    # TDK InvenSense ICM-20602 (ModalAI Flight Core, Cube Orange): gyro noise 4 mdps/sqrt(Hz),
    # accel noise 100 ug/sqrt(Hz) (DS-000176 Rev 1.0); initial ZRO tolerance +-1 deg/s and
    # zero-g initial tolerance +-25 mg (X, Y) as third parties tabulate the datasheet
    "icm20602": {
        "gyro_noise_density": 0.004 * DEG,
        "gyro_turn_on_bias": 1.0 * DEG,
        "accel_noise_density": 100e-6 * G0,
        "accel_turn_on_bias": 25e-3 * G0,
        **SITL_WALKS,
    },
}


class ImuState(NamedTuple):
    key_white: Any  # (2,) uint32 words of the white-noise key (float32) or the typed key
    key_walk: Any  # (2,) uint32 words of the bias random-walk key (float32) or the typed key
    walk_step: jnp.ndarray  # () int32, bias random-walk steps so far
    bias: jnp.ndarray  # (5,) gyro roll/pitch axes [rad/s], accelerometer x, y, z [m/s^2]
    velocity: jnp.ndarray  # (3,) inertial velocity of the previous sample [m/s]
    scales: jnp.ndarray  # (4,) per-sample sigmas: gyro white, gyro walk, accel white, walk
    accel_offset: jnp.ndarray  # (3,) accelerometer bias + this period's held white noise


def calibration_residual(p: ImuParams):
    """1-sigma gyro bias [rad/s] left by averaging the gyro at rest for T = p.gyro_calibration
    _time s before the run: the mean of white noise of density sigma_g has variance sigma_g^2 /
    T, and a bias random walk of density sigma_bg ends away from its own average over [0, T]
    by variance sigma_bg^2 T / 3 (the integral of (t / T)^2 sigma_bg^2 over the walk):
    sqrt(sigma_g^2 / T + sigma_bg^2 T / 3)."""
    T = p.gyro_calibration_time
    return (p.gyro_noise_density**2 / T + p.gyro_random_walk**2 * T / 3.0) ** 0.5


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


def _fast(dtype) -> bool:
    """float32 with default threefry keys: the white noise comes from the key's words,
    stored as contiguous (2, N) rows (`key_words`)."""
    default = jax.random.key_impl(jax.random.key(0))
    return dtype == jnp.float32 and str(default) == "threefry2x32"


def make_imu(
    params: ImuParams, dt: float, g: float, velocity0, block_dt: float, draw=None
) -> Stage:
    """IMU stage. velocity0: (3,) initial inertial velocity [m/s] (the first sample sees no
    acceleration); block_dt: the period of the loop's `block` hook (the gust period) [s].
    draw(key, name, value) -> per-realisation setting, or None.

    Reads k, x (12, N), trig; writes gyro (2, N) [rad/s] and accel (3, N) [m/s^2].
    The gyro's white noise is drawn at every control step (two normals); the accelerometer's
    once per block_dt, held, with the variance sigma^2 / block_dt that keeps its density
    (module docstring); the bias random walks advance once per block_dt with increments
    sigma sqrt(block_dt) (the walk sampled at that period and held: the same Allan deviation
    for averaging times above block_dt, tests/test_realism.py). The block hook draws the
    eight normals of a period: rows 0-4 the bias steps, rows 5-7 the accelerometer's noise.
    Call `block` before the first step (the loop does): until then the accelerometer reads
    its bias without white noise.
    """
    names = ImuParams._fields
    white = 1.0 / math.sqrt(dt)
    walk = math.sqrt(block_dt)
    held = 1.0 / math.sqrt(block_dt)  # the accelerometer's white noise, held over block_dt

    def init(gains, key, intensity):
        skey = jax.random.fold_in(key, SENSOR_STREAM)
        k_on, k_white, k_walk = jax.random.split(skey, 3)
        p = (
            params
            if draw is None
            else ImuParams(*(draw(key, n, getattr(params, n)) for n in names))
        )
        z = jax.random.normal(k_on, (5,))
        v0 = jnp.asarray(velocity0, z.dtype)
        # per-sample standard deviations: gyro white noise sigma / sqrt(dt), accelerometer
        # white noise sigma / sqrt(T) (held over T), bias steps sigma sqrt(T)
        scales = jnp.stack([
            p.gyro_noise_density * white, p.gyro_random_walk * walk,
            p.accel_noise_density * held, p.accel_random_walk * walk,
        ])  # fmt: skip
        gyro_bias = p.gyro_turn_on_bias * z[0:2]
        if params.gyro_calibration_time > 0.0:  # the at-rest average removed: its error stays
            gyro_bias = calibration_residual(p) * jax.random.normal(
                jax.random.fold_in(skey, CALIBRATION_STREAM), (2,), z.dtype)  # fmt: skip
        accel_bias = p.accel_turn_on_bias * z[2:5]
        if params.accel_calibration_residual > 0.0:  # the offset a calibration left, not the
            # turn-on tolerance (a fresh draw: the gyro's and the walks' stay as they were)
            accel_bias = p.accel_calibration_residual * jax.random.normal(
                jax.random.fold_in(skey, ACCEL_CALIBRATION_STREAM), (3,), z.dtype)  # fmt: skip
        bias = jnp.concatenate([gyro_bias, accel_bias])
        state = ImuState(k_white, k_walk, jnp.zeros((), jnp.int32), bias, v0, scales, bias[2:5])
        if not _fast(z.dtype):
            return state
        return state._replace(key_white=key_words(k_white), key_walk=key_words(k_walk))

    def step(bus: Bus, s: ImuState):
        x, k = bus["x"], bus["k"]
        # this step's gyro white noise (2, N): the Box-Muller pair of the counter (key, k)
        if _fast(x.dtype):
            n = box_muller_at_words(s.key_white[0], s.key_white[1], k, 2)
        else:
            n = box_muller_at(s.key_white, k, 2, x.dtype)
        gyro = x[9:11] + s.bias[0:2] + s.scales[0] * n
        vel = x[3:6]
        f = specific_force(bus["trig"], (vel - s.velocity) / dt, g)
        accel = fastmath.materialize(f + s.accel_offset)
        return bus | {"gyro": gyro, "accel": accel}, s._replace(velocity=vel)

    def block(s: ImuState) -> ImuState:
        # one step of both bias random walks (rows 0-4) and the accelerometer's white noise of
        # the period (rows 5-7), from the same generator on the key's words (contiguous rows)
        if _fast(s.bias.dtype):
            m = box_muller_at_words(s.key_walk[0], s.key_walk[1], s.walk_step, 8)
        else:
            m = box_muller_at(s.key_walk, s.walk_step, 8, s.bias.dtype)
        bias = s.bias + jnp.concatenate([s.scales[1] * m[0:2], s.scales[3] * m[2:5]])
        offset = bias[2:5] + s.scales[2] * m[5:8]
        return s._replace(bias=bias, walk_step=s.walk_step + 1, accel_offset=offset)

    return Stage(init, step, block)


YAW_GYRO_STREAM = 0x7A3  # fold_in tag (of the sensor key) of the yaw-rate gyro axis
POSITION_STREAM = 0x9051  # fold_in tag (of the realisation key) of the position system


class YawGyroState(NamedTuple):
    key_white: Any  # () typed key of the white noise
    key_walk: Any  # () typed key of the bias random walk
    walk_step: jnp.ndarray  # () int32
    bias: jnp.ndarray  # () rad/s
    scales: jnp.ndarray  # (2,) per-sample sigmas: white noise, walk step


def make_yaw_gyro(params: ImuParams, dt: float, block_dt: float, draw=None) -> Stage:
    """The IMU's third gyro axis (yaw rate r), for the estimators that integrate the full
    attitude (`estimators.make_mahony`, `estimators.make_ekf`): the same noise model and
    settings as the roll and pitch axes (`make_imu`), drawn from a stream of its own,
    fold_in(sensor key, YAW_GYRO_STREAM), so that adding it changes no other draw. Reads k, x;
    writes gyro_r (N,) [rad/s]. An at-rest calibration (`gyro_calibration_time`) leaves the
    same residual."""
    white = 1.0 / math.sqrt(dt)
    walk = math.sqrt(block_dt)

    def init(gains, key, intensity):
        ykey = jax.random.fold_in(jax.random.fold_in(key, SENSOR_STREAM), YAW_GYRO_STREAM)
        k_on, k_white, k_walk = jax.random.split(ykey, 3)
        p = params if draw is None else params._replace(**{
            n: draw(key, n, getattr(params, n))
            for n in ("gyro_noise_density", "gyro_random_walk", "gyro_turn_on_bias")
        })  # fmt: skip
        z = jax.random.normal(k_on, ())
        sigma_on = calibration_residual(p) if params.gyro_calibration_time > 0.0 else (
            p.gyro_turn_on_bias)  # fmt: skip
        scales = jnp.stack([p.gyro_noise_density * white, p.gyro_random_walk * walk])
        return YawGyroState(k_white, k_walk, jnp.zeros((), jnp.int32), sigma_on * z, scales)

    def step(bus: Bus, s: YawGyroState):
        n = box_muller_at(s.key_white, bus["k"], 1, bus["x"].dtype)[0]
        return bus | {"gyro_r": bus["x"][11] + s.bias + s.scales[0] * n}, s

    def block(s: YawGyroState) -> YawGyroState:
        m = box_muller_at(s.key_walk, s.walk_step, 1, s.bias.dtype)[0]
        return s._replace(bias=s.bias + s.scales[1] * m, walk_step=s.walk_step + 1)

    return Stage(init, step, block)


class PositionParams(NamedTuple):
    """A motion-capture-class position system (docs/closed_loop.md, "The realistic loop")."""

    rate: float  # Hz of position fixes
    noise: float  # m, 1 sigma per axis per fix
    yaw_noise: float  # rad, 1 sigma of the heading per fix
    latency: int  # fixes between a fix and its arrival (0: at once)
    accel_cutoff: float  # Hz, low-pass of the differenced velocity (the linear acceleration)


class PositionState(NamedTuple):
    key: Any  # () typed key of the fix noise
    last: jnp.ndarray  # (6,) the last fix's position [m] and velocity [m/s]
    lowpass: jnp.ndarray  # (2, 3) transposed direct form II states of the acceleration filter
    fifo: jnp.ndarray  # (latency + 1, 10) fixes in flight: position, velocity, yaw, accel


def make_position_sensor(p: PositionParams, dt: float, position0, velocity0) -> Stage:
    """Position, velocity, heading and linear acceleration as a motion-capture system gives
    them to the autopilot: a fix every m = `frame_steps(rate)` control periods (k = 0, m, ...)
    of the true position plus white noise (sigma `noise` per axis) and the true yaw plus white
    noise (`yaw_noise`); the velocity is the difference of successive fixes over the fix period
    T (what a motion-capture stream or a position estimator without a model gives), the linear
    acceleration the difference of successive velocities through a second-order Butterworth
    low-pass at `accel_cutoff` run at the fix rate (the differenced noise rises as f^4:
    without the filter it would swamp the accelerometer's tilt); each fix arrives `latency`
    fixes later and is held until the next one (zero-order hold). position0, velocity0: (3,)
    the start [m, m/s], the filter's history (the vehicle starts on its path at that speed).
    Noise from its own stream, fold_in(key, POSITION_STREAM), counter k.

    Reads k, x; writes pos_meas (3, N) [m], vel_meas (3, N) [m/s], yaw_meas (N,) [rad],
    acc_meas (3, N) [m/s^2, inertial]."""
    m = frame_steps(p.rate, dt)
    period = m * dt
    (b0, b1, b2), (_, a1, a2) = butterworth2(p.accel_cutoff, period)
    p0, v0 = jnp.asarray(position0), jnp.asarray(velocity0)

    def init(gains, key, intensity):
        start = jnp.concatenate([p0, v0, jnp.zeros(4)]).astype(jnp.zeros(()).dtype)
        return PositionState(
            jax.random.fold_in(key, POSITION_STREAM),
            start[0:6],
            jnp.zeros((2, 3), start.dtype),
            jnp.broadcast_to(start, (p.latency + 1, 10)),
        )

    def take_fix(s: PositionState, x, k) -> PositionState:
        n = box_muller_at(s.key, k, 4, x.dtype)  # (4, N): position x, y, z, heading
        pos = x[0:3] + p.noise * n[0:3]
        vel = (pos - s.last[0:3]) / period
        acc_raw = (vel - s.last[3:6]) / period
        acc = b0 * acc_raw + s.lowpass[0]  # transposed direct form II, as the gyro low-pass
        z0 = b1 * acc_raw - a1 * acc + s.lowpass[1]
        z1 = b2 * acc_raw - a2 * acc
        fix = jnp.concatenate([pos, vel, (x[8] + p.yaw_noise * n[3])[None], acc])
        return PositionState(s.key, jnp.concatenate([pos, vel]), jnp.stack([z0, z1]),
                             jnp.concatenate([s.fifo[1:], fix[None]]))  # fmt: skip

    def step(bus: Bus, s: PositionState):
        # a fix only at a frame start (k a multiple of m): the other periods hold the state
        frame = jnp.remainder(bus["k"], m) == 0
        s = jax.lax.cond(frame, take_fix, lambda s, x, k: s, s, bus["x"], bus["k"])
        out = s.fifo[0]  # the fix `latency` fixes old (the newest when latency = 0)
        meas = {"pos_meas": out[0:3], "vel_meas": out[3:6], "yaw_meas": out[6],
                "acc_meas": out[7:10]}  # fmt: skip
        return bus | meas, s

    return Stage(init, step)
