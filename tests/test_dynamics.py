"""The plant model against references nobody here wrote: scipy's adaptive integrator, the
rigid-body identity -Omega x I Omega, rotation-group properties and RK4's convergence order."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from coaxjax import VehicleParams, dynamics
from coaxjax.integrators import (
    euler_step,
    hold_and_substep,
    rk4_step,
    semi_implicit_euler_12,
)

V0 = VehicleParams.default()


def _maneuvers():
    """(name, x0, thrust, torque, wind): nonzero rates, gyroscopic terms (h != 0), wind."""
    x_rates = np.array([0, 0, 1, 0.5, -0.3, 0.2, 0.3, -0.2, 0.1, 2.0, -1.5, 1.0])
    x_tilt = np.array([1, -1, 2, 0, 0, 0, -0.4, 0.5, 0.7, -0.5, 0.8, -3.0])
    return [
        ("rates+gyro", x_rates, 3.2, np.array([0.01, -0.008, 0.002]), np.zeros(3)),
        ("tilt+wind", x_tilt, 2.9, np.array([-0.005, 0.004, -0.001]), np.array([2.0, -1.0, 0.5])),
        ("free-tumble", x_rates * 2, 0.0, np.zeros(3), np.array([0.0, 3.0, -1.0])),
    ]


def _scipy_reference(vehicle, x0, thrust, torque, wind, t_end):
    f = jax.jit(lambda x: dynamics.state_derivative(vehicle, x, thrust, torque, wind))
    sol = solve_ivp(
        lambda t, x: np.asarray(f(x)), (0.0, t_end), x0, method="DOP853", rtol=1e-12, atol=1e-12
    )
    return sol.y[:, -1]


def _rk4(vehicle, x0, thrust, torque, wind, t_end, n, shared_trig=False):
    """n RK4 steps: integrators.rk4_step (generic) or dynamics.rk4_step (the rollout's, with
    the stage sines from `shifted_trig`)."""

    def field(x, u):
        return dynamics.state_derivative(vehicle, x, u[0], u[1], u[2])

    u = (thrust, torque, wind)
    h = t_end / n
    if shared_trig:
        step = lambda xi: dynamics.rk4_step(vehicle, xi, u, h)  # noqa: E731
    else:
        step = lambda xi: rk4_step(field, xi, u, h)  # noqa: E731

    @jax.jit
    def run(x):
        return jax.lax.fori_loop(0, n, lambda _, xi: step(xi), x)

    return np.asarray(run(jnp.asarray(x0)))


STEPPERS = pytest.mark.parametrize("shared_trig", [False, True], ids=["generic", "shared-trig"])


@STEPPERS
@pytest.mark.parametrize("case", _maneuvers(), ids=lambda c: c[0])
def test_rk4_matches_scipy_dop853(case, shared_trig):
    _, x0, thrust, torque, wind = case
    with jax.enable_x64(True):
        vehicle = jax.tree.map(jnp.float64, V0)
        ref = _scipy_reference(vehicle, x0, thrust, torque, wind, 1.0)
        got = _rk4(vehicle, x0, thrust, torque, wind, 1.0, 4000, shared_trig)
    # RK4 at dt = 0.25 ms: global error C dt^4 with C ~ 1e5 here (yaw, Izz small, measured
    # by halving dt) gives ~4e-10; DOP853 at rtol 1e-12. 1e-8 is 25x that error, while any
    # wrong or missing term shows as errors of 1e-4 and more over 1 s.
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8)


@STEPPERS
def test_rk4_converges_at_order_four(shared_trig):
    _, x0, thrust, torque, wind = _maneuvers()[1]
    with jax.enable_x64(True):
        vehicle = jax.tree.map(jnp.float64, V0)
        ref = _scipy_reference(vehicle, x0, thrust, torque, wind, 1.0)
        errs = [
            np.max(np.abs(_rk4(vehicle, x0, thrust, torque, wind, 1.0, n, shared_trig) - ref))
            for n in (200, 400, 800, 1600)
        ]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # Asymptotic order 4; at these step sizes the observed order lies within +-0.3 of it.
    assert np.all(np.abs(orders - 4.0) < 0.3), orders


def test_semi_implicit_euler_converges_at_order_one():
    _, x0, thrust, torque, wind = _maneuvers()[0]

    def field(x, u):
        return dynamics.state_derivative(vehicle, x, thrust, torque, wind)

    with jax.enable_x64(True):
        vehicle = jax.tree.map(jnp.float64, V0)
        ref = _scipy_reference(vehicle, x0, thrust, torque, wind, 0.5)
        errs = []
        for n in (200, 400, 800):
            run = jax.jit(
                lambda x, n=n: hold_and_substep(semi_implicit_euler_12, field, x, None, 0.5, n)
            )
            errs.append(np.max(np.abs(np.asarray(run(jnp.asarray(x0))) - ref)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - 1.0) < 0.15), orders


def test_hold_and_substep_equals_repeated_steps():
    _, x0, thrust, torque, wind = _maneuvers()[0]
    field = lambda x, u: dynamics.state_derivative(V0, x, u, torque, wind)
    x = jnp.asarray(x0, jnp.float32)
    sub = hold_and_substep(rk4_step, field, x, thrust, 0.004, 4)
    manual = x
    for _ in range(4):
        manual = rk4_step(field, manual, thrust, 0.001)
    np.testing.assert_allclose(sub, manual, rtol=1e-6, atol=1e-6)
    assert euler_step(field, x, thrust, 0.0).tolist() == x.tolist()


def test_coupling_terms_equal_minus_omega_cross_I_omega():
    rng = np.random.default_rng(0)
    vehicle = V0.replace(Ir1=0.0, Ir2=0.0, C_l=0.0, C_m=0.0, N_bar=0.0)
    inertia = np.array([V0.Ixx, V0.Iyy, V0.Izz])
    for _ in range(5):
        omega = rng.normal(size=3) * 3
        gamma = np.asarray(dynamics.body_torques(vehicle, jnp.asarray(omega), jnp.zeros(3)))
        np.testing.assert_allclose(gamma, -np.cross(omega, inertia * omega), rtol=1e-5, atol=1e-9)


def test_gyroscopic_terms_follow_eqs_11_12():
    vehicle = V0.replace(C_l=0.0, C_m=0.0)
    omega = jnp.array([0.7, -1.1, 0.0])
    gamma = dynamics.body_torques(vehicle, omega, jnp.zeros(3))
    h = V0.Ir1 * V0.omega_r1 - V0.Ir2 * V0.omega_r2
    np.testing.assert_allclose(gamma[:2], [-1.1 * h, -0.7 * h], rtol=1e-5)


def test_rotation_matrix_is_proper_orthonormal():
    rng = np.random.default_rng(1)
    etas = rng.uniform(-np.pi, np.pi, size=(64, 3))
    R = np.asarray(jax.vmap(dynamics.rotation_matrix)(jnp.asarray(etas)))
    eye = np.broadcast_to(np.eye(3), R.shape)
    # float32 products of unit-norm rows: errors of a few ulp (1.2e-7 each).
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), eye, atol=2e-6)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=2e-6)


def test_rotation_matrix_matches_scipy_zyx():
    """Phi(eta) against an independent construction: scipy's intrinsic Z-Y-X rotation
    R = Rz(psi) Ry(theta) Rx(phi) (body to inertial). float64: agreement to 1e-12 (rounding of
    a few products of unit-norm sines); any other convention differs by O(1)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    etas = rng.uniform(-np.pi, np.pi, size=(32, 3)) * np.array([1.0, 0.49, 1.0])
    with jax.enable_x64(True):
        R = np.asarray(jax.vmap(dynamics.rotation_matrix)(jnp.asarray(etas, jnp.float64)))
    ref = Rotation.from_euler("ZYX", etas[:, ::-1]).as_matrix()
    np.testing.assert_allclose(R, ref, atol=1e-12)


