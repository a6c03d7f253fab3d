"""The realistic loop's settings: actuators, sensors, estimator and delay, with two presets.

`LoopSpec` is the static description (closed over by the rollout); `sensing_stages` and
`actuation_stages` turn it into the stages the closed loop chains (coaxjax.loop) between
guidance and controller and between controller and plant. The `ideal` preset has none of them
(the idealised loop: the controller sees the true state, its torque acts at once), so its
results are bit-identical to the loop before these stages existed. The `realistic` preset's
defaults and their sources (docs/closed_loop.md, "The realistic loop"):

  servo lag tau           0.028 s    identified servo time constant T_servo of a small UAV
                                     (bernhardpg/vtol-system-identification, static_coeffs.m)
  servo rate              600 deg/s  micro-servo rating 0.1 s / 60 deg (ratings 0.08-0.12 s)
  servo max deflection    15 deg     CoaX swashplate limit (mfaessle/coax-control parameter.m);
                                     full deflection is the vehicle's torque limit
  PWM frame rate          off (pwm_rate = 0: the servo takes every control period's command);
                          when set, the command held for a frame: 50 Hz, the standard analog
                          RC frame (20 ms; Arduino Servo's default), 200-333 Hz for digital
                          helicopter servos (Rotorflight's servo_pwm_rate guidance)
  servo dead band         off (0 us); when set, a pulse within w us of the held one is ignored;
                          pulse span 1000 us for the full travel (1000-2000 us pulses)
  rotor lag tau_up/down   0.1 s      published small-rotorcraft motor time constants 0.05-0.15 s
                                     (rotors_simulator's quadrotor motors: 0.0125 / 0.025 s;
                                     the CoaX rotors are larger and slower)
  IMU                     the TDK InvenSense ICM-20602 (REALISTIC_IMU; [sensors] imu sets the
                          six values of a part of sensors.IMU_PRESETS: rotors_simulator,
                          adis16448, mpu6000, icm20602): gyro noise 6.98e-5 rad/s/sqrt(Hz)
                          (4 mdps/sqrt(Hz), DS-000176), turn-on bias 1 deg/s; accelerometer
                          noise 100 ug/sqrt(Hz), turn-on bias 25 mg; bias walks: PX4 SITL's
                          (rotors_simulator's); the accelerometer's white noise drawn once per
                          gust period and held (density kept below 5 Hz: coaxjax.sensors).
                          LoopSpec's own defaults are rotors_simulator's model of the ADIS16448
  gyro calibration        5 s at rest before the run (PX4 calibrates the gyro at start): the
                          residual sqrt(sigma_g^2 / T + sigma_bg^2 T / 3)
                          (sensors.calibration_residual); 0: the turn-on bias stays
  accel calibration       residual 0.049 m/s^2 (5 mg: the zero-g drift of 0.5 mg/K over 10 K
                          since a six-position calibration); 0: the turn-on bias stays
  estimator               the error-state EKF of attitude and gyro bias (estimators.make_ekf),
                          fed the linear acceleration and heading of the position system
                          (motion capture: 100 Hz fixes, 0.5 mm, 0.1 deg, one fix of latency);
                          the navigation filter of position and velocity on the same fixes,
                          on which the outer loop flies (coaxjax.navigation). `complementary`
                          (tau = 0.5 s, a = 0.98 at 100 Hz, Colton, "The balance filter",
                          2007) and `mahony` are the alternatives; the outer loop's integral
                          is the scenario's ([outer_loop] ki = 0.5 in paper_realistic.toml)
  gyro low-pass           off (gyro_cutoff = 0); when set, a second-order Butterworth on the
                          rates the laws see (PX4's IMU_GYRO_CUTOFF: 30 Hz for multicopters,
                          PX4 commit 664667c "MC gyro cutoffs - Reduce IMU_GYRO_CUTOFF to
                          30Hz"; docs/closed_loop.md)
  delay                   2 control periods (2 ms): an IMU-read-to-PWM latency (our assumption)

Domain randomisation: `spreads` maps a setting name to a relative spread s; each realisation
draws value * (1 + s z), z ~ N(0, 1) clipped to +-3 (so values stay positive for s < 1/3),
from its own stream fold_in(key, PARAMS_STREAM), the same for every controller.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from coaxjax.actuators import make_pwm, make_rotor_lag, make_servo
from coaxjax.delay import make_delay
from coaxjax.estimators import (
    EkfNoise,
    make_complementary_filter,
    make_ekf,
    make_gyro_lowpass,
    make_mahony,
)
from coaxjax.loop import frame_steps
from coaxjax.navigation import make_navigation
from coaxjax.sensors import (
    IMU_PRESETS,
    ImuParams,
    PositionParams,
    calibration_residual,
    make_imu,
    make_position_sensor,
    make_yaw_gyro,
)
from coaxjax.validation import (
    ConfigError,
    as_bool,
    as_float,
    as_int,
    as_str,
    check_keys,
    get_table,
)

MAX_DELAY_STEPS = 1000  # 1 s at the 1 ms control period: any delay beyond fails the loop

PRESETS = ("ideal", "realistic")
REALISTIC_IMU = "icm20602"  # a 0.3 kg MAV's flight-controller IMU (docs/closed_loop.md)
ESTIMATORS = ("truth", "complementary", "mahony", "ekf")
POSITION_ESTIMATORS = ("mahony", "ekf")  # the filters on the yaw-rate gyro and position system
PARAMS_STREAM = 0x9A4A05  # fold_in tag of the per-realisation loop-parameter draws


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """Static settings of the realistic-loop stages (units in the names or in realism.py)."""

    preset: str = "ideal"
    actuators: bool = False
    servo_tau: float = 0.028  # s
    servo_rate: float = 600.0  # deg/s of vane deflection
    servo_max_deflection: float = 15.0  # deg (= the torque limit)
    pwm_rate: float = 0.0  # Hz of PWM frames to the servos (0: every control period)
    servo_deadband: float = 0.0  # us of dead band width (0: none)
    pulse_span: float = 1000.0  # us of pulse width for the full travel
    rotor_tau_up: float = 0.1  # s
    rotor_tau_down: float = 0.1  # s
    sensors: bool = False
    gyro_noise_density: float = 3.3937e-4  # rad/s/sqrt(Hz)
    gyro_random_walk: float = 3.8785e-5  # rad/s^2/sqrt(Hz)
    gyro_turn_on_bias: float = 0.0087  # rad/s
    accel_noise_density: float = 4.0e-3  # m/s^2/sqrt(Hz)
    accel_random_walk: float = 6.0e-3  # m/s^3/sqrt(Hz)
    accel_turn_on_bias: float = 0.196  # m/s^2
    gyro_calibration_time: float = 0.0  # s of gyro averaged at rest before the run (0: none)
    accel_calibration_residual: float = 0.0  # m/s^2, 1 sigma left by a calibration (0: none)
    estimator: str = "truth"
    time_constant: float = 0.5  # s, complementary-filter crossover
    w_acc: float = 0.2  # rad/s, Mahony: accelerometer correction weight (PX4 ATT_W_ACC)
    w_heading: float = 0.1  # rad/s, Mahony: external heading weight (PX4 ATT_W_EXT_HDG)
    w_gyro_bias: float = 0.1  # 1/s, Mahony: bias integral weight (PX4 ATT_W_GYRO_BIAS)
    bias_max: float = 0.05  # rad/s, Mahony: bias estimate limit (PX4 ATT_BIAS_MAX)
    accel_sigma: float = 0.1  # m/s^2, EKF: 1 sigma of the specific-force residual per fix
    attitude_sigma0: float = 0.05  # rad, EKF: 1 sigma of the start attitude
    position_rate: float = 100.0  # Hz of position fixes (motion capture)
    position_noise: float = 5e-4  # m per axis per fix, 1 sigma
    position_yaw_noise: float = 1.7e-3  # rad per fix, 1 sigma (0.1 deg)
    position_latency: int = 1  # fixes between a fix and its arrival
    accel_cutoff: float = 5.0  # Hz, low-pass of the differenced velocity
    gyro_cutoff: float = 0.0  # Hz, the rate low-pass before the laws (0: none)
    navigation: bool = False  # the outer loop flies on the navigation filter's estimate
    nav_accel_noise: float = 0.5  # m/s^2/sqrt(Hz), the navigation filter's input error density
    delay_steps: int = 0  # control periods
    spreads: tuple[tuple[str, float], ...] = ()

    @property
    def is_ideal(self) -> bool:
        return not (self.actuators or self.sensors or self.delay_steps)

    def imu(self) -> ImuParams:
        return ImuParams(*(getattr(self, f) for f in ImuParams._fields))

    def position(self) -> PositionParams:
        return PositionParams(self.position_rate, self.position_noise, self.position_yaw_noise,
                              self.position_latency, self.accel_cutoff)  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["spreads"] = dict(self.spreads)
        return d


def preset(name: str) -> LoopSpec:
    """`ideal` (no stage) or `realistic` (every stage on, defaults as in the module docstring)."""
    if name == "ideal":
        return LoopSpec()
    if name == "realistic":
        return LoopSpec(
            preset="realistic", actuators=True, sensors=True, **IMU_PRESETS[REALISTIC_IMU],
            gyro_calibration_time=5.0, accel_calibration_residual=0.049, estimator="ekf",
            navigation=True, delay_steps=2,
        )  # fmt: skip
    raise ValueError(f"unknown loop preset {name!r} (allowed: {', '.join(PRESETS)})")


# the calibration settings of ImuParams: how the vehicle is prepared, not drawn per flight
CALIBRATIONS = ("gyro_calibration_time", "accel_calibration_residual")
# settings that a spread may randomise (positive reals; the delay is an integer, not drawn)
RANDOMISABLE = (
    "servo_tau", "servo_rate", "rotor_tau_up", "rotor_tau_down",
    *(f for f in ImuParams._fields if f not in CALIBRATIONS), "time_constant",
)  # fmt: skip


def spread_draw(spec: LoopSpec):
    """draw(key, name, value) -> value * (1 + s clip(z, -3, 3)) for the realisation key, or None
    when no spread is set. The draw of each name has its own sub-stream (fold_in of the name's
    index), so adding a spread to one setting leaves the others' draws unchanged."""
    spreads = dict(spec.spreads)
    if not any(spreads.values()):
        return None

    def draw(key, name, value):
        s = spreads.get(name, 0.0)
        if not s:
            return value
        k = jax.random.fold_in(jax.random.fold_in(key, PARAMS_STREAM), RANDOMISABLE.index(name))
        return value * (1.0 + s * jnp.clip(jax.random.normal(k), -3.0, 3.0))

    return draw


