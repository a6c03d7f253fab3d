"""The seven attitude laws on the decoupled axis model (14)-(17), against references nobody here
wrote: analytic steady states (PD's d / kp, nested saturation's d / (I k1 k2)), python-control's
zero-order-hold discretisation for PD/PID, central finite differences for the gradients, and
the Lyapunov/adaptation argument for the backstepping gust estimate.

Plant: coaxjax.dynamics.axis_derivative for roll and pitch at once (state (2, 2): rows roll,
pitch; columns angle, rate), RK4 at the control period dt = 1 ms, the law sampled and held.
One jitted rollout per controller (module fixture) serves every closed-loop test.
"""

import math

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coaxjax import results
from coaxjax.config import ConfigError
from coaxjax.controllers import (
    CONTROLLERS,
    GAINS,
    AxisMeasurement,
    AxisModel,
    AxisReference,
    abs_pow,
    check_settings,
    default_gains,
    gains_to_dict,
    load_gains,
    make_axis_model,
    make_controller,
    outer_level,
)
from coaxjax.dynamics import axis_derivative
from coaxjax.integrators import rk4_step
from coaxjax.vehicle import VehicleParams

VEH = VehicleParams.default()
DT = 1e-3  # [s] control period (1 kHz)
T_END = 3.0  # [s]
N = int(round(T_END / DT))
T = np.arange(1, N + 1) * DT  # time of the state after each step
NAMES = list(CONTROLLERS)
X0_20 = np.radians([[20.0, 0.0], [-20.0, 0.0]])  # roll +20 deg, pitch -20 deg, at rest
REJECTING = ["pid", "smc", "smc2", "hosm", "adaptive_backstepping"]


def _plant_constants(vehicle=VEH):
    m = make_axis_model(vehicle)
    return m.inertia, m.moment, m.k_star


def make_rollout(ctrl, n_steps=N, dt=DT, vehicle=VEH):
    """f(gains, x0 (2,2), wind (2,), ref_angle, ref_rate, ref_accel (n,2)) -> (xs, taus, states).

    The plant's L_bar / M_bar and k_* are the vehicle's (the same constants the laws use)."""

    def run(gains, x0, wind, ref_angle, ref_rate, ref_accel):
        inertia, moment, k_star = _plant_constants(vehicle)
        field = lambda x, u: axis_derivative(inertia, moment, k_star, x, u, wind)

        def body(carry, ref):
            x, st = carry
            tau, st = ctrl.step(
                gains, st, AxisMeasurement(x[:, 0], x[:, 1]), AxisReference(*ref), dt
            )
            x = rk4_step(field, x, tau, dt)
            return (x, st), (x, tau, st)

        (_, _), (xs, taus, sts) = jax.lax.scan(
            body, (x0, ctrl.init(gains)), (ref_angle, ref_rate, ref_accel), length=n_steps
        )
        return xs, taus, sts

    return run


ZERO_REF = tuple(np.zeros((N, 2), np.float32) for _ in range(3))


@pytest.fixture(scope="module")
def rollouts():
    """name -> jitted 3 s rollout with the default law settings."""
    return {n: jax.jit(make_rollout(make_controller(n, VEH))) for n in NAMES}


def _simulate(run, gains, x0=X0_20, wind=(0.0, 0.0), ref=ZERO_REF):
    xs, taus, sts = run(
        gains, jnp.asarray(x0, jnp.float32), jnp.asarray(wind, jnp.float32), *map(jnp.asarray, ref)
    )
    return np.asarray(xs), np.asarray(taus), sts


# ---------------------------------------------------------------- registry and gains files


def test_registry_names_and_defaults():
    assert NAMES == [
        "pd", "pid", "nested_saturation", "smc", "smc2", "hosm", "adaptive_backstepping",
    ]  # fmt: skip
    assert set(GAINS) == set(NAMES)
    for name in NAMES:
        g = default_gains(name)
        assert isinstance(g, GAINS[name])
        for leaf in g:
            assert leaf.shape == (2,) and leaf.dtype == jnp.float32
            assert np.all(np.asarray(leaf) > 0)