def test_euler_kinematics_by_finite_differences_of_the_rotation():
    """eta' = W^-1 Omega (eq. 3) against the rotation itself: with the body rates Omega,
    R' = R [Omega]x (body-frame angular velocity). R(eta) from scipy (independent of the code),
    central differences along eta' with h = 1e-6 in float64: truncation O(h^2) ~ 1e-12 and
    rounding ~ 1e-16 / h = 1e-10, so 1e-8 is safe while a wrong row of W^-1 errs by O(1)."""
    from scipy.spatial.transform import Rotation

    def rot(eta):
        return Rotation.from_euler("ZYX", eta[::-1]).as_matrix()

    rng = np.random.default_rng(4)
    h = 1e-6
    for phi, theta, psi in rng.uniform(-1.2, 1.2, size=(10, 3)):
        eta = np.array([phi, theta, psi])
        omega = rng.normal(size=3)
        with jax.enable_x64(True):
            eta_dot = np.asarray(dynamics.euler_rates(jnp.asarray(eta), jnp.asarray(omega)))
        r_dot = (rot(eta + h * eta_dot) - rot(eta - h * eta_dot)) / (2 * h)
        p, q, r = omega
        skew = np.array([[0.0, -r, q], [r, 0.0, -p], [-q, p, 0.0]])
        np.testing.assert_allclose(r_dot, rot(eta) @ skew, atol=1e-8)