def ekf_noise(spec: LoopSpec) -> EkfNoise:
    """The EKF's noise model from the loop's settings: the IMU's gyro noise density and bias
    walk (the filter is given its sensor's datasheet), the heading fix's noise, `accel_sigma`
    and `attitude_sigma0`; the start bias sigma is what the gyro's at-rest calibration leaves
    (`sensors.calibration_residual`) or, without one, the turn-on bias."""
    imu = spec.imu()
    bias0 = calibration_residual(imu) if imu.gyro_calibration_time else imu.gyro_turn_on_bias
    # floors: a noise-free heading fix or gyro bias would make a measurement or the prior
    # exact, and its update 0 / 0 in float32
    return EkfNoise(imu.gyro_noise_density, imu.gyro_random_walk, spec.accel_sigma,
                    max(spec.position_yaw_noise, 1e-6), spec.attitude_sigma0,
                    max(bias0, 1e-6))  # fmt: skip


def sensing_stages(
    spec: LoopSpec, nominal, dt: float, velocity0, block_dt: float, position0=None
) -> tuple:
    """(sensors, estimator) stages, or () when the controller sees the true state: the IMU
    and the complementary filter, or for `mahony` and `ekf` the IMU with its yaw-rate axis, the
    position system (motion capture) and Mahony's filter or the error-state EKF, then the
    navigation filter when the outer loop flies on it (`navigation`); then the rate low-pass
    if set.

    nominal: VehicleParams (g); velocity0, position0: (3,) initial velocity [m/s] and position
    [m] (None: the origin); block_dt: the gust period [s], at which the IMU's bias random
    walks advance."""
    if not spec.sensors:
        if spec.estimator != "truth":
            raise ValueError("an estimator needs sensors (sensors = true)")
        return ()
    draw = spread_draw(spec)
    imu = make_imu(spec.imu(), dt, nominal.g, velocity0, block_dt, draw)
    if spec.estimator == "truth":
        raise ValueError("sensors need an estimator (estimator = 'complementary')")
    if spec.estimator in POSITION_ESTIMATORS:
        p0 = jnp.zeros(3) if position0 is None else position0
        frame = frame_steps(spec.position_rate, dt)
        if spec.estimator == "mahony":
            est = make_mahony(spec.w_acc, spec.w_heading, spec.w_gyro_bias, spec.bias_max, dt)
        else:
            est = make_ekf(ekf_noise(spec), nominal.g, dt, frame)
        stages = (
            imu,
            make_yaw_gyro(spec.imu(), dt, block_dt, draw),
            make_position_sensor(spec.position(), dt, p0, velocity0),
            est,
        )
        if spec.navigation:
            stages += (make_navigation(spec.nav_accel_noise, spec.position_noise,
                                       spec.position_latency, frame, nominal.g, dt, p0,
                                       velocity0),)  # fmt: skip
    else:
        stages = (imu, make_complementary_filter(spec.time_constant, dt, draw))
    return stages + ((make_gyro_lowpass(spec.gyro_cutoff, dt),) if spec.gyro_cutoff else ())