def test_axis_model_from_vehicle():
    m = make_axis_model(VEH)
    np.testing.assert_allclose(m.inertia, [VEH.Ixx, VEH.Iyy], rtol=1e-6)
    np.testing.assert_allclose(m.moment, [VEH.L_bar, VEH.M_bar], rtol=1e-6)
    np.testing.assert_allclose(m.k_star, [VEH.k_star] * 2, rtol=1e-6)
    np.testing.assert_allclose(m.torque_limit, [VEH.tau_phi_max, VEH.tau_theta_max], rtol=1e-6)


def test_nested_saturation_levels_satisfy_gas_condition():
    g = default_gains("nested_saturation")
    assert np.all(np.asarray(outer_level(g)) > 2 * np.asarray(g.a1))  # a2 > 2 a1 (Teel)


def test_gains_round_trip_multi_controller_file(tmp_path):
    table = {}
    for name in NAMES:
        table.update(gains_to_dict(name, default_gains(name)))
    path = results.write_toml(tmp_path / "tuned.toml", table)
    loaded = load_gains(path)
    assert list(loaded) == NAMES
    for name in NAMES:
        for a, b in zip(loaded[name], default_gains(name), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    only = load_gains(path, ["smc"])
    assert list(only) == ["smc"]


def test_per_controller_file_format(tmp_path):
    path = tmp_path / "pd.toml"
    path.write_text("[roll]\nkp = 0.2\nkd = 0.03\n[pitch]\nkp = 0.25\nkd = 0.04\n")
    g = load_gains(path)["pd"]
    np.testing.assert_allclose(g.kp, [0.2, 0.25])
    other = tmp_path / "mine.toml"  # not a controller name: select it explicitly
    other.write_text(path.read_text())
    np.testing.assert_allclose(load_gains(other, ["pd"])["pd"].kd, [0.03, 0.04])


BAD_GAINS = [
    ("[foo.roll]\nkp = 1.0\n", "foo"),
    ("[pd.roll]\nkp = 0.2\nkd = 0.03\nki = 1.0\n[pd.pitch]\nkp = 0.2\nkd = 0.03\n", "pd.roll.ki"),
    ("[pd.roll]\nkp = 0.2\n[pd.pitch]\nkp = 0.2\nkd = 0.03\n", "pd.roll.kd"),
    ("[pd.roll]\nkp = 0.2\nkd = 0.03\n", "pd.pitch"),
    ("[pd.roll]\nkp = -0.2\nkd = 0.03\n[pd.pitch]\nkp = 0.2\nkd = 0.03\n", "pd.roll.kp"),
    ("[pd.roll]\nkp = 0.0\nkd = 0.03\n[pd.pitch]\nkp = 0.2\nkd = 0.03\n", "pd.roll.kp"),
    ("[pd.roll]\nkp = nan\nkd = 0.03\n[pd.pitch]\nkp = 0.2\nkd = 0.03\n", "pd.roll.kp"),
    ("[pd.roll]\nkp = 0.2\nkd = inf\n[pd.pitch]\nkp = 0.2\nkd = 0.03\n", "pd.roll.kd"),
    ('[pd.roll]\nkp = "big"\nkd = 0.03\n[pd.pitch]\nkp = 0.2\nkd = 0.03\n', "pd.roll.kp"),
    ("[pd.yaw]\nkp = 0.2\n", "pd.yaw"),
    ("[pd]\nroll = 3\n", "pd.roll"),
    ("[pd.roll\nkp = 0.2\n", ""),  # not TOML
]


@pytest.mark.parametrize(("text", "key"), BAD_GAINS)
def test_bad_gains_file_raises_config_error(tmp_path, text, key):
    path = tmp_path / "gains.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_gains(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg
    assert err.value.key == key


def test_missing_controller_and_top_level_tables_raise(tmp_path):
    path = tmp_path / "gains.toml"
    path.write_text("[roll]\nkp = 0.2\nkd = 0.03\n[pitch]\nkp = 0.2\nkd = 0.03\n")
    with pytest.raises(ConfigError, match="named <controller>.toml"):
        load_gains(path)  # top-level [roll] in a file not named after a controller
    path.write_text("[pd.roll]\nkp = 0.2\nkd = 0.03\n[pd.pitch]\nkp = 0.2\nkd = 0.03\n")
    with pytest.raises(ConfigError, match="no gains for this controller"):
        load_gains(path, ["smc"])
    with pytest.raises(ConfigError, match="unknown controller"):
        load_gains(path, ["lqr"])
    with pytest.raises(ConfigError, match="file not found"):
        load_gains(tmp_path / "absent.toml")


# ---------------------------------------------------------------- closed loop, no gust


# Band: the largest residual expected at t >= 2 s is the quasi-sliding band of the sampled
# switching laws, |s| <~ (beta1 + beta2) dt, |e| <~ that / k1 = 20 * 1e-3 / 10 rad = 0.11 deg
# for smc2; PD's steady offset L_bar / kp is 0.05 deg; the linear laws' transients have
# decayed by exp(-4 * 2) or more. 0.2 deg leaves margin over all of these.
BAND_DEG = 0.2


@pytest.mark.parametrize("name", NAMES)
def test_regulation_from_20_deg(rollouts, name):
    xs, taus, _ = _simulate(rollouts[name], default_gains(name))
    err = np.degrees(xs[:, :, 0])
    assert np.all(np.isfinite(xs))
    assert np.max(np.abs(err[T >= 2.0])) < BAND_DEG
    assert np.max(np.abs(taus)) <= VEH.tau_phi_max * (1 + 1e-6)  # the actuator limit holds


def test_nested_saturation_is_globally_attractive(rollouts):
    """GAS (a2 > 2 a1): a start far outside the linear region (80 deg, 5 rad/s) converges."""
    x0 = [[math.radians(80.0), 5.0], [math.radians(-60.0), -5.0]]
    xs, _, _ = _simulate(rollouts["nested_saturation"], default_gains("nested_saturation"), x0)
    assert np.max(np.abs(np.degrees(xs[T >= 2.5, :, 0]))) < BAND_DEG


SMALL_SWITCHING = {
    "smc": {"beta1": 1e-3},
    "smc2": {"beta1": 1e-3, "beta2": 5e-4},
    "hosm": {"alpha": 1e-3},
}


@pytest.mark.parametrize("name", list(SMALL_SWITCHING))
def test_equivalent_control_keeps_the_sliding_manifold(rollouts, name):
    """Erratum C5: started on s = e' + k1 e = 0 with (almost) no switching gain, the corrected
    equivalent control (-k1 e', L_bar cancelled) gives s' = 0, so e = e0 exp(-k1 t). The
    printed -k1 e would give e'' = -k1 e, an undamped oscillation at sqrt(k1). Tolerance 2 %
    of e0: holding the torque over dt changes the decay rate by O(k1 dt) = 1 %."""
    g = default_gains(name)._replace(
        **{k: jnp.full(2, v, jnp.float32) for k, v in SMALL_SWITCHING[name].items()}
    )
    k1 = float(g.k1[0])
    e0 = math.radians(10.0)
    x0 = [[e0, -k1 * e0], [-e0, k1 * e0]]
    xs, _, _ = _simulate(rollouts[name], g, x0=x0)
    expected = e0 * np.exp(-k1 * T)
    np.testing.assert_allclose(xs[:, 0, 0], expected, atol=0.02 * e0)
    np.testing.assert_allclose(xs[:, 1, 0], -expected, atol=0.02 * e0)


# ---------------------------------------------------------------- constant gust torque

WIND = (3.0, -2.0)  # [m/s]: gust torques k_* w = 6e-3, -4e-3 N m (~3.3, -2.2 rad/s^2)


def _disturbance():
    """Constant torque on each axis [N m]: L_bar / M_bar + k_* w."""
    return np.array([VEH.L_bar, VEH.M_bar]) + VEH.k_star * np.array(WIND)


@pytest.mark.parametrize("name", REJECTING)
def test_constant_gust_is_rejected(rollouts, name):
    """Integral action (PID), switching (sliding modes), the integrated HOSM term and the gust
    estimate (backstepping) remove the steady error. Tolerance 0.1 deg on the mean: the
    quasi-sliding band (beta1 + |d|/I) dt / k1 = 0.08 deg bounds the switching laws' bias."""
    xs, _, _ = _simulate(rollouts[name], default_gains(name), wind=WIND)
    err = np.degrees(xs[T >= 2.5, :, 0])
    assert np.all(np.abs(err.mean(axis=0)) < 0.1)
    assert np.max(np.abs(err)) < BAND_DEG


def test_pd_offset_matches_analytic(rollouts):
    """PD does not cancel the constant torque d: angle -> d / kp (paper appendix A, A5-A6)."""
    g = default_gains("pd")
    xs, _, _ = _simulate(rollouts["pd"], g, wind=WIND)
    steady = xs[T >= 2.5, :, 0].mean(axis=0)
    # transient ~ exp(-zeta wn t) = exp(-20) at 2.5 s; float32 -> rtol 1e-4 is ample
    np.testing.assert_allclose(steady, _disturbance() / np.asarray(g.kp), rtol=1e-4)
    assert np.all(np.degrees(np.abs(steady)) > 1.0)  # a real offset, not noise


def test_nested_saturation_offset_matches_analytic(rollouts):
    """L_bar is cancelled, the gust is not: at rest v = -d_w/I = -z1 -> x1 = k_* w / (I k1 k2)."""
    g = default_gains("nested_saturation")
    xs, _, _ = _simulate(rollouts["nested_saturation"], g, wind=WIND)
    steady = xs[T >= 2.5, :, 0].mean(axis=0)
    inertia = np.array([VEH.Ixx, VEH.Iyy])
    expected = VEH.k_star * np.array(WIND) / (inertia * np.asarray(g.k1) * np.asarray(g.k2))
    np.testing.assert_allclose(steady, expected, rtol=1e-3)


def test_backstepping_gust_estimate_converges(rollouts):
    """d(k_* w_hat)/dt = gamma z2 / I drives k_* w_hat to the true k_* w (the slowest error
    pole is -5.9 rad/s: exp(-5.9 * 3) ~ 2e-8 left at 3 s)."""
    _, _, sts = _simulate(rollouts["adaptive_backstepping"], default_gains("adaptive_backstepping"),
                          wind=WIND)  # fmt: skip
    np.testing.assert_allclose(np.asarray(sts.kw_hat[-1]), VEH.k_star * np.array(WIND), rtol=1e-3)


# ---------------------------------------------------------------- tracking (feed-forward)


@pytest.mark.parametrize("name", ["nested_saturation", "smc", "hosm", "adaptive_backstepping"])
def test_tracking_a_sinusoid(rollouts, name):
    """The tracking forms (feed-forward of angle_d'') follow 10 deg sin(2 t) after 1 s."""
    amp, w = math.radians(10.0), 2.0
    t0 = np.arange(N) * DT  # time of each control sample
    ref = tuple(
        np.stack([a, -a], axis=-1).astype(np.float32)
        for a in (amp * np.sin(w * t0), amp * w * np.cos(w * t0), -amp * w**2 * np.sin(w * t0))
    )
    xs, _, _ = _simulate(rollouts[name], default_gains(name), x0=np.zeros((2, 2)), ref=ref)
    ref_next = amp * np.sin(w * T)
    err = np.degrees(xs[:, :, 0] - np.stack([ref_next, -ref_next], axis=-1))
    assert np.max(np.abs(err[T >= 1.0])) < BAND_DEG


# ---------------------------------------------------------------- PD / PID vs linear theory


def _linear_reference(name, gains, x0, n_steps):
    """python-control: the plant I theta'' = tau + d discretised by zero-order hold, closed
    with the discrete PD/PID (forward-Euler integrator), driven by the constant d = L_bar."""
    inertia = VEH.Ixx
    kp, kd = float(gains.kp[0]), float(gains.kd[0])
    plant = control.ss([[0, 1], [0, 0]], [[0], [1 / inertia]], np.eye(2), np.zeros((2, 1)))
    plant_d = control.sample_system(plant, DT, method="zoh")
    if name == "pd":
        law = control.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[-kp, -kd]], DT)
        x_init = list(x0)
    else:  # xi_{k+1} = xi_k + dt e_k, e = -theta; u = kp e + ki xi - kd theta'
        ki = float(gains.ki[0])
        law = control.ss([[1.0]], [[-DT, 0.0]], [[ki]], [[-kp, -kd]], DT)
        x_init = [*x0, 0.0]
    loop = control.feedback(plant_d, law, sign=1)  # input: added to tau (the constant moment)
    t = np.arange(n_steps + 1) * DT
    resp = control.forced_response(loop, t, np.full(t.shape, VEH.L_bar), X0=x_init)
    return resp.outputs[0, 1:]  # theta after each step


