"""The realistic loop's stages against references nobody here wrote: python-control's step
response for the lags, exact bookkeeping for the rate limit and the delay, scipy's Welch PSD
and the IEEE Std 952 Allan deviation for the IMU noise, scipy's dlsim for the complementary
filter; and the loop around them: the ideal preset unchanged, paired noise, gradients."""

import dataclasses

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal
import scipy.stats

from coaxjax import controllers as ctl
from coaxjax import realism
from coaxjax.actuators import (
    lag_coefficient,
    make_pwm,
    make_servo,
    rotor_update,
    servo_update,
)
from coaxjax.config import ConfigError, load_scenario, load_toml, resolve_path, scenario_from_dict
from coaxjax.delay import make_delay
from coaxjax.dynamics import angle_trig
from coaxjax.estimators import (
    accel_tilt,
    butterworth2,
    complementary_update,
    make_complementary_filter,
    make_gyro_lowpass,
)
from coaxjax.gusts.noise import box_muller_at, box_muller_at_words, key_words
from coaxjax.loop import frame_steps
from coaxjax.rollout import make_batch_rollout, make_rollout, realisation_keys
from coaxjax.sensors import ImuParams, make_imu, specific_force

DT = 1e-3
BLOCK = 10  # control periods per gust period (the paper scenario's): the IMU's block hook


def _lanes_init(stage, keys):
    return jax.vmap(stage.init, in_axes=(None, 0, None), out_axes=-1)(None, keys, 0.0)


# ---------------------------------------------------------------------------- actuators


def test_servo_lag_matches_python_control_step_response():
    tau, k = 0.028, 200
    alpha = lag_coefficient(tau, DT)
    u, out = jnp.zeros((2, 1)), []
    for _ in range(k):  # rate limit far away: the pure first-order lag
        u, limited = servo_update(u, jnp.full((2, 1), 0.5), alpha, 1e9, jnp.ones((2, 1)))
        out.append(float(u[0, 0]))
        assert not bool(limited.any())
    t = DT * np.arange(k + 1)  # python-control starts at T[0]: the sample after step k is t[k]
    _, ref = control.step_response(control.tf([1.0], [tau, 1.0]), T=t)
    ref = ref[1:]
    # float32 arithmetic on values <= 0.5: a few ulps of 0.5 (6e-8) per step, k steps
    np.testing.assert_allclose(out, 0.5 * ref, atol=2e-6)


def test_rotor_lag_rise_and_fall_time_constants():
    up, down, k = 0.05, 0.15, 300
    a_up, a_down = lag_coefficient(up, DT), lag_coefficient(down, DT)
    t = DT * np.arange(k + 1)
    T, rise = jnp.zeros(()), []
    for _ in range(k):
        T = rotor_update(T, 3.0, a_up, a_down)
        rise.append(float(T))
    T, fall = jnp.asarray(3.0), []
    for _ in range(k):
        T = rotor_update(T, 0.0, a_up, a_down)
        fall.append(float(T))
    _, r_up = control.step_response(control.tf([1.0], [up, 1.0]), T=t)
    _, r_dn = control.step_response(control.tf([1.0], [down, 1.0]), T=t)
    np.testing.assert_allclose(rise, 3.0 * r_up[1:], atol=1e-5)  # float32, values <= 3 N
    np.testing.assert_allclose(fall, 3.0 * (1.0 - r_dn[1:]), atol=1e-5)


def test_servo_rate_and_position_limits_are_exact():
    limit = jnp.array([0.077, 0.077])
    servo = make_servo(0.005, 600.0, 15.0, limit, DT)  # fast lag: the rate limit binds
    s = _lanes_init(servo, jax.random.split(jax.random.key(0), 1))
    max_step = np.float32(0.077 * 600.0 / 15.0 * DT)
    assert float(s.max_step[0]) == pytest.approx(float(max_step), rel=3e-7)  # float32 ulps
    cmd = jnp.array([[1.0], [-1.0], [0.0]])  # far beyond the position limit, both signs
    u, flags = [], []
    for _ in range(60):
        bus, s = servo.step({"torque": cmd}, s)
        u.append(np.asarray(bus["torque"][0:2, 0]))
        flags.append(np.asarray(bus["rate_limited"][:, 0]))
    u, flags = np.array(u), np.array(flags)
    # while limited, the output moves by exactly R dt per step (float32 sums)
    expect = np.cumsum(np.full(60, np.float32(s.max_step[0]), np.float32), dtype=np.float32)
    n_lim = int(flags[:, 0].sum())
    assert n_lim > 10
    np.testing.assert_array_equal(u[:n_lim, 0], np.minimum(expect[:n_lim], np.float32(0.077)))
    np.testing.assert_array_equal(u[:n_lim, 1], -u[:n_lim, 0])
    assert np.all(np.abs(u) <= np.float32(0.077))  # position limit holds
    # then the lag closes on the clipped command: e^(-dt/tau) of the gap per step
    gap = np.float32(0.077) - u[n_lim:, 0]
    np.testing.assert_allclose(gap[1:] / gap[:-1], np.exp(-DT / 0.005), rtol=1e-3)
    np.testing.assert_array_equal(np.asarray(bus["torque"][2]), [0.0])  # yaw untouched


@pytest.mark.parametrize("rate, m", [(50.0, 20), (333.0, 3), (1000.0, 1)])
def test_pwm_holds_each_frames_command_until_the_next(rate, m):
    """A ramp command through the PWM stage: the servo's pulse is the command of the last
    frame start (k = 0, m, 2m, ...), held in between (zero-order hold), bit for bit."""
    assert frame_steps(rate, DT) == m
    limit = jnp.array([0.077, 0.077])
    pwm = make_pwm(rate, 0.0, 1000.0, limit, DT)
    held = _lanes_init(pwm, jax.random.split(jax.random.key(0), 1))
    out = []
    for k in range(-5, 61):  # negative k: the burn-in's periods
        cmd = jnp.array([[1e-3 * k], [-2e-3 * k], [0.5]], jnp.float32)
        bus, held = pwm.step({"k": jnp.int32(k), "torque": cmd}, held)
        out.append(np.asarray(bus["torque"][:, 0]))
    out = np.array(out)
    ks = np.arange(-5, 61)
    last_frame = ks - np.remainder(ks, m)
    seen = last_frame >= -5  # before the first frame the servo holds the trim pulse, 0
    np.testing.assert_array_equal(out[:, 0], np.where(seen, 1e-3 * last_frame, 0.0).astype("f4"))
    np.testing.assert_array_equal(out[:, 1], np.where(seen, -2e-3 * last_frame, 0.0).astype("f4"))
    np.testing.assert_array_equal(out[:, 2], 0.5)  # yaw untouched