def actuation_stages(spec: LoopSpec, nominal, dt: float) -> tuple:
    """(PWM, servo, rotor lag, delay) stages as switched on, in that order (possibly ())."""
    draw = spread_draw(spec)
    hover = nominal.mass * nominal.g
    stages = []
    if spec.actuators:
        limit = jnp.stack([jnp.asarray(nominal.tau_phi_max), jnp.asarray(nominal.tau_theta_max)])
        if spec.pwm_rate or spec.servo_deadband:  # the command as the servo receives it
            rate = spec.pwm_rate or 1.0 / dt  # a dead band alone: a frame every period
            stages.append(make_pwm(rate, spec.servo_deadband, spec.pulse_span, limit, dt))
        stages.append(
            make_servo(spec.servo_tau, spec.servo_rate, spec.servo_max_deflection, limit, dt, draw)
        )
        stages.append(make_rotor_lag(spec.rotor_tau_up, spec.rotor_tau_down, hover, dt, draw))
    if spec.delay_steps:
        stages.append(make_delay(spec.delay_steps, hover))
    return tuple(stages)


# scenario tables: key -> LoopSpec field (each randomisable key also takes `<key>_spread`)
TABLES = {
    "actuators": {
        "enabled": "actuators", "servo_tau": "servo_tau", "servo_rate": "servo_rate",
        "servo_max_deflection": "servo_max_deflection", "rotor_tau_up": "rotor_tau_up",
        "rotor_tau_down": "rotor_tau_down", "pwm_rate": "pwm_rate",
        "servo_deadband": "servo_deadband", "pulse_span": "pulse_span",
    },
    "sensors": {"enabled": "sensors", "imu": "imu", **{f: f for f in ImuParams._fields}},
    "estimator": {"kind": "estimator", "time_constant": "time_constant",
                  "gyro_cutoff": "gyro_cutoff", "w_acc": "w_acc", "w_heading": "w_heading",
                  "w_gyro_bias": "w_gyro_bias", "bias_max": "bias_max",
                  "accel_sigma": "accel_sigma", "attitude_sigma0": "attitude_sigma0"},
    "position": {"rate": "position_rate", "noise": "position_noise",
                 "yaw_noise": "position_yaw_noise", "latency": "position_latency",
                 "accel_cutoff": "accel_cutoff"},
    "navigation": {"enabled": "navigation", "accel_noise": "nav_accel_noise"},
    "delay": {"steps": "delay_steps"},
}  # fmt: skip
# ImuParams fields that may be 0 (a noise-free or bias-free sensor); the rest must be > 0
_NONNEGATIVE = frozenset(ImuParams._fields)