@pytest.mark.parametrize("name", ["pd", "pid"])
def test_pd_pid_match_linear_theory(rollouts, name):
    """Unsaturated regime (5 deg, |tau| < limit asserted): the sampled loop equals the exact ZOH
    discretisation. RK4 is exact for the double integrator with held input, so the difference
    is float32 rounding: ~N eps32 |theta| = 3000 * 6e-8 * 0.09 = 2e-5 rad -> atol 5e-5 rad."""
    g = default_gains(name)
    x0 = np.radians([[5.0, 0.0], [5.0, 0.0]])
    xs, taus, _ = _simulate(rollouts[name], g, x0=x0)
    assert np.max(np.abs(taus)) < VEH.tau_phi_max
    theta_ref = _linear_reference(name, g, x0[0], N)
    np.testing.assert_allclose(xs[:, 0, 0], theta_ref, atol=5e-5)


# ---------------------------------------------------------------- law options


def test_pid_anti_windup_limits_overshoot():
    """40 deg start: the PID saturates; without anti-windup the integrator winds up and the
    overshoot grows (Astrom & Hagglund 1995); back-calculation and clamping reduce it."""
    g = default_gains("pid")
    x0 = np.radians([[40.0, 0.0], [40.0, 0.0]])
    over = {}
    for aw in ("none", "back_calculation", "clamping"):
        run = jax.jit(make_rollout(make_controller("pid", VEH, anti_windup=aw), n_steps=N))
        xs, taus, _ = _simulate(run, g, x0=x0)
        assert np.max(np.abs(taus)) == pytest.approx(VEH.tau_phi_max, rel=1e-6)  # saturated
        over[aw] = -np.degrees(xs[:, 0, 0]).min()
    assert over["back_calculation"] < 0.8 * over["none"]
    assert over["clamping"] < 0.8 * over["none"]