def test_euler_kinematics_inverts_W():
    """W_eta (Omega = W eta') is the textbook Z-Y-X matrix; W^-1 of eq. (3) must invert it."""
    rng = np.random.default_rng(2)
    for phi, theta in rng.uniform(-1.2, 1.2, size=(10, 2)):
        W = np.array(
            [
                [1, 0, -np.sin(theta)],
                [0, np.cos(phi), np.sin(phi) * np.cos(theta)],
                [0, -np.sin(phi), np.cos(phi) * np.cos(theta)],
            ]
        )
        omega = rng.normal(size=3)
        eta_dot = np.asarray(dynamics.euler_rates(jnp.array([phi, theta, 0.3]), jnp.asarray(omega)))
        np.testing.assert_allclose(W @ eta_dot, omega, rtol=1e-4, atol=1e-5)


def test_hover_equilibrium_holds_altitude():
    vehicle = V0.replace(C_l=0.0, C_m=0.0, drag_xy=0.0, drag_z=0.0)
    for phi, theta in [(0.0, 0.0), (0.2, -0.1), (-0.3, 0.25)]:
        thrust = dynamics.hover_thrust(vehicle, phi, theta)
        x = jnp.zeros(12).at[6].set(phi).at[7].set(theta)
        xdot = dynamics.state_derivative(vehicle, x, thrust, jnp.zeros(3), jnp.zeros(3))
        assert abs(float(xdot[5])) < 1e-5  # float32 rounding of m g / (c c) * c c - g
        np.testing.assert_allclose(xdot[9:], 0.0, atol=1e-6)