def loop_from_dict(data, source: Any) -> LoopSpec:
    """The LoopSpec of a scenario document: `[scenario] loop` (a preset name, default
    'ideal'), then the `[actuators]`, `[sensors]`, `[estimator]`, `[position]`, `[navigation]`,
    `[delay]` tables override
    single settings (and `<setting>_spread` sets a relative per-realisation spread in [0, 1/3]).
    Raises validation.ConfigError naming the file and key."""
    sc = data.get("scenario", {})
    name = as_str(sc.get("loop", "ideal"), source, "scenario.loop", PRESETS)
    fields = dataclasses.asdict(preset(name))
    spreads = dict(fields.pop("spreads"))
    for table, keys in TABLES.items():
        t = get_table(data, table, source)
        randomisable = [k for k in keys if keys[k] in RANDOMISABLE]
        check_keys(t, [*keys, *(k + "_spread" for k in randomisable)], source, table + ".")
        if "imu" in t:  # a named part's six values (a shorthand, not a setting of its own:
            # results and fingerprints hold the values), then the table's own keys override them
            fields |= IMU_PRESETS[as_str(t["imu"], source, f"{table}.imu", tuple(IMU_PRESETS))]
        for key, value in t.items():
            where = f"{table}.{key}"
            if key == "imu":
                continue
            if key.endswith("_spread"):
                field = keys[key[: -len("_spread")]]
                spreads[field] = as_float(value, source, where, nonnegative=True, high=1 / 3,
                                          float32=True)  # fmt: skip
                continue
            field = keys[key]
            if key == "enabled":
                fields[field] = as_bool(value, source, where)
            elif key == "kind":
                fields[field] = as_str(value, source, where, ESTIMATORS)
            elif key == "steps":
                fields[field] = as_int(value, source, where, minimum=0, maximum=MAX_DELAY_STEPS,
                                       why="control periods of transport delay")  # fmt: skip
            elif field == "position_latency":
                fields[field] = as_int(value, source, where, minimum=0, maximum=100,
                                       why="position fixes in flight")  # fmt: skip
            elif field in _NONNEGATIVE or field in (
                "gyro_cutoff",
                "pwm_rate",
                "servo_deadband",
                "position_noise",
                "position_yaw_noise",
                "w_heading",
                "w_gyro_bias",
            ):
                fields[field] = as_float(value, source, where, nonnegative=True, float32=True)
            else:
                fields[field] = as_float(value, source, where, positive=True, float32=True)
    spec = LoopSpec(**fields, spreads=tuple(sorted((k, v) for k, v in spreads.items() if v)))
    if spec.sensors != (spec.estimator != "truth"):
        key = "estimator.kind" if spec.sensors else "sensors.enabled"
        raise ConfigError(
            source, key, "sensors and an estimator go together: sensors.enabled = true needs "
            "estimator.kind = 'complementary', 'mahony' or 'ekf', and 'truth' needs "
            "sensors.enabled = false",
        )  # fmt: skip
    if spec.navigation and spec.estimator not in POSITION_ESTIMATORS:
        raise ConfigError(source, "navigation.enabled", "the navigation filter rotates the "
                          "accelerometer by the attitude estimate and corrects with the position "
                          "fixes: it needs estimator.kind = 'mahony' or 'ekf'")  # fmt: skip
    if spec.accel_cutoff >= 0.5 * spec.position_rate:
        nyquist = 0.5 * spec.position_rate
        raise ConfigError(source, "position.accel_cutoff", f"{spec.accel_cutoff:g} Hz is at or "
                          f"above the fixes' Nyquist frequency {nyquist:g} Hz")  # fmt: skip
    if spec.gyro_cutoff and not spec.sensors:
        raise ConfigError(source, "estimator.gyro_cutoff", "filters the gyro's rates: it needs "
                          "sensors.enabled = true (the true state has no gyro noise)")  # fmt: skip
    if spec.actuators and spec.servo_max_deflection > 90.0:
        raise ConfigError(source, "actuators.servo_max_deflection", "must be <= 90 deg")
    if (spec.pwm_rate or spec.servo_deadband) and not spec.actuators:
        key = "actuators.pwm_rate" if spec.pwm_rate else "actuators.servo_deadband"
        raise ConfigError(source, key, "is the servos' input: it needs actuators.enabled = true")
    if spec.servo_deadband >= spec.pulse_span:
        raise ConfigError(source, "actuators.servo_deadband", f"must be below the pulse span "
                          f"({spec.pulse_span:g} us), got {spec.servo_deadband:g}")  # fmt: skip
    return spec