def test_pwm_dead_band_ignores_changes_within_its_width():
    """Dead band w us of a 1000 us span = 2 w / 1000 torque limits: command steps within it
    leave the held pulse, a larger change moves it to the new command."""
    limit = jnp.array([0.1, 0.1])
    pwm = make_pwm(1000.0, 5.0, 1000.0, limit, DT)  # band = 0.01 x 0.1 = 1e-3 N m
    held = _lanes_init(pwm, jax.random.split(jax.random.key(0), 1))
    seq = [0.0009, 0.0018, 0.0011, 0.0021, 0.0012]  # held: 0, then 0.0018 (moved by > 1e-3)
    got = []
    for k, c in enumerate(seq):
        bus, held = pwm.step({"k": jnp.int32(k), "torque": jnp.array([[c], [-c], [0.0]])}, held)
        got.append(float(bus["torque"][0, 0]))
    assert got == [0.0, *[float(np.float32(0.0018))] * 4]
    with pytest.raises(ValueError, match="nearest frame rates: 1000, 500, 333.3"):
        frame_steps(400.0, DT)


def test_pwm_on_the_realistic_loop_holds_the_servo_input(realistic):
    """With a 50 Hz frame the servo's input changes only every 20 periods: the applied torque
    then relaxes towards a constant between frames (servo lag), and the loop still flies."""
    sc = realistic.replace(loop=dataclasses.replace(realistic.loop, pwm_rate=50.0, delay_steps=0))
    key = realisation_keys(0, 0, np.arange(1))[0]
    g = ctl.default_gains("pid")
    tr = jax.jit(make_rollout(sc, "pid", record_every=1))(g, key, LIGHT).trajectory
    u = np.asarray(tr.torque[:, 0])
    assert np.all(np.isfinite(u))
    # servo: u+ - u = alpha (held - u): within a frame the increments shrink geometrically
    du = np.diff(u[1:20])
    alpha = float(lag_coefficient(sc.loop.servo_tau, DT))
    np.testing.assert_allclose(du[1:] / du[:-1], 1.0 - alpha, rtol=1e-3)


@pytest.mark.parametrize("k", [1, 3])
def test_delay_is_exact(k):
    hover = 2.96
    delay = make_delay(k, hover)
    s = _lanes_init(delay, jax.random.split(jax.random.key(0), 5))
    rng = np.random.default_rng(0)
    ins = rng.normal(size=(20, 4, 5)).astype(np.float32)
    outs = []
    for u in ins:
        bus, s = delay.step({"torque": jnp.asarray(u[0:3]), "thrust": jnp.asarray(u[3])}, s)
        outs.append(np.concatenate([bus["torque"], bus["thrust"][None]]))
    outs = np.array(outs)
    np.testing.assert_array_equal(outs[k:], ins[:-k])
    np.testing.assert_array_equal(outs[:k, 0:3], 0.0)
    np.testing.assert_array_equal(outs[:k, 3], np.float32(hover))


# ---------------------------------------------------------------------------- sensors