PRINTED_FORMS = [("smc2", "paper"), ("hosm", "paper_continuous")]


@pytest.mark.parametrize(("name", "form"), PRINTED_FORMS)
def test_printed_forms_regulate_and_reject_a_constant_gust(name, form):
    """The paper's printed (30) and (34) (the paper scenario's forms), with their own gains,
    regulate a 20 deg start and remove a constant gust error as the default forms do (the
    bands of test_regulation_from_20_deg and test_constant_gust_is_rejected)."""
    run = jax.jit(make_rollout(make_controller(name, VEH, form=form)))
    g = default_gains(name, form)
    for wind in ((0.0, 0.0), WIND):
        xs, taus, _ = _simulate(run, g, wind=wind)
        err = np.degrees(xs[T >= 2.5, :, 0])
        assert np.max(np.abs(err)) < BAND_DEG
        assert np.max(np.abs(taus)) <= VEH.tau_phi_max * (1 + 1e-6)
        if wind != (0.0, 0.0):
            assert np.all(np.abs(err.mean(axis=0)) < 0.1)


def test_hosm_direct_realization_does_not_settle():
    """(34) read literally (3-sliding term in the torque, s of relative degree 1): s'' then
    contains tau', an algebraic loop through the differentiator; with the default gains the
    angle does not settle (docs/controllers.md erratum). The integrated realization does."""
    run = jax.jit(make_rollout(make_controller("hosm", VEH, realization="direct")))
    xs, _, _ = _simulate(run, default_gains("hosm"))
    err = np.degrees(xs[T >= 2.0, :, 0])
    assert not np.all(np.abs(err) < BAND_DEG)