def test_pure_roll_matches_decoupled_model_14_15():
    # Decoupling is exact when no rotor momentum or pitch moment couples roll into pitch.
    vehicle = V0.replace(Ir2=V0.Ir1 * V0.omega_r1 / V0.omega_r2, C_m=0.0)
    tau, w = 0.004, jnp.array([1.5, 0.0, 0.0])
    full_f = lambda x, u: dynamics.state_derivative(vehicle, x, vehicle.mass * vehicle.g, u, w)
    axis_f = lambda x, u: dynamics.roll_derivative(vehicle, x, u[0], w[0])
    torque = jnp.array([tau, 0.0, 0.0])
    x_full = jnp.zeros(12).at[6].set(0.1).at[9].set(-0.5)
    x_axis = jnp.array([0.1, -0.5])
    full_step = jax.jit(lambda x: rk4_step(full_f, x, torque, 1e-3))  # 500 steps: compiled,
    axis_step = jax.jit(lambda x: rk4_step(axis_f, x, torque, 1e-3))  # not op by op
    for _ in range(500):
        x_full, x_axis = full_step(x_full), axis_step(x_axis)
    np.testing.assert_allclose(x_full[jnp.array([6, 9])], x_axis, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(x_full[jnp.array([7, 8, 10, 11])], 0.0, atol=1e-6)


def test_shifted_trig_is_angle_addition():
    with jax.enable_x64(True):
        rng = np.random.default_rng(5)
        eta = jnp.asarray(rng.uniform(-3, 3, (3, 1000)))
        d = jnp.asarray(rng.uniform(-0.3, 0.3, (3, 1000)))
        tr = dynamics.shifted_trig(dynamics.AngleTrig(jnp.zeros((3, 1)), jnp.ones((3, 1))), d)
        # from eta = 0: the Taylor polynomials themselves; truncation d^8/8! <= 1.6e-9
        np.testing.assert_allclose(tr.sin, np.sin(np.asarray(d)), rtol=0, atol=2e-9)
        np.testing.assert_allclose(tr.cos, np.cos(np.asarray(d)), rtol=0, atol=2e-9)
        base = dynamics.AngleTrig(jnp.sin(eta), jnp.cos(eta))
        tr = dynamics.shifted_trig(base, d)
        np.testing.assert_allclose(tr.sin, np.sin(np.asarray(eta + d)), rtol=0, atol=4e-9)
        np.testing.assert_allclose(tr.cos, np.cos(np.asarray(eta + d)), rtol=0, atol=4e-9)


@pytest.mark.parametrize("case", _maneuvers(), ids=lambda c: c[0])
def test_shared_trig_rk4_equals_generic_rk4(case):
    _, x0, thrust, torque, wind = case
    with jax.enable_x64(True):
        vehicle = jax.tree.map(jnp.float64, V0)
        a = _rk4(vehicle, x0, thrust, torque, wind, 0.5, 500)
        b = _rk4(vehicle, x0, thrust, torque, wind, 0.5, 500, shared_trig=True)
    # h |eta'| <= 1e-3 * 12 rad/s: the Taylor truncation (1.2e-2)^8 / 8! ~ 1e-20 is below
    # float64 rounding, so only rounding separates them over 500 steps
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    a32 = _rk4(V0, np.float32(x0), thrust, torque, wind, 0.5, 500)
    b32 = _rk4(V0, np.float32(x0), thrust, torque, wind, 0.5, 500, shared_trig=True)
    # float32: each differs from the float64 solution by its own rounding, ~1e-5 of the
    # largest state (yaw, |psi| ~ 2 rad after 0.5 s of tumble); same bound on their gap
    np.testing.assert_allclose(b32, a32, rtol=0, atol=2e-5 * max(1.0, np.abs(a).max()))


def test_lane_minor_batch_equals_per_realisation():
    rng = np.random.default_rng(4)
    states = jnp.asarray(rng.normal(size=(12, 64)), jnp.float32)  # (12, N): lanes last
    thrust = jnp.asarray(rng.uniform(2, 4, 64), jnp.float32)
    torque = jnp.asarray(rng.normal(size=(3, 64)) * 0.01, jnp.float32)
    wind = jnp.asarray(rng.normal(size=(3, 64)), jnp.float32)
    masses = jnp.linspace(0.25, 0.35, 64)
    vehicles = jax.vmap(lambda m: V0.replace(mass=m))(masses)  # leaves (N,)
    lanes = jax.jit(dynamics.state_derivative)(vehicles, states, thrust, torque, wind)
    one = jax.vmap(dynamics.state_derivative, in_axes=(0, 1, 0, 1, 1), out_axes=1)
    np.testing.assert_allclose(
        lanes, one(vehicles, states, thrust, torque, wind), rtol=1e-6, atol=1e-6
    )
    assert lanes.shape == (12, 64)


def test_jit_vmap_over_states_and_vehicles():
    f = jax.jit(dynamics.state_derivative)
    states = jnp.asarray(np.random.default_rng(3).normal(size=(8, 12)), jnp.float32)
    masses = jnp.linspace(0.25, 0.35, 8)
    vehicles = jax.vmap(lambda m: V0.replace(mass=m))(masses)
    out = jax.vmap(f, in_axes=(0, 0, None, None, None))(
        vehicles, states, 3.0, jnp.zeros(3), jnp.zeros(3)
    )
    assert out.shape == (8, 12) and out.dtype == jnp.float32
    single = f(V0.replace(mass=masses[3]), states[3], 3.0, jnp.zeros(3), jnp.zeros(3))
    np.testing.assert_allclose(out[3], single, rtol=1e-6)


def test_gradients_finite_at_hover_and_near_gimbal_lock():
    def cost(x, thrust):
        return jnp.sum(dynamics.state_derivative(V0, x, thrust, jnp.zeros(3), jnp.ones(3)) ** 2)

    hover = jnp.zeros(12)
    g_x, g_t = jax.grad(cost, argnums=(0, 1))(hover, V0.mass * V0.g)
    assert np.all(np.isfinite(g_x)) and np.isfinite(g_t)
    for theta in (np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-4):
        x = jnp.zeros(12).at[7].set(theta).at[9:].set(1.0)
        assert np.all(
            np.isfinite(dynamics.state_derivative(V0, x, 3.0, jnp.zeros(3), jnp.zeros(3)))
        )
        assert np.all(np.isfinite(jax.grad(cost)(x, 3.0)))
        assert bool(dynamics.gimbal_singular(x))  # flagged, so the rollout marks it failed
    assert not bool(dynamics.gimbal_singular(hover))


def test_vehicle_replace_and_pytree():
    v = V0.replace(mass=0.5)
    assert v.mass == 0.5 and V0.mass == 0.302
    leaves = jax.tree.leaves(v)
    assert len(leaves) == len(jax.tree.leaves(V0)) and 0.5 in leaves
    with pytest.raises(TypeError):
        V0.replace(not_a_field=1.0)