def _imu_record(params, n_lanes, n_steps, angles=(0.0, 0.0), seed=0):
    """gyro (n_steps, 2, N), accel (n_steps, 3, N) of an IMU at rest at the given tilt, driven
    as the rollout drives it: `block` once per BLOCK control steps, before them."""
    imu = make_imu(params, DT, 9.81, jnp.zeros(3), BLOCK * DT)
    s0 = _lanes_init(imu, realisation_keys(seed, 0, np.arange(n_lanes)))
    x = jnp.zeros((12, n_lanes)).at[6].set(angles[0]).at[7].set(angles[1])
    trig = angle_trig(x)

    def step(s, k):
        bus, s = imu.step({"k": k, "x": x, "trig": trig}, s)
        return s, (bus["gyro"], bus["accel"])

    def block(s, b):
        return jax.lax.scan(step, imu.block(s), b * BLOCK + jnp.arange(BLOCK))

    run = jax.jit(lambda s: jax.lax.scan(block, s, jnp.arange(n_steps // BLOCK))[1])
    gyro, accel = (a.reshape(n_steps, *a.shape[2:]) for a in run(s0))
    return np.asarray(gyro, np.float64), np.asarray(accel, np.float64)


ZERO = ImuParams(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_gyro_white_noise_psd_matches_density():
    sigma = 3.3937e-4  # ADIS16448 (rotors_simulator default), rad/s/sqrt(Hz)
    gyro, _ = _imu_record(ZERO._replace(gyro_noise_density=sigma), 16, 8000)
    f, p = scipy.signal.welch(gyro, fs=1.0 / DT, nperseg=512, axis=0)  # one-sided PSD
    band = p[1:-1]  # drop DC and Nyquist bins (half weight)
    lane_means = band.mean(axis=0).ravel() / (2.0 * sigma**2)  # one-sided = 2 x two-sided
    # tolerance calibrated from the spread across the 32 independent records: 5 standard
    # errors of their mean (about 1 %), not a tuned number
    se = lane_means.std(ddof=1) / np.sqrt(lane_means.size)
    assert abs(lane_means.mean() - 1.0) < 5 * se, (lane_means.mean(), se)
    assert se < 0.01
    # white: the low and the high half of the band carry the same density
    lo, hi = band[: len(band) // 2].mean(), band[len(band) // 2 :].mean()
    assert abs(lo / hi - 1.0) < 10 * se


def test_accel_white_noise_is_held_per_period_with_the_density():
    """The accelerometer's white noise is drawn once per gust period T and held (variance
    sigma^2 / T): its PSD is the zero-order hold's sigma^2 sinc^2(f T) (two-sided), the
    configured density at the low frequencies that the complementary filter passes."""
    sigma = 4e-3  # ADIS16448 (rotors_simulator default), m/s^2/sqrt(Hz)
    _, accel = _imu_record(ZERO._replace(accel_noise_density=sigma), 16, 8000)
    noise = accel - accel.mean(axis=0)  # at rest: (0, 0, g) plus the noise
    held = noise.reshape(-1, BLOCK, *noise.shape[1:])
    np.testing.assert_array_equal(held, np.broadcast_to(held[:, :1], held.shape))
    period = BLOCK * DT
    f, p = scipy.signal.welch(noise, fs=1.0 / DT, nperseg=1000, axis=0)  # one-sided PSD
    ref = 2.0 * sigma**2 * np.sinc(f * period) ** 2  # np.sinc(x) = sin(pi x) / (pi x)
    low = (f > 0) & (f < 5.0)  # below 0.05 / T: sinc^2 > 0.99
    lane_means = (p[low] / ref[low, None, None]).mean(axis=0).ravel()
    # as the gyro test: 5 standard errors of the mean over the 48 independent records
    se = lane_means.std(ddof=1) / np.sqrt(lane_means.size)
    assert abs(lane_means.mean() - 1.0) < 5 * se, (lane_means.mean(), se)
    assert se < 0.05
    # the hold's shape: at 0.3 / T (30 Hz) the density has fallen to sinc^2(0.3) = 0.86 of it
    band = (f > 25.0) & (f < 35.0)
    ratio = (p[band] / ref[band, None, None]).mean()
    assert abs(ratio - 1.0) < 0.1, ratio


def _allan(y, m):
    """Overlapping Allan deviation of rate samples y (n, lanes) at cluster size m
    (IEEE Std 952-1997, annex C), averaged over lanes."""
    theta = np.cumsum(y, axis=0) * DT
    d = theta[2 * m :] - 2 * theta[m:-m] + theta[: -2 * m]
    tau = m * DT
    return np.sqrt(np.mean(d**2) / (2 * tau**2))


def test_gyro_bias_random_walk_allan_slope():
    walk = 3.8785e-5 * 100  # rad/s^2/sqrt(Hz), scaled up: only the slope and ratio matter
    gyro, _ = _imu_record(ZERO._replace(gyro_random_walk=walk), 32, 60_000)
    y = gyro.reshape(gyro.shape[0], -1)
    ms = np.array([200, 400, 800, 1600, 3200])  # tau = 0.2 ... 3.2 s >> the 10 ms walk step
    adev = np.array([_allan(y, m) for m in ms])
    slope = np.polyfit(np.log(ms), np.log(adev), 1)[0]
    assert abs(slope - 0.5) < 0.08, slope  # rate random walk: +1/2 (IEEE 952 Table C.1)
    # level K sqrt(tau / 3); 64 records of 60 s: the estimate scatters by ~10 % at 3 s
    np.testing.assert_allclose(adev, walk * np.sqrt(ms * DT / 3.0), rtol=0.2)


def test_calibration_residual_is_the_at_rest_averaging_error():
    """The at-rest calibration leaves sqrt(sigma_g^2 / T + sigma_bg^2 T / 3) of gyro bias: the
    formula against a NumPy Monte Carlo of the averaging itself (white noise and a bias walk
    sampled at 1 kHz for T = 2 s, 4000 trials: the estimated variance scatters by 2.2 % x 3),
    and the IMU's initial gyro bias over 4096 lanes (8192 draws) has that spread, whatever the
    turn-on bias (the sample variance's relative sd sqrt(2 / 8191) = 1.6 %, x 3.3 at 99.9 %)."""
    from coaxjax.sensors import calibration_residual

    p = ZERO._replace(gyro_noise_density=3.3937e-4, gyro_random_walk=3.8785e-5,
                      gyro_turn_on_bias=0.0087, gyro_calibration_time=2.0)  # fmt: skip
    rng = np.random.default_rng(7)
    n, trials = 2000, 4000
    white = rng.normal(size=(trials, n)) * p.gyro_noise_density / np.sqrt(DT)
    walk = np.cumsum(rng.normal(size=(trials, n)) * p.gyro_random_walk * np.sqrt(DT), axis=1)
    err = walk[:, -1] - np.mean(walk + white, axis=1)  # the bias at the end minus its estimate
    want = calibration_residual(p)
    assert abs(np.var(err) / want**2 - 1.0) < 0.07
    assert want < 0.05 * p.gyro_turn_on_bias  # what calibration is for
    imu = make_imu(p, DT, 9.81, jnp.zeros(3), BLOCK * DT)
    s0 = _lanes_init(imu, realisation_keys(0, 0, np.arange(4096)))
    b = np.asarray(s0.bias[0:2], np.float64).ravel()
    assert abs(np.var(b) / want**2 - 1.0) < 0.052
    raw = _lanes_init(make_imu(p._replace(gyro_calibration_time=0.0), DT, 9.81, jnp.zeros(3),
                               BLOCK * DT), realisation_keys(0, 0, np.arange(4096)))  # fmt: skip
    assert abs(np.std(np.asarray(raw.bias[0:2])) / p.gyro_turn_on_bias - 1.0) < 0.026
    # the accelerometer's turn-on bias is the same draw with or without the calibration
    np.testing.assert_array_equal(np.asarray(s0.bias[2:5]), np.asarray(raw.bias[2:5]))


def test_accel_calibration_leaves_its_residual_and_no_other_draw_changes():
    """With `accel_calibration_residual` r > 0 the accelerometer's initial bias is N(0, r^2)
    per axis whatever its turn-on tolerance (4096 lanes x 3 axes: the sample sd's relative sd
    is sqrt(1 / (2 x 12287)) = 0.64 %, x 3.3 at 99.9 %: 2.1 %); the gyro's bias, drawn before
    it, is the same draw with or without."""
    p = ZERO._replace(gyro_turn_on_bias=0.0087, accel_turn_on_bias=0.49)
    keys = realisation_keys(0, 0, np.arange(4096))
    calibrated = p._replace(accel_calibration_residual=0.049)
    s1 = _lanes_init(make_imu(calibrated, DT, 9.81, jnp.zeros(3), BLOCK * DT), keys)
    s0 = _lanes_init(make_imu(p, DT, 9.81, jnp.zeros(3), BLOCK * DT), keys)
    a1, a0 = np.asarray(s1.bias[2:5], np.float64), np.asarray(s0.bias[2:5], np.float64)
    assert abs(np.std(a1) / 0.049 - 1.0) < 0.021
    assert abs(np.std(a0) / 0.49 - 1.0) < 0.021
    assert abs(np.corrcoef(a1.ravel(), a0.ravel())[0, 1]) < 0.05  # a draw of its own
    np.testing.assert_array_equal(np.asarray(s1.bias[0:2]), np.asarray(s0.bias[0:2]))


def test_imu_presets_are_the_datasheet_values():
    """`[sensors] imu` loads a part's values, converted here from the datasheet units
    independently of coaxjax.sensors; the table's own keys override them in any order; the
    realistic preset's IMU is the ICM-20602 (realism.REALISTIC_IMU), calibrated."""

    def loop(sensors):
        data = {"scenario": {"loop": "realistic"}, "sensors": sensors}
        return realism.loop_from_dict(data, "s.toml")

    deg, g = np.pi / 180.0, 9.80665
    sitl_walks = (2 * 4.0 / 3600.0 * deg, 2 * 3.0e-3)  # rotors_simulator: 2 x 4 deg/h/sqrt(s)
    want = {  # gyro: noise rad/s/sqrt(Hz), walk rad/s^2/sqrt(Hz), turn-on rad/s; accel: m/s^2
        "mpu6000": (0.005 * deg, sitl_walks[0], 20.0 * deg, 400e-6 * g, sitl_walks[1], 0.05 * g),
        "icm20602": (0.004 * deg, sitl_walks[0], 1.0 * deg, 100e-6 * g, sitl_walks[1], 0.025 * g),
        "adis16448": (0.0135 * deg, 1.9393e-5, 0.0087, 0.23e-3 * g, 3.0e-3, 0.196),
    }
    for name, values in want.items():
        spec = loop({"imu": name})
        got = [getattr(spec, f) for f in ImuParams._fields[:6]]
        # 1e-4: the shipped walk 3.8785e-5 is rotors_simulator's value to 5 digits
        np.testing.assert_allclose(got, values, rtol=1e-4, err_msg=name)
    # the consumer parts' white noise is below the tactical module's; their bias tolerances far
    # above it: the reason a real autopilot calibrates them
    assert (
        loop({"imu": "icm20602"}).gyro_noise_density < loop({"imu": "adis16448"}).gyro_noise_density
    )
    for order in ({"imu": "mpu6000", "gyro_turn_on_bias": 0.01},
                  {"gyro_turn_on_bias": 0.01, "imu": "mpu6000"}):  # fmt: skip
        spec = loop(order)
        assert spec.gyro_turn_on_bias == 0.01 and spec.gyro_noise_density == 0.005 * deg
    default = realism.preset("realistic")
    assert realism.REALISTIC_IMU == "icm20602"
    assert loop({"imu": "icm20602"}) == default
    assert (default.gyro_calibration_time, default.accel_calibration_residual) == (5.0, 0.049)
    # a shorthand for its values, nothing of its own: the same values under another name are
    # the same loop (and the same fingerprint)
    same = {f: getattr(default, f) for f in ImuParams._fields[:6]}
    assert loop({"imu": "mpu6000", **same}) == default
    with pytest.raises(ConfigError, match=r"sensors\.imu.*allowed: rotors_simulator, adis16448"):
        loop({"imu": "bmi055"})
    # the realistic paper scenario is the EKF one (rotors_simulator's IMU uncalibrated) with the
    # ICM-20602's values, calibrated: the loop differs in those settings only, the rest of the
    # scenario (path, wind, gains...) not at all
    icm, ekf = load_scenario("paper_realistic"), load_scenario("paper_realistic_ekf")
    assert icm.loop == dataclasses.replace(
        ekf.loop, **{f: getattr(loop({"imu": "icm20602"}), f) for f in ImuParams._fields[:6]},
        accel_calibration_residual=0.049,
    )  # fmt: skip
    a, b = icm.to_dict(), ekf.to_dict()
    for key in ("name", "description", "source", "loop"):
        a.pop(key, None), b.pop(key, None)
    assert a == b


def test_sensor_stream_is_the_realisation_keys_own():
    p = ZERO._replace(gyro_noise_density=1e-3, gyro_turn_on_bias=1e-2)
    a, _ = _imu_record(p, 4, 50, seed=0)
    b, _ = _imu_record(p, 4, 50, seed=0)
    c, _ = _imu_record(p, 4, 50, seed=1)
    np.testing.assert_array_equal(a, b)  # a pure function of the keys
    assert not np.allclose(a, c)
    assert not np.allclose(a[:, :, 0], a[:, :, 1])  # lanes independent


@pytest.fixture(scope="module")
def sensor_normals():
    """(steps, 5, lanes) float64: the IMU's white-noise normals of 512 realisation keys over
    200 control steps (5.1e5 draws), as the rollout draws them (float32)."""
    keys = realisation_keys(3, 0, np.arange(512))
    kw = key_words(keys)
    draw = jax.jit(lambda k: box_muller_at_words(kw[0], kw[1], k, 5))
    return np.stack([np.asarray(draw(jnp.int32(k)), np.float64) for k in range(-20, 180)])


def test_sensor_normals_are_standard_normal_against_scipy(sensor_normals):
    z = sensor_normals
    n = z.size
    # Kolmogorov-Smirnov against scipy's N(0, 1): critical value at alpha = 1e-3 is
    # 1.95 / sqrt(n) (Smirnov's asymptotic distribution); the same per row (n / 5 draws each)
    ks = scipy.stats.kstest(z.ravel(), "norm")
    assert ks.statistic < 1.95 / np.sqrt(n), ks
    for row in range(5):
        d = scipy.stats.kstest(z[:, row].ravel(), "norm").statistic
        assert d < 1.95 / np.sqrt(n / 5), (row, d)
    # moments: mean within 5 standard errors (1 / sqrt(n)), variance within 5 of sqrt(2 / n),
    # kurtosis 3 within 5 of sqrt(24 / n) (normal-theory standard errors)
    assert abs(z.mean()) < 5 / np.sqrt(n)
    assert abs(z.var() - 1.0) < 5 * np.sqrt(2 / n)
    assert abs(scipy.stats.kurtosis(z.ravel(), fisher=False) - 3.0) < 5 * np.sqrt(24 / n)
    # the tail is not cut short: u1 >= 2^-24 bounds |z| by sqrt(48 ln 2) = 5.77
    assert np.abs(z).max() <= np.sqrt(48 * np.log(2)) + 1e-6
    assert np.abs(z).max() > 4.0  # P(max |z| of 5e5 < 4) = (1 - 6.3e-5)^5e5 = 2e-14


def test_sensor_normals_are_independent(sensor_normals):
    z = sensor_normals
    # sample correlations of independent series scatter by 1 / sqrt(n): bound at 5 of them
    lag = z[1:] * z[:-1]  # lag-1 in time, per row and lane
    n = lag.size
    assert abs(lag.mean()) < 5 / np.sqrt(n), lag.mean()
    flat = z.transpose(1, 0, 2).reshape(5, -1)  # (5 rows, steps x lanes)
    c = np.corrcoef(flat)
    m = flat.shape[1]
    off = c[~np.eye(5, dtype=bool)]
    assert np.all(np.abs(off) < 5 / np.sqrt(m)), c
    # the two normals of one Box-Muller pair (rows 0 and 1 share a threefry block): their
    # squares are uncorrelated too (dependence that a linear correlation would not see)
    c2 = np.corrcoef(flat[0] ** 2, flat[1] ** 2)[0, 1]
    assert abs(c2) < 5 / np.sqrt(m), c2
    # neighbouring lanes (consecutive realisation indices) are independent
    lanes = z[:, :, 1:] * z[:, :, :-1]
    assert abs(lanes.mean()) < 5 / np.sqrt(lanes.size)


def test_sensor_normals_hash_is_jax_threefry():
    """The counter blocks are jax's own threefry2x32 of (key, (k, j)): the hash is checked
    against the implementation nobody here wrote, the transform against numpy float64."""
    from jax.extend.random import threefry_2x32

    keys = realisation_keys(0, 0, np.arange(8))
    kw = key_words(keys)
    k = 37
    z = np.asarray(box_muller_at_words(kw[0], kw[1], jnp.int32(k), 4), np.float64)
    for lane in range(8):
        key = jnp.stack([kw[0][lane], kw[1][lane]])
        bits = np.asarray(threefry_2x32(key, jnp.array([k, k, 0, 1], jnp.uint32)))
        b1, b2 = bits[:2], bits[2:]  # threefry_2x32 splits its count into the two words
        u1 = 1.0 - (b1 >> 8).astype(np.float64) * 2.0**-24
        u2 = (b2 >> 8).astype(np.float64) * 2.0**-24
        r = np.sqrt(-2.0 * np.log(u1))
        ref = np.stack([r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2)], 1).ravel()
        # float32 log, sqrt and the Cephes sincos: a few ulps of values of order 1-5
        np.testing.assert_allclose(z[:, lane], ref, rtol=0, atol=3e-6)
    # the typed-key entry point gives the same draws
    np.testing.assert_array_equal(box_muller_at(keys, jnp.int32(k), 4, jnp.float32), z)


# ---------------------------------------------------------------------------- estimator


def test_accel_tilt_is_exact_at_rest():
    rng = np.random.default_rng(1)
    ang = rng.uniform(-1.2, 1.2, size=(2, 64)).astype(np.float32)
    x = jnp.zeros((12, 64)).at[6:8].set(ang).at[8].set(rng.uniform(-3, 3, 64))
    f = specific_force(angle_trig(x), jnp.zeros((3, 64)), 9.81)
    ref = np.stack([np.arctan2(f[1], f[2]), np.arctan2(-f[0], np.hypot(f[1], f[2]))])
    np.testing.assert_allclose(accel_tilt(f), ref, atol=2e-6)  # float32 atan: a few ulps
    np.testing.assert_allclose(accel_tilt(f), ang, atol=2e-6)


def test_complementary_filter_matches_its_transfer_functions():
    tau = 0.5
    a = tau / (tau + DT)
    rng = np.random.default_rng(2)
    gyro = rng.normal(size=3000)
    tilt = np.cumsum(rng.normal(size=3000)) * 0.01
    angle, est = jnp.zeros(()), []
    for g, y in zip(gyro, tilt, strict=True):
        angle = complementary_update(angle, g, y, a, DT)
        est.append(float(angle))
    # analytic discrete forms, written here independently: y_k = a y_(k-1) + a dt g_k + (1-a) t_k
    _, from_gyro = scipy.signal.dlsim(([a * DT, 0.0], [1.0, -a], DT), gyro)
    _, from_tilt = scipy.signal.dlsim(([1.0 - a, 0.0], [1.0, -a], DT), tilt)
    ref = (from_gyro + from_tilt).ravel()
    # float32 recursion with a pole at a = 0.998: rounding accumulates over ~1/(1-a) steps
    np.testing.assert_allclose(est, ref, atol=2e-5)
    # and these are the continuous blend for dt << tau: gyro through s tau/(tau s + 1) of the
    # integrated angle, the accelerometer through 1/(tau s + 1) (0.1 Hz: within 0.1 %)
    w = 2 * np.pi * 0.1
    z = np.exp(1j * w * DT)
    assert abs((1 - a) * z / (z - a) - 1 / (tau * 1j * w + 1)) < 1e-3
    assert abs(a * DT * z / (z - a) - tau / (tau * 1j * w + 1)) < 1e-3 * tau


@pytest.mark.parametrize("cutoff", [30.0, 100.0])
def test_gyro_lowpass_is_the_butterworth_of_scipy(cutoff):
    """The rate low-pass: its coefficients are scipy.signal.butter's, and the stage's impulse
    response (float32, 4096 samples at 1 kHz) has scipy.signal.freqz's frequency response
    (magnitude and phase) from 0.5 Hz to 400 Hz, -3 dB at the cutoff."""
    b, a = butterworth2(cutoff, DT)
    bs, as_ = scipy.signal.butter(2, cutoff, fs=1.0 / DT)
    np.testing.assert_allclose(b, bs, rtol=1e-12)
    np.testing.assert_allclose(a, as_, rtol=1e-12, atol=1e-15)
    stage = make_gyro_lowpass(cutoff, DT)
    n = 4096
    state = jax.tree.map(lambda z: z[..., None], stage.init(None, None, 0.0))  # one lane
    meas = ctl.AxisMeasurement(jnp.zeros((2, 1)), jnp.zeros((2, 1)))

    def one(state, x):
        bus, state = stage.step({"meas": meas._replace(rate=jnp.full((2, 1), x))}, state)
        return state, bus["meas"].rate[0, 0]

    impulse = np.zeros(n, np.float32)
    impulse[0] = 1.0
    _, h = jax.lax.scan(one, state, jnp.asarray(impulse))
    np.testing.assert_allclose(np.asarray(h), scipy.signal.lfilter(bs, as_, impulse), atol=1e-6)
    f = np.fft.rfftfreq(n, DT)
    band = (f >= 0.5) & (f <= 400.0)
    H = np.fft.rfft(np.asarray(h, np.float64))[band]
    _, ref = scipy.signal.freqz(bs, as_, worN=f[band], fs=1.0 / DT)
    np.testing.assert_allclose(np.abs(H), np.abs(ref), atol=1e-5)
    np.testing.assert_allclose(np.angle(H / ref), 0.0, atol=1e-4)
    _, hc = scipy.signal.freqz(bs, as_, worN=[cutoff], fs=1.0 / DT)
    assert abs(20 * np.log10(abs(hc[0])) + 3.0103) < 1e-6  # -3 dB exactly: pre-warped


def test_gyro_lowpass_filters_only_the_rates_the_laws_see():
    """On the realistic loop with gyro_cutoff set, the recorded rates the law saw are the
    low-passed gyro (smoother: smaller step-to-step variation), the angle estimate is the one
    of the loop without the low-pass (the estimator integrates the raw gyro) until the laws'
    torques differ, i.e. at the first step bit for bit. On the simple loop, whose gyro
    (rotors_simulator's) is noisy enough for its white noise to dominate the step-to-step
    change of the rates (the ICM-20602's is 5x quieter, below the path's own rate changes)."""
    sc = load_scenario("paper_realistic_complementary").replace(duration=0.5, burn_in=0.0)
    lp = sc.replace(loop=dataclasses.replace(sc.loop, gyro_cutoff=30.0))
    key = realisation_keys(0, 0, np.arange(1))[0]
    gains = ctl.default_gains("pid")
    raw = jax.jit(make_rollout(sc, "pid", record_every=1))(gains, key, sc.intensity).trajectory
    low = jax.jit(make_rollout(lp, "pid", record_every=1))(gains, key, sc.intensity).trajectory
    assert float(low.meas_angle[0, 0]) == float(raw.meas_angle[0, 0])
    tv = lambda r: float(np.mean(np.abs(np.diff(np.asarray(r.meas_rate), axis=0))))  # noqa: E731
    assert tv(low) < 0.2 * tv(raw)  # the per-step gyro noise is gone above 30 Hz


def test_complementary_filter_unbiased_at_rest():
    params = ZERO._replace(gyro_noise_density=3.3937e-4, accel_noise_density=4e-3)
    angles = (0.1, -0.05)
    gyro, accel = _imu_record(params, 32, 8000, angles=angles)
    cf = make_complementary_filter(0.5, DT)
    s = _lanes_init(cf, jax.random.split(jax.random.key(0), 32))

    def body(s, ga):
        bus, s = cf.step({"gyro": ga[0], "accel": ga[1]}, s)
        return s, bus["meas"].angle

    _, est = jax.lax.scan(
        body, s, (jnp.asarray(gyro, jnp.float32), jnp.asarray(accel, jnp.float32))
    )
    tail = np.asarray(est[6000:], np.float64)  # after 12 time constants (e^-12 of the start)
    lane_mean = tail.mean(axis=0)  # (2, 32)
    err = lane_mean - np.array(angles)[:, None]
    se = lane_mean.std(axis=1, ddof=1) / np.sqrt(32)
    assert np.all(np.abs(err.mean(axis=1)) < 5 * se + 1e-6), (err.mean(axis=1), se)


# ---------------------------------------------------------------------------- the loop


# sigma_w of MIL-F-8785C light turbulence [m/s]: the paper scenario's own, inside the Taylor
# limit of its 5.39 m/s mean wind (docs/gusts.md)
LIGHT = 0.77


@pytest.fixture(scope="module")
def short():
    # no burn-in: the records start at the first control step (the delay check below)
    return load_scenario("paper").replace(duration=0.3, burn_in=0.0)


@pytest.fixture(scope="module")
def realistic(short):
    return short.replace(loop=realism.preset("realistic"))


def test_ideal_preset_is_the_idealised_loop(short):
    data = load_toml(resolve_path("paper", "scenarios"))
    data["scenario"]["loop"] = "ideal"
    sc = scenario_from_dict(data, "paper+ideal").replace(duration=short.duration, burn_in=0.0)
    assert sc.loop.is_ideal
    keys = realisation_keys(0, 0, np.arange(4))
    g = ctl.default_gains("smc")
    a = jax.jit(make_batch_rollout(short, "smc"))(g, keys, LIGHT)
    b = jax.jit(make_batch_rollout(sc, "smc"))(g, keys, LIGHT)
    for k in a._fields:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert float(np.max(a.rate_limit_roll)) == 0.0


def test_records_what_the_controller_saw_and_what_was_applied(short, realistic):
    key = realisation_keys(0, 0, np.arange(1))[0]
    g = ctl.default_gains("smc")
    ideal = jax.jit(make_rollout(short, "smc", record_every=1))(g, key, LIGHT).trajectory
    real = jax.jit(make_rollout(realistic, "smc", record_every=1))(g, key, LIGHT).trajectory
    np.testing.assert_array_equal(ideal.meas_angle, ideal.state[:, 6:8])
    np.testing.assert_array_equal(ideal.meas_rate, ideal.state[:, 9:11])
    np.testing.assert_array_equal(ideal.torque, ideal.torque_cmd)
    assert np.all(np.isfinite(real.meas_angle)) and np.all(np.isfinite(real.torque))
    assert not np.allclose(real.meas_rate, real.state[:, 9:11])  # gyro noise and bias
    assert not np.allclose(real.torque, real.torque_cmd)  # servo lag and delay
    # the gusts do not depend on the loop: the sensor noise has its own stream
    np.testing.assert_array_equal(ideal.wind, real.wind)
    # delay of 2 periods: nothing reaches the plant in the first two steps but trim
    np.testing.assert_array_equal(real.torque[:2], 0.0)


def test_realistic_loop_every_controller_runs_and_is_order_independent(realistic):
    keys = realisation_keys(0, 0, np.arange(64))
    perm = np.random.default_rng(0).permutation(64)
    for name in ctl.CONTROLLERS:
        f = jax.jit(make_batch_rollout(realistic, name))
        g = ctl.default_gains(name, realistic.settings_for(name).get("form"))
        m = f(g, keys, LIGHT)
        assert not np.any(m.failed), name
        mp = f(g, keys[perm], LIGHT)
        np.testing.assert_array_equal(
            np.asarray(mp.l2_error_roll), np.asarray(m.l2_error_roll)[perm]
        )


def test_gradients_flow_through_lags_and_filter(realistic):
    keys = realisation_keys(0, 0, np.arange(4))
    batch = make_batch_rollout(realistic, "pd")
    g0 = ctl.default_gains("pd")

    def loss(scale):
        g = jax.tree.map(lambda a: a * scale, g0)
        m = batch(g, keys, LIGHT)
        return jnp.mean(m.l2_error_roll + m.l2_error_pitch)

    grad = float(jax.jit(jax.grad(loss))(1.0))
    h = 1e-2
    fd = (float(jax.jit(loss)(1.0 + h)) - float(jax.jit(loss)(1.0 - h))) / (2 * h)
    assert np.isfinite(grad) and grad != 0.0
    # central difference of a smooth float32 loss: O(h^2) truncation plus rounding / h
    assert abs(grad - fd) < 0.05 * abs(fd) + 1e-3, (grad, fd)


def test_spreads_draw_per_realisation_the_same_for_every_controller():
    spec = realism.preset("realistic")
    spec = realism.LoopSpec(**{**spec.__dict__, "spreads": (("servo_tau", 0.2),)})
    draw = realism.spread_draw(spec)
    keys = realisation_keys(0, 0, np.arange(8))
    taus = np.array([float(draw(k, "servo_tau", 0.028)) for k in keys])
    assert np.unique(taus).size == 8 and np.all(taus > 0)
    again = np.array([float(draw(k, "servo_tau", 0.028)) for k in keys])
    np.testing.assert_array_equal(taus, again)
    assert float(draw(keys[0], "rotor_tau_up", 0.1)) == 0.1  # no spread: nominal


@pytest.mark.parametrize(
    "tables, key",
    [
        ({"actuators": {"servo_lag": 0.1}}, "actuators.servo_lag"),
        ({"actuators": {"servo_tau_spread": 0.5}}, "actuators.servo_tau_spread"),
        ({"sensors": {"enabled": True}}, "estimator.kind"),
        ({"scenario": {"loop": "fancy"}}, "scenario.loop"),
        ({"delay": {"steps": -1}}, "delay.steps"),
        ({"actuators": {"servo_tau": 0.0}}, "actuators.servo_tau"),
        ({"estimator": {"gyro_cutoff": 30.0}}, "estimator.gyro_cutoff"),  # no gyro: refused
        (
            {"scenario": {"loop": "realistic"}, "estimator": {"gyro_cutoff": 500.0}},
            "estimator.gyro_cutoff",
        ),  # at Nyquist of the 1 kHz loop
        (
            {"scenario": {"loop": "realistic"}, "estimator": {"gyro_cutoff": -1.0}},
            "estimator.gyro_cutoff",
        ),
        ({"actuators": {"pwm_rate": 50.0}}, "actuators.pwm_rate"),  # no servo: refused
        (
            {"scenario": {"loop": "realistic"}, "actuators": {"pwm_rate": 400.0}},
            "actuators.pwm_rate",
        ),  # not a whole number of 1 ms periods
        (
            {"scenario": {"loop": "realistic"}, "actuators": {"servo_deadband": 1000.0}},
            "actuators.servo_deadband",
        ),  # the whole span
        (
            {"scenario": {"loop": "realistic"}, "actuators": {"servo_deadband": -1.0}},
            "actuators.servo_deadband",
        ),
        (
            {
                "scenario": {"loop": "realistic"},
                "estimator": {"kind": "mahony"},
                "position": {"rate": 400.0},
            },
            "position.rate",
        ),  # not a whole number of periods
        (
            {
                "scenario": {"loop": "realistic"},
                "estimator": {"kind": "mahony"},
                "position": {"accel_cutoff": 50.0},
            },
            "position.accel_cutoff",
        ),  # at Nyquist
        ({"scenario": {"loop": "realistic"}, "position": {"latency": -1}}, "position.latency"),
        (
            {"scenario": {"loop": "realistic"}, "estimator": {"kind": "ekf", "accel_sigma": 0.0}},
            "estimator.accel_sigma",
        ),  # a zero measurement noise: the filter would trust the accelerometer exactly
        (
            {"scenario": {"loop": "realistic"}, "estimator": {"kind": "kalman"}},
            "estimator.kind",
        ),
        ({"scenario": {"loop": "realistic"}, "position": {"fix_rate": 1}}, "position.fix_rate"),
    ],
)
def test_bad_loop_tables_name_the_key(tables, key):
    data = load_toml(resolve_path("paper", "scenarios"))
    for t, v in tables.items():
        data.setdefault(t, {}).update(v)
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data, "x.toml")
    assert err.value.key == key, str(err.value)


def test_paper_realistic_scenario_is_the_realistic_preset():
    """paper_realistic is the paper scenario with the preset's loop and the outer-loop integral;
    paper_realistic_complementary is the simple loop: the same servos, rotor lag and delay with
    rotors_simulator's IMU uncalibrated, the complementary filter and the PD outer loop on the
    true position, written here independently of the preset."""
    sc = load_scenario("paper_realistic")
    assert sc.loop == realism.preset("realistic")
    assert (sc.outer_loop.ki, load_scenario("paper").outer_loop.ki) == (0.5, 0.0)
    paper = load_scenario("paper")
    assert sc.replace(loop=paper.loop, outer_loop=paper.outer_loop, name=paper.name,
                      description=paper.description, source=paper.source) == paper  # fmt: skip
    simple = load_scenario("paper_realistic_complementary")
    sitl = {f: realism.IMU_PRESETS["rotors_simulator"][f] for f in ImuParams._fields[:6]}
    assert simple.loop == realism.LoopSpec(
        preset="realistic", actuators=True, sensors=True, **sitl, estimator="complementary",
        time_constant=0.5, delay_steps=2,
    )  # fmt: skip
    assert simple.replace(loop=paper.loop, name=paper.name, description=paper.description,
                          source=paper.source) == paper  # fmt: skip


# ------------------------------------------------------------ Mahony's filter and mocap


def _mahony_run(gyro, accel, acc_lin, gains, n, dt):
    """n steps of mahony_update on constant inputs (one lane), from level with zero bias."""
    from coaxjax.estimators import MahonyState, mahony_update

    s0 = MahonyState(jnp.array([1.0, 0.0, 0.0, 0.0])[:, None], jnp.zeros((3, 1)))
    args = [jnp.asarray(v, jnp.float32)[:, None] for v in (gyro, accel, acc_lin)]

    def body(s, _):
        s, rates = mahony_update(s, *args, jnp.zeros(1), gains, dt)
        return s, None

    s, _ = jax.lax.scan(body, s0, None, length=n)
    return s


def test_mahony_estimates_a_constant_gyro_bias_at_rest():
    """At rest, level, with a constant gyro bias b on every axis: the bias integral converges
    to -b (PX4's sign: rates = gyro + bias) and the attitude stays level. Gains with
    k_I = w_acc w_bias = 1 / s^2, k_P = 2 / s (critically damped, settles in about 6 s; the
    yaw axis the same through the heading measurement)."""
    from coaxjax.estimators import quaternion_euler

    b = np.array([0.01, -0.02, 0.015])
    # heading weight 2 / s too: the yaw-rate bias is observable through the heading only
    s = _mahony_run(b, [0.0, 0.0, 9.81], [0.0, 0.0, 0.0], (2.0, 2.0, 0.5, 0.05), 6000, 5e-3)
    np.testing.assert_allclose(np.asarray(s.bias[:, 0]), -b, rtol=1e-3, atol=1e-5)
    roll, pitch, _ = quaternion_euler(s.q)
    assert abs(float(roll[0])) < 1e-5 and abs(float(pitch[0])) < 1e-5


@pytest.mark.parametrize("known", [True, False])
def test_mahony_removes_the_known_linear_acceleration(known):
    """Level flight accelerating at a = 1 m/s^2 along x: the accelerometer reads
    f = (a, 0, g). Given the linear acceleration the estimate stays level; without it, it
    settles at the tilt the accelerometer suggests, pitch = -atan(a / g) (what the
    complementary filter reads, `accel_tilt`)."""
    from coaxjax.estimators import quaternion_euler

    f = [1.0, 0.0, 9.81]
    s = _mahony_run([0.0, 0.0, 0.0], f, [1.0, 0.0, 0.0] if known else [0.0, 0.0, 0.0],
                    (2.0, 0.1, 0.0, 0.05), 4000, 5e-3)  # fmt: skip
    _, pitch, _ = quaternion_euler(s.q)
    want = 0.0 if known else float(accel_tilt(jnp.asarray(f)[:, None])[1, 0])
    assert want == pytest.approx(0.0 if known else -np.arctan(1.0 / 9.81), rel=1e-4, abs=1e-7)
    assert float(pitch[0]) == pytest.approx(want, rel=1e-3, abs=1e-5)


def test_position_fixes_are_held_delayed_and_differenced():
    """Without noise, on a truth moving at constant acceleration: a fix every m periods held
    until the next, arriving `latency` fixes late; the velocity is the difference of fixes
    over the fix period, the acceleration that of velocities through the low-pass, which
    settles to the true acceleration."""
    from coaxjax.sensors import PositionParams, make_position_sensor

    m, latency, acc = 10, 1, 0.5
    p = PositionParams(100.0, 0.0, 0.0, latency, 5.0)
    stage = make_position_sensor(p, DT, np.zeros(3), np.zeros(3))
    s = _lanes_init(stage, jax.random.split(jax.random.key(0), 1))

    def body(s, k):  # one compiled scan: the stage as the loop runs it
        t = k.astype(jnp.float32) * DT
        x = jnp.zeros((12, 1)).at[0, 0].set(0.5 * acc * t * t).at[3, 0].set(acc * t)
        bus, s = stage.step({"k": k, "x": x}, s)
        return s, jnp.stack([bus["pos_meas"][0, 0], bus["vel_meas"][0, 0], bus["acc_meas"][0, 0]])

    k = np.arange(400)
    out = np.asarray(jax.jit(lambda s: jax.lax.scan(body, s, jnp.asarray(k, jnp.int32))[1])(s))
    fix_k = (k // m - latency) * m  # the fix that has arrived: taken `latency` fixes earlier
    seen = fix_k >= 0
    np.testing.assert_allclose(out[seen, 0], 0.5 * acc * (fix_k[seen] * DT) ** 2, rtol=1e-5)
    T = m * DT
    later = fix_k >= m  # a velocity needs two fixes: (p(t) - p(t - T)) / T = a (t - T / 2)
    np.testing.assert_allclose(out[later, 1], acc * (fix_k[later] * DT - T / 2), rtol=1e-4)
    assert out[-1, 2] == pytest.approx(acc, rel=1e-3)  # the low-pass has settled


@pytest.mark.parametrize("kind", ["mahony", "ekf"])
def test_attitude_filter_loop_flies_and_its_streams_leave_the_imu_alone(kind, realistic):
    """kind = mahony or ekf on the realistic loop: the IMU's roll/pitch gyro and accelerometer
    draws are those of the complementary loop bit for bit (the yaw axis and the position
    system have streams of their own), the metrics are finite, and the estimate is not the
    truth."""
    sc = realistic.replace(loop=dataclasses.replace(realistic.loop, estimator=kind))
    key = realisation_keys(0, 0, np.arange(1))[0]
    g = ctl.default_gains("pid")
    est = jax.jit(make_rollout(sc, "pid", record_every=1))(g, key, LIGHT).trajectory
    assert np.all(np.isfinite(est.meas_angle)) and np.all(np.isfinite(est.state))
    assert not np.allclose(est.meas_angle, est.state[:, 6:8])
    # the IMU's draws: the sensing chains of both loops, stepped on the same state
    from coaxjax.loop import chain

    keys = realisation_keys(0, 0, np.arange(3))
    x = jnp.zeros((12, 3)).at[2].set(1.0).at[9].set(0.1)
    buses = []
    for spec in (realistic.loop, sc.loop):
        stages = chain(*realism.sensing_stages(spec, realistic.vehicle, DT, np.zeros(3), 0.01))
        st = _lanes_init(stages, keys)
        st = stages.block(st)
        bus = {"k": jnp.int32(7), "x": x, "trig": angle_trig(x)}
        buses.append(stages.step(bus, st)[0])
    for k in ("gyro", "accel"):
        np.testing.assert_array_equal(buses[0][k], buses[1][k], err_msg=k)