def test_backstepping_projection_bounds_estimate():
    """kw_max (projection, off by default) keeps |k_* w_hat| <= kw_max even when the true gust
    torque is larger."""
    kw_max = 2e-3  # [N m] < k_* w = 6e-3
    run = jax.jit(make_rollout(make_controller("adaptive_backstepping", VEH, kw_max=kw_max)))
    _, _, sts = _simulate(run, default_gains("adaptive_backstepping"), wind=WIND)
    kw = np.asarray(sts.kw_hat)
    assert np.max(np.abs(kw)) <= kw_max * (1 + 1e-6)
    assert np.max(np.abs(kw)) >= kw_max * (1 - 1e-6)  # the bound is reached


# ---------------------------------------------------------------- jit, vmap, gradients


def _scaled(gains, factors):
    return jax.tree.map(lambda g: jnp.asarray(factors)[:, None] * g[None, :], gains)


@pytest.mark.parametrize("name", NAMES)
def test_step_jits_and_vmaps(name):
    ctrl = make_controller(name, VEH)
    g = default_gains(name)
    gb = _scaled(g, [0.9, 1.0, 1.1])
    meas = AxisMeasurement(jnp.array([0.1, -0.2]), jnp.array([0.3, 0.1]))
    ref = AxisReference(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))
    states = jax.vmap(ctrl.init)(gb)
    step = jax.jit(jax.vmap(ctrl.step, in_axes=(0, 0, None, None, None)))
    tau, new = step(gb, states, meas, ref, DT)
    tau1, new1 = jax.jit(ctrl.step)(g, ctrl.init(g), meas, ref, DT)
    assert tau.shape == (3, 2) and np.all(np.isfinite(tau))
    np.testing.assert_allclose(tau[1], tau1, rtol=1e-6, atol=1e-9)
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(new1), strict=True):
        np.testing.assert_allclose(np.asarray(a[1]), np.asarray(b), rtol=1e-6, atol=1e-9)
    # one axis with scalar leaves gives the roll entry of the pair
    model0 = AxisModel(*(leaf[0] for leaf in make_axis_model(VEH)))
    law0 = CONTROLLERS[name](model0)
    g0 = jax.tree.map(lambda x: x[0], g)
    meas0 = AxisMeasurement(meas.angle[0], meas.rate[0])
    tau0, _ = law0.step(g0, law0.init(g0), meas0, AxisReference(*(r[0] for r in ref)), DT)
    assert tau0.shape == ()
    np.testing.assert_allclose(tau0, tau1[0], rtol=1e-6, atol=1e-9)


