"""The closed loop (paper sections 3-4): every controller follows the path, none fails under
the paper scenario's Dryden turbulence, divergence is flagged per realisation, and the
streaming metrics (54)-(55) agree with an independent computation from the stored trajectory."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coaxjax import controllers as ctl
from coaxjax.config import load_scenario
from coaxjax.gusts import resolve_intensity
from coaxjax.metrics import RAD2DEG
from coaxjax.rollout import make_batch_rollout, make_rollout, realisation_keys

NAMES = list(ctl.CONTROLLERS)
N = 4


@pytest.fixture(scope="module")
def scenario():
    # the paper scenario's turbulence (swept at its 5.39 m/s, burn-in kept) without the mean
    # wind itself, whose drag offsets the position by D W / (m kp) = 0.9 m (tests/test_wind.py)
    return load_scenario("paper").replace(duration=10.0, mean_wind=(0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def batches(scenario):
    return {n: jax.jit(make_batch_rollout(scenario, n)) for n in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_follows_path_calm_and_survives_dryden(name, scenario, batches):
    keys = realisation_keys(0, 0, np.arange(N))
    gains = ctl.default_gains(name, scenario.settings_for(name).get("form"))  # the form's gains
    calm = batches[name](gains, keys, 0.0)
    assert not np.any(calm.failed)
    # The path (18)-(19) moves at up to a_* w pi/2 = 0.47 m/s; a 1 rad/s position loop lags
    # it by centimetres. 0.15 m is a loose bound for "follows" that a broken law cannot meet.
    assert np.all(calm.rms_position_error < 0.15), calm.rms_position_error
    assert np.all(calm.l2_error_roll < 2.0) and np.all(calm.l2_error_pitch < 2.0)
    light = resolve_intensity(scenario.gust, "light")  # the scenario's own (Taylor-valid)
    gust = batches[name](gains, keys, light)
    assert not np.any(gust.failed), name
    assert np.all(np.isfinite(gust.l2_error_roll))


def test_divergence_flagged_and_isolated(scenario):
    batch = jax.jit(make_batch_rollout(scenario, "pd", gains_axis=0))
    good = ctl.default_gains("pd")
    bad = jax.tree.map(lambda g: -10.0 * g, good)  # negative PD gains: unstable
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), good, bad)
    keys = realisation_keys(0, 0, np.arange(2))
    m = batch(both, keys, 1.0)
    assert not bool(m.failed[0]) and bool(m.failed[1])
    # a failure in the burn-in counts, at its (negative) time
    assert -scenario.burn_in < float(m.failure_time[1]) < scenario.duration
    # the failed lane's state is frozen (nothing non-finite propagates to its neighbour) and
    # its metrics are reported as NaN (finalize_metrics); the healthy lane's are finite
    assert np.isfinite(float(m.l2_error_roll[0])) and np.isnan(float(m.l2_error_roll[1]))
    # the same batch shape with a healthy neighbour gives the healthy lane bit for bit
    pair = jax.tree.map(lambda a: jnp.stack([a, a]), good)
    alone = batch(pair, keys, 1.0)
    assert float(alone.l2_error_roll[0]) == float(m.l2_error_roll[0])
    assert not np.any(alone.failed)


def test_metrics_match_trapezoid_on_the_trajectory(scenario):
    sc = scenario.replace(duration=4.0, t0=1.0)
    run = jax.jit(make_rollout(sc, "pid", record_every=1))
    out = run(ctl.default_gains("pid"), realisation_keys(0, 0, np.arange(1))[0], 1.0)
    tr = out.trajectory
    t = np.asarray(tr.t)
    win = t >= sc.t0 - 1e-9
    e = (np.asarray(tr.att_ref) - np.asarray(tr.state)[:, 6:8])[win]
    u = np.asarray(tr.torque)[win, :2]
    tt = t[win]
    span = sc.duration - sc.t0
    # trapezoid on the samples (plus the held last value to T) vs the scan's rectangle sums:
    # the difference is O(dt) times the variation of e^2, below 1e-3 relative at dt = 1 ms.
    e2 = np.trapezoid(e**2, tt, axis=0) + e[-1] ** 2 * sc.control_dt
    l2e = np.sqrt(e2 / span) * RAD2DEG
    np.testing.assert_allclose([out.metrics.l2_error_roll, out.metrics.l2_error_pitch], l2e,
                               rtol=2e-3)  # fmt: skip
    # The effort is piecewise constant: the left-rectangle sum is exact.
    l2u = np.sqrt(np.sum(u**2, axis=0) * sc.control_dt / span)
    np.testing.assert_allclose([out.metrics.l2_effort_roll, out.metrics.l2_effort_pitch], l2u,
                               rtol=1e-4)  # fmt: skip
    pe = np.asarray(tr.pos_ref) - np.asarray(tr.state)[:, 0:3]
    rms = np.sqrt(np.sum(np.sum(pe[win] ** 2, axis=1)) * sc.control_dt / span)
    np.testing.assert_allclose(out.metrics.rms_position_error, rms, rtol=1e-4)
    maxe = np.max(np.abs(e), axis=0) * RAD2DEG
    np.testing.assert_allclose([out.metrics.max_error_roll, out.metrics.max_error_pitch], maxe,
                               rtol=1e-5)  # fmt: skip
    # clearance metrics (docs/closed_loop.md): the largest true |phi|, |theta| in the window, and
    # min_t min(1 - max(|phi|, |theta|) / limit, 1 - |p_d - p| / limit) over the whole flight,
    # burn-in included (recorded from t = 0: at most the window's value here)
    att = np.max(np.abs(np.asarray(tr.state)[win, 6:8])) * RAD2DEG
    np.testing.assert_allclose(out.metrics.max_attitude, att, rtol=1e-5)  # float32 deg scaling

    def margin_of(tr, mask):
        att_t = np.max(np.abs(np.asarray(tr.state)[mask, 6:8]), axis=1) * RAD2DEG
        pos_t = np.linalg.norm(
            (np.asarray(tr.pos_ref) - np.asarray(tr.state)[:, 0:3])[mask], axis=1
        )
        lim = np.minimum(1.0 - att_t / sc.max_attitude_deg, 1.0 - pos_t / sc.max_position_error)
        return np.min(lim)

    assert float(out.metrics.failure_margin) <= margin_of(tr, win) * (1 + 1e-6)
    assert 0.0 < float(out.metrics.failure_margin) < 1.0
    # without a burn-in the recording is the whole flight: the margin is its minimum, [0, t0)
    # outside the window included
    flight = jax.jit(make_rollout(sc.with_burn_in(0.0, "test", ""), "pid", record_every=1))
    out0 = flight(ctl.default_gains("pid"), realisation_keys(0, 0, np.arange(1))[0], 1.0)
    every = np.ones(len(np.asarray(out0.trajectory.t)), bool)
    np.testing.assert_allclose(out0.metrics.failure_margin, margin_of(out0.trajectory, every),
                               rtol=1e-5)  # fmt: skip
    # dynamic effort: the population standard deviation of the window's torque samples (the
    # scan sums u - u(t0) in float32: 3000 samples, worst-case relative rounding 3000 x 6e-8 =
    # 1.8e-4 on each sum, so 5e-4 on the difference of mean square and squared mean)
    dyn = np.std(u.astype(np.float64), axis=0)
    np.testing.assert_allclose([out.metrics.dynamic_effort_roll, out.metrics.dynamic_effort_pitch],
                               dyn, rtol=5e-4)  # fmt: skip
    assert np.all(dyn < l2u) and np.all(dyn > 0.0)
    # the ideal loop: the law sees the true state, so there is no estimation error and the
    # control error is the tracking error, bit for bit
    assert float(out.metrics.estimation_error_roll) == 0.0
    assert float(out.metrics.control_error_pitch) == float(out.metrics.l2_error_pitch)


def test_estimation_and_control_errors_on_the_realistic_loop():
    """The split at the estimate (metrics module docstring) against the recorded trajectory:
    estimation_error = L2[meas - x], control_error = L2[ref - meas] over the window's samples,
    the left-rectangle sums of the scan (float32 sums of 2000 samples: worst-case relative
    rounding 2000 x 6e-8 = 1.2e-4)."""
    sc = load_scenario("paper_realistic_complementary").replace(duration=2.0, burn_in=0.0)
    run = jax.jit(make_rollout(sc, "pid", record_every=1))
    out = run(ctl.default_gains("pid"), realisation_keys(0, 0, np.arange(1))[0], sc.intensity)
    tr = out.trajectory
    x = np.asarray(tr.state, np.float64)[:, 6:8]
    seen = np.asarray(tr.meas_angle, np.float64)
    ref = np.asarray(tr.att_ref, np.float64)
    l2 = lambda e: np.sqrt(np.mean(e**2, axis=0)) * RAD2DEG  # noqa: E731
    m = out.metrics
    np.testing.assert_allclose([m.estimation_error_roll, m.estimation_error_pitch], l2(seen - x),
                               rtol=2e-4)  # fmt: skip
    np.testing.assert_allclose([m.control_error_roll, m.control_error_pitch], l2(ref - seen),
                               rtol=2e-4)  # fmt: skip
    np.testing.assert_allclose([m.l2_error_roll, m.l2_error_pitch], l2(ref - x), rtol=2e-4)
    # the complementary filter reads the path acceleration as tilt: the estimate is off by
    # far more than the law's tracking of it (docs/closed_loop.md, "The simple loop")
    assert float(m.estimation_error_pitch) > 2.0 * float(m.control_error_pitch)


def test_clearance_metrics_leave_the_other_metrics_bit_identical(monkeypatch):
    """Accumulating the true attitude (max_attitude, failure_margin) changes no other metric by a
    single bit: the same rollout with the attitude left out of update_metrics (its value then
    stays 0) gives every other metric bit for bit (realistic loop, every stage on, SMC's sign)."""
    from coaxjax import metrics, rollout

    sc = load_scenario("paper_realistic").replace(duration=0.3, burn_in=0.0)
    keys = realisation_keys(1, 0, np.arange(8))
    for name in ("smc",):
        gains = ctl.default_gains(name, sc.settings_for(name).get("form"))
        with_att = jax.jit(make_batch_rollout(sc, name))(gains, keys, sc.intensity)
        with monkeypatch.context() as mp:
            drop = lambda *a, attitude=None, **k: metrics.update_metrics(*a, **k)  # noqa: E731
            mp.setattr(rollout, "update_metrics", drop)
            without = jax.jit(make_batch_rollout(sc, name))(gains, keys, sc.intensity)
        assert np.all(np.asarray(without.max_attitude) == 0.0)  # really left out
        assert np.all(np.asarray(with_att.max_attitude) > 0.0)
        for k in metrics.METRIC_KEYS:
            if k not in ("max_attitude", "failure_margin"):
                a, b = np.asarray(getattr(with_att, k)), np.asarray(getattr(without, k))
                np.testing.assert_array_equal(a, b, err_msg=f"{name} {k}")


def test_one_realisation_rollout_equals_its_lane_in_the_batch(scenario):
    """make_rollout is the lane loop with one lane: the same realisation gives the same
    metrics in a batch of 64 (vectorised code) and alone, per-lane vehicles and gains included."""
    sc = scenario.replace(duration=1.0)
    keys = realisation_keys(3, 1, np.arange(64))
    gains = ctl.default_gains("pid")
    masses = jnp.linspace(0.9, 1.1, 64) * sc.vehicle.mass
    vehicles = jax.vmap(lambda m: sc.vehicle.replace(mass=m))(masses)
    batch = jax.jit(make_batch_rollout(sc, "pid"))(gains, keys, 2.0, vehicles)
    per_lane = jax.tree.map(lambda g: jnp.broadcast_to(g, (64, 2)), gains)
    mapped = jax.jit(make_batch_rollout(sc, "pid", gains_axis=0))(per_lane, keys, 2.0, vehicles)
    one = jax.jit(make_rollout(sc, "pid"))
    # only float32 rounding separates the scalar and vectorised code paths (and gains held as
    # constants or as per-lane arrays): PID is smooth, so that stays at rounding level. The
    # sign-based laws amplify rounding (docs/performance.md), so they are not compared here.
    fields = ("l2_error_roll", "l2_effort_pitch", "rms_position_error", "chattering_roll")
    for i in (0, 37):
        alone = one(gains, keys[i], 2.0, sc.vehicle.replace(mass=masses[i]))
        assert alone.final_state.shape == (12,)
        for f in fields:
            want = getattr(batch, f)[i]
            np.testing.assert_allclose(getattr(alone.metrics, f), want, rtol=2e-5, err_msg=f)
    for f in fields:
        np.testing.assert_allclose(getattr(mapped, f), getattr(batch, f), rtol=2e-5, err_msg=f)


def test_large_batches_run_in_passes_with_the_same_numbers(scenario, monkeypatch):
    """N > LANE_CHUNK runs as sequential passes of at most LANE_CHUNK lanes (cache-sized):
    a realisation's metrics are bit for bit those of one pass over a multiple of LANE_BLOCK
    lanes, per-lane gains and vehicles included."""
    from coaxjax import rollout

    sc = scenario.replace(duration=0.2)
    keys = realisation_keys(1, 0, np.arange(320))
    gains = jax.tree.map(lambda g: jnp.broadcast_to(g, (320, 2)), ctl.default_gains("smc"))
    vehicles = jax.vmap(lambda m: sc.vehicle.replace(mass=m))(jnp.linspace(0.3, 0.34, 320))
    whole = jax.jit(make_batch_rollout(sc, "smc", gains_axis=0))(gains, keys, 3.0, vehicles)
    monkeypatch.setattr(rollout, "LANE_CHUNK", 128)
    # 300 lanes -> 3 passes of 128 (the last padded with repeated realisations, dropped)
    first = jax.tree.map(lambda a: a[:300], (gains, keys, vehicles))
    parts = jax.jit(make_batch_rollout(sc, "smc", gains_axis=0))(first[0], first[1], 3.0, first[2])
    assert parts.l2_error_roll.shape == (300,)
    for f in ("l2_error_roll", "l2_effort_pitch", "rms_position_error", "failed"):
        np.testing.assert_array_equal(getattr(parts, f), getattr(whole, f)[:300], err_msg=f)


def test_failed_lanes_report_nan_in_batch_rollout():
    """A failed realisation's metrics are NaN in the raw API (make_batch_rollout), with
    `failed` and `failure_time`; the others are finite. An 8 deg attitude limit is exceeded by
    some of 16 moderate-turbulence realisations of PD within 0.5 s (and not by the others)."""
    import jax
    import numpy as np

    from coaxjax import controllers
    from coaxjax.config import load_scenario
    from coaxjax.metrics import METRIC_KEYS
    from coaxjax.rollout import make_batch_rollout, realisation_keys

    # the 2019 set-up (moderate turbulence, no wind, no burn-in): only the NaN reporting matters
    sc = load_scenario("paper_2019_hover").replace(duration=0.5, max_attitude_deg=8.0)
    run = jax.jit(make_batch_rollout(sc, "pd"))
    m = run(controllers.default_gains("pd"), realisation_keys(0, 0, np.arange(16)), sc.intensity)
    failed = np.asarray(m.failed, bool)
    assert 0 < failed.sum() < failed.size
    for key in METRIC_KEYS:
        if key in ("failed", "failure_time"):
            continue
        v = np.asarray(getattr(m, key))
        assert np.all(np.isnan(v[failed])), key
        assert np.all(np.isfinite(v[~failed])), key
    t_fail = np.asarray(m.failure_time)
    assert np.all((t_fail[failed] > 0) & (t_fail[failed] < sc.duration))
    assert np.all(np.isnan(t_fail[~failed]))


def test_intensity_per_lane_equals_one_batch_per_intensity(scenario, monkeypatch):
    """intensity (N,): one intensity per realisation in one batch gives each realisation the
    numbers of a batch at that intensity alone, bit for bit (each lane's arithmetic is the same;
    lane counts multiples of LANE_BLOCK), also across sequential passes (LANE_CHUNK)."""
    from coaxjax import rollout

    sc = scenario.replace(duration=0.2)
    keys = realisation_keys(2, 0, np.arange(128))
    gains = ctl.default_gains("pd")
    levels = jnp.repeat(jnp.asarray([0.5, 2.0], jnp.float32), 64)
    f = jax.jit(make_batch_rollout(sc, "pd"))
    mixed = f(gains, keys, levels)
    low, high = f(gains, keys[:64], 0.5), f(gains, keys[64:], 2.0)
    monkeypatch.setattr(rollout, "LANE_CHUNK", 64)  # 2 passes of 64 lanes
    passes = jax.jit(make_batch_rollout(sc, "pd"))(gains, keys, levels)
    for name in ("l2_error_roll", "l2_effort_pitch", "rms_position_error"):
        both = np.concatenate([getattr(low, name), getattr(high, name)])
        np.testing.assert_array_equal(getattr(mixed, name), both, err_msg=name)
        np.testing.assert_array_equal(getattr(passes, name), both, err_msg=name)
    assert not np.array_equal(low.l2_error_roll, high.l2_error_roll[:64])


def test_gust_model_override_takes_per_lane_inputs(scenario):
    """gust_model= replaces the scenario's gust and its init receives gust_inputs: the
    scenario's own model fed the keys as inputs reproduces the default batch bit for bit, and a
    model that holds a per-lane constant wind gives the scenario's `constant` gust numbers."""
    from coaxjax.gusts import make_gust
    from coaxjax.gusts.base import GustModel

    sc = scenario.replace(duration=0.2)
    keys = realisation_keys(3, 0, np.arange(64))
    gains = ctl.default_gains("smc")
    own = make_gust(sc.gust, dt=sc.gust_every * sc.control_dt, altitude=sc.path.altitude,
                    **dict(sc.gust_options))  # fmt: skip
    default = jax.jit(make_batch_rollout(sc, "smc"))(gains, keys, 1.0)
    fed = jax.jit(make_batch_rollout(sc, "smc", gust_model=own))(gains, keys, 1.0, None, keys)
    np.testing.assert_array_equal(fed.l2_error_roll, default.l2_error_roll)

    held = GustModel(init=lambda w, intensity: intensity * w, step=lambda w: (w, w))
    direction = jnp.tile(jnp.asarray([[0.0, 1.0, 0.0]]), (64, 1))  # unit wind along +y
    custom = jax.jit(make_batch_rollout(sc, "smc", gust_model=held))
    out = custom(gains, keys, 1.5, None, direction)
    const = sc.with_gust("constant").replace(gust_options=(("direction", (0.0, 1.0, 0.0)),))
    ref = jax.jit(make_batch_rollout(const, "smc"))(gains, keys, 1.5)
    np.testing.assert_allclose(out.l2_error_roll, ref.l2_error_roll, rtol=1e-6)
    with pytest.raises(ValueError, match="gust_inputs"):
        custom(gains, keys, 1.5)
