"""The navigation filter (coaxjax.navigation): its steady-state gain against python-control's
Kalman estimator design, exact tracking of a known acceleration with delayed fixes, and the
outer loop flying on it."""

import dataclasses

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coaxjax import controllers as ctl
from coaxjax.config import ConfigError, load_scenario, load_toml, resolve_path, scenario_from_dict
from coaxjax.navigation import make_navigation, steady_state_gain
from coaxjax.rollout import make_batch_rollout, realisation_keys

G = 9.81
DT = 1e-3


@pytest.mark.parametrize("q, r, T, tau", [(0.5, 5e-4, 0.01, 0.01), (0.05, 0.02, 0.1, 0.0)])
def test_gain_is_the_kalman_gain_of_python_control(q, r, T, tau):
    """control.dlqe designs the predictor x(n+1) = A x(n) + L (y - C x): L = A K, with K the
    filtered-form gain the filter uses, for the white-acceleration model and the delayed
    fix C = [1, -tau] of the docstring."""
    A = np.array([[1.0, T], [0.0, 1.0]])
    Q = q**2 * np.array([[T**3 / 3.0, T**2 / 2.0], [T**2 / 2.0, T]])
    L, _, _ = control.dlqe(A, np.eye(2), np.array([[1.0, -tau]]), Q, np.array([[r * r]]))
    np.testing.assert_allclose(steady_state_gain(q, r, T, tau), np.linalg.solve(A, L).ravel(),
                               rtol=1e-9)  # fmt: skip


@pytest.mark.parametrize("q", [0.1, 0.5, 2.0, 10.0])
def test_the_delayed_fix_filter_is_stable_for_every_noise_setting(q):
    """The correction's error dynamics, (I - K H) A with H = [1, -tau], have their
    eigenvalues inside the unit circle (the Kalman gain of the delayed fix's own model)."""
    T = tau = 0.01
    K = np.array(steady_state_gain(q, 5e-4, T, tau))[:, None]
    M = (np.eye(2) - K @ np.array([[1.0, -tau]])) @ np.array([[1.0, T], [0.0, 1.0]])
    assert np.max(np.abs(np.linalg.eigvals(M))) < 1.0
    # the gain designed without the delay (H = [1, 0]) under the same delayed innovation:
    # unstable once the filter trusts its fixes this much (what the delay in H fixes)
    K0 = np.array(steady_state_gain(q, 5e-4, T, 0.0))[:, None]
    M0 = (np.eye(2) - K0 @ np.array([[1.0, -tau]])) @ np.array([[1.0, T], [0.0, 1.0]])
    assert (np.max(np.abs(np.linalg.eigvals(M0))) > 1.0) == (q >= 2.0)


def test_tracks_a_known_acceleration_from_delayed_fixes():
    """A tilted, yawed body accelerating at a constant a (inertial) from rest, noise-free:
    the accelerometer reads R^T (a + g e_z), the fixes (every 10 periods) arrive one fix late
    and are held. Started 0.3 m and 0.2 m/s off, the estimate converges to the truth: within
    1e-4 m and 1e-3 m/s after 3 s (what is left is the latency's a tau^2 / 2 = 2.5e-5 m)."""
    from scipy.spatial.transform import Rotation

    frame, latency, n = 10, 1, 3000
    a = np.array([0.5, -0.3, 0.2])
    rot = Rotation.from_euler("ZYX", [0.4, -0.1, 0.15])
    x, y, z, w = rot.as_quat()
    q_hat = jnp.asarray([w, x, y, z], jnp.float32)[:, None]
    f = jnp.asarray(rot.inv().apply(a + [0.0, 0.0, G]), jnp.float32)[:, None]
    stage = make_navigation(0.5, 5e-4, latency, frame, G, DT, [0.3, 0.0, 0.0], [0.0, 0.2, 0.0])
    s0 = jax.vmap(stage.init, in_axes=(None, 0, None), out_axes=-1)(
        None, jax.random.split(jax.random.key(0), 1), 0.0)  # fmt: skip
    t = np.arange(n) * DT
    fix_k = np.maximum((np.arange(n) // frame - latency) * frame, 0)  # the fix on the bus
    z = 0.5 * a * (fix_k * DT)[:, None] ** 2

    def body(s, xs):
        k, zk = xs
        bus = {"k": k, "q_hat": q_hat, "accel": f, "pos_meas": zk[:, None]}
        bus, s = stage.step(bus, s)
        return s, None

    xs = (jnp.arange(n, dtype=jnp.int32), jnp.asarray(z, jnp.float32))
    s = jax.jit(lambda s, xs: jax.lax.scan(body, s, xs)[0])(s0, xs)
    # step k's accelerometer is the mean acceleration over the period ending at t_k (the
    # IMU's (v_k - v_(k-1)) / dt): the state after step k is the estimate at t_k
    t_end = t[-1]
    np.testing.assert_allclose(np.asarray(s.pos[:, 0]), 0.5 * a * t_end**2, atol=1e-4)
    np.testing.assert_allclose(np.asarray(s.vel[:, 0]), a * t_end, atol=1e-3)


def test_the_outer_loop_flies_on_the_navigation_estimate():
    """navigation.enabled on the EKF loop: the metrics are finite and differ from those of
    the same loop on the true position (the outer loop reads the estimate); the metrics' own
    position error stays the true one (the same to within 1 cm over this 1 s start, the
    filter's own start-up included: the estimate is that good)."""
    sc = load_scenario("paper_realistic_ekf").replace(duration=0.5, burn_in=0.5)
    keys = realisation_keys(0, 0, np.arange(2))
    out = {}
    for nav in (False, True):
        s = sc.replace(loop=dataclasses.replace(sc.loop, navigation=nav))
        m = jax.jit(make_batch_rollout(s, "pid"))(ctl.default_gains("pid"), keys, 0.77)
        out[nav] = np.asarray(m.rms_position_error)
    assert np.all(np.isfinite(out[True]))
    assert not np.array_equal(out[True], out[False])
    np.testing.assert_allclose(out[True], out[False], atol=1e-2)


def test_navigation_needs_an_attitude_filter():
    data = load_toml(resolve_path("paper", "scenarios"))
    data["scenario"]["loop"] = "realistic"
    data["estimator"] = {"kind": "complementary"}  # it has no quaternion
    data["navigation"] = {"enabled": True}
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data, "x.toml")
    assert err.value.key == "navigation.enabled"