GRAD_STEPS = 200  # 0.2 s: long enough for every law to act, short enough to compile fast
EPS_SMOOTH = 0.2  # [rad/s] boundary layer on s: dt * beta / eps = 1e-3 * 20 / 0.2 = 0.1


def _cost_fn(name, eps, vehicle):
    """Mean squared angle error [deg^2] + weighted mean squared torque, 0.2 s from a small
    offset with a light gust (unsaturated, so the cost is smooth in the gains)."""
    run = make_rollout(make_controller(name, vehicle, eps=eps), n_steps=GRAD_STEPS, vehicle=vehicle)

    def cost(gains):
        dtype = jax.tree.leaves(gains)[0].dtype
        x0 = jnp.asarray(np.radians([[5.0, 0.0], [-4.0, 0.0]]), dtype)
        zero = jnp.zeros((GRAD_STEPS, 2), dtype)
        xs, taus, _ = run(gains, x0, jnp.asarray([1.0, -1.0], dtype), zero, zero, zero)
        return jnp.mean(jnp.degrees(xs[:, :, 0]) ** 2) + 1e3 * jnp.mean(taus**2)

    return cost


@pytest.mark.parametrize("name", NAMES)
def test_gradient_is_finite_with_exact_signs(name):
    grad = jax.jit(jax.grad(_cost_fn(name, 0.0, VEH)))(default_gains(name))
    for leaf in jax.tree.leaves(grad):
        assert np.all(np.isfinite(np.asarray(leaf)))


@pytest.mark.parametrize("name", NAMES)
def test_gradient_matches_finite_differences(name):
    """float64, eps > 0: autodiff vs central differences in each gain (relative step 1e-6).
    Truncation ~h^2 and rounding ~1e-16/h are ~1e-10 of the cost; the tolerance (1e-6 of the
    cost plus 1e-5 relative) leaves room for the float32-rounded default gains' kinks."""
    with jax.enable_x64(True):
        vehicle = VehicleParams.default()
        cost = _cost_fn(name, EPS_SMOOTH, vehicle)
        g = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), default_gains(name))
        value, grad = jax.jit(jax.value_and_grad(cost))(g)
        leaves, tree = jax.tree.flatten(g)
        flat = jnp.concatenate([x.ravel() for x in leaves])
        h = 1e-6
        n = flat.size
        eye = jnp.eye(n)
        plus = flat[None, :] * (1 + h * eye)
        minus = flat[None, :] * (1 - h * eye)

        def unflatten(v):
            parts = jnp.split(v, np.cumsum([x.size for x in leaves])[:-1])
            shaped = [p.reshape(x.shape) for p, x in zip(parts, leaves, strict=True)]
            return jax.tree.unflatten(tree, shaped)

        costs = jax.jit(jax.vmap(lambda v: cost(unflatten(v))))(jnp.concatenate([plus, minus]))
        fd = (costs[:n] - costs[n:]) / (2 * h * flat)
        ad = jnp.concatenate([x.ravel() for x in jax.tree.leaves(grad)])
        # compare the sensitivities g_j dC/dg_j (same units as the cost)
        np.testing.assert_allclose(
            np.asarray(flat * ad), np.asarray(flat * fd), rtol=1e-5, atol=1e-6 * float(value)
        )
        assert np.max(np.abs(np.asarray(flat * ad))) > 1e-3 * float(value)  # not all zero


@pytest.mark.parametrize(
    ("name", "settings", "key"),
    [
        ("hosm", {"form": "nested"}, "controllers.hosm.form"),
        ("hosm", {"n_sub": 2.5}, "controllers.hosm.n_sub"),
        ("pid", {"anti_windup": "off"}, "controllers.pid.anti_windup"),
        ("pd", {"kp": 1.0}, "controllers.pd.kp"),
        ("adaptive_backstepping", {"kw_max": 0.0}, "controllers.adaptive_backstepping.kw_max"),
    ],
)
def test_bad_law_settings_raise_config_error(name, settings, key):
    with pytest.raises(ConfigError) as err:
        check_settings(name, settings, "scenario.toml")
    assert err.value.key == key and "scenario.toml" in str(err.value)
    check_settings("hosm", {"form": "levant", "realization": "direct", "n_sub": 2})  # valid


@pytest.mark.parametrize("p", [0.5, 2.0 / 3.0, 1.0 / 6.0, 1.0 / 3.0, 2.0, 3.0])
def test_static_power_matches_float64_pow(p):
    x = np.concatenate([-(10.0 ** np.linspace(-8, 3, 20001)), 10.0 ** np.linspace(-8, 3, 20001)])
    x32 = x.astype(np.float32)
    got = np.asarray(jax.jit(lambda a: abs_pow(a, p))(x32), np.float64)
    ref = np.abs(x32.astype(np.float64)) ** p
    # exp(p log|x|) in float32: the rounding of p (float32) and of log|x| is scaled by
    # |p ln|x|| (<= 13 here), plus 1-2 ulps from exp and log themselves (measured: at most
    # 2.0 (1 + |p ln|x||)); products and sqrt are within 1.5 ulps (measured 1.3)
    ulps = np.abs(got - ref) / np.spacing(ref.astype(np.float32)).astype(np.float64)
    bound = 1.5 if p in (0.5, 2.0, 3.0) else 2.5 * (1.0 + np.abs(p * np.log(np.abs(x))))
    assert np.all(ulps <= bound), (p, ulps.max())
    assert float(abs_pow(jnp.float32(0.0), p)) == 0.0
    # derivative p |x|^(p-1) sign(x), 0 at x = 0 (the array-exponent path's convention)
    xs = jnp.asarray([-2.0, -0.3, 0.0, 0.4, 1.7], jnp.float32)
    d = jax.vmap(jax.grad(lambda a: abs_pow(a, p)))(xs)
    xn = np.asarray(xs, np.float64)
    expect = np.where(xn != 0, p * np.abs(np.where(xn != 0, xn, 1.0)) ** (p - 1) * np.sign(xn), 0)
    np.testing.assert_allclose(d, expect, rtol=1e-5)
    dp = jax.vmap(jax.grad(lambda a: abs_pow(a, jnp.float32(p))))(xs)  # array exponent path
    np.testing.assert_allclose(d, dp, rtol=1e-5)
