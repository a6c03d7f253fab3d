"""Levant's robust exact differentiators against theory nobody here wrote: the accuracy laws of
Levant (2003) measured as convergence exponents on f = sin(W t), and the paper's printed
second-order form (31)-(33), whose `sign|x2 - v1|` makes z2 drift at exactly -1.1 L."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coaxjax.controllers import (
    levant1_init,
    levant1_step,
    levant2_init,
    levant2_paper_step,
    levant2_step,
)

W = 4.0  # [rad/s]: f = sin(W t), |f^(n+1)| <= W^(n+1)
T_END = 3.0  # [s]; errors over the second half (> 1 period), after the finite-time transient
TAUS = np.array([1e-2, 3e-3, 1e-3, 3e-4, 1e-4]) / W  # sampling steps [s], two decades
L1, L2 = 2.0 * W**2, 2.0 * W**3  # Lipschitz constants, margin 2 over |f''| and |f'''|

# Tolerance on a fitted exponent: the theorems bound the error by C tau^p with constants that
# do not depend on tau, but the measured maximum also moves with where on the sine it occurs;
# over two decades a +-0.1 slope error is a factor 10^0.2 = 1.6 in the error at the ends,
# well below the gap between neighbouring candidate exponents (>= 1/3).
SLOPE_TOL = 0.1


def _run(order, tau, L, n_sub, step=None, eps=0.0, t_end=T_END):
    """Feed f(t_k) = sin(W t_k), k = 0..N-1. Returns the max |z_i - f^(i)| over t > t_end / 2
    (state after sample k against f^(i)(t_{k+1}), see the differentiators module docstring)
    and the estimates, shape (N, order + 1)."""
    n = int(round(t_end / tau))
    t = jnp.arange(n + 1) * tau
    f = jnp.sin(W * t)
    if order == 1:
        state, step = levant1_init(f[0], W), step or levant1_step
    else:
        state, step = levant2_init(f[0], W, 0.0), step or levant2_step

    def body(z, fk):
        z = step(z, fk, L, tau, n_sub, eps)
        return z, jnp.stack(z)

    _, zs = jax.lax.scan(body, state, f[:-1])
    tt = t[1:]
    true = jnp.stack([jnp.sin(W * tt), W * jnp.cos(W * tt), -(W**2) * jnp.sin(W * tt)])
    err = jnp.abs(zs.T - true[: order + 1])[:, tt > t_end / 2]
    return np.asarray(jnp.max(err, axis=1)), zs


def _slopes(order, n_sub):
    L = L1 if order == 1 else L2
    errs = np.array([_run(order, tau, L, n_sub)[0] for tau in TAUS])
    return np.array([np.polyfit(np.log(TAUS), np.log(errs[:, i]), 1)[0] for i in range(order + 1)])


@pytest.mark.parametrize(
    ("order", "expected"),
    [(1, [1.0, 0.5]), (2, [1.0, 2.0 / 3.0, 1.0 / 3.0])],
    ids=["order1", "order2"],
)
def test_substepped_differentiator_follows_noise_law(order, expected):
    """n_sub = 20 Euler sub-steps with the sample held: the staircase input deviates from f by
    up to tau |f'|, bounded noise e ~ tau, so Levant's noise law
    |z_i - f^(i)| <= lambda_i L^(i/(n+1)) e^((n+1-i)/(n+1)) gives exponents (n+1-i)/(n+1)."""
    with jax.enable_x64(True):
        slopes = _slopes(order, n_sub=20)
    np.testing.assert_allclose(slopes, expected, atol=SLOPE_TOL)


def test_sampled_first_order_differentiator_follows_sampling_law():
    """n_sub = 1 (Levant's sampled differentiator, Euler at the sampling step):
    |z_i - f^(i)| <= mu_i L tau^(2-i), exponents 2 and 1; more accurate than sub-stepping."""
    with jax.enable_x64(True):
        slopes = _slopes(1, n_sub=1)
        err_sampled = _run(1, TAUS[2], L1, 1)[0]
        err_substep = _run(1, TAUS[2], L1, 20)[0]
    np.testing.assert_allclose(slopes, [2.0, 1.0], atol=SLOPE_TOL)
    assert np.all(err_sampled < err_substep)


def test_second_order_differentiator_converges_in_float32():
    """The corrected second-order form at the controllers' 1 kHz, in float32: the derivative
    estimates stay within 10 L tau (the sampled-accuracy scale of the first derivative, and of
    the second for Euler at n = 2; measured: 0.07 L tau and 3.0 L tau in float64, 0.07 and
    3.7 in float32)."""
    tau = 1e-3
    err, _ = _run(2, tau, L2, 1)
    assert err[1] < 10 * L2 * tau
    assert err[2] < 10 * L2 * tau


def test_paper_printed_second_order_form_drifts():
    """Eq. (33) as printed, x2' = -kappa_2 sign|x2 - v1|, is -1.1 L whenever x2 != v1: z2
    decreases linearly without bound and drags z1, z0 with it, while the corrected form
    tracks f'' = -W^2 sin(W t)."""
    L, tau = L2, 1e-3
    with jax.enable_x64(True):
        err_ok, _ = _run(2, tau, L, 1)
        err_paper, zs = _run(2, tau, L, 1, step=levant2_paper_step)
        dz2 = np.diff(np.asarray(zs[:, 2]))
    # every step (the first has x2 == v1 exactly, sign|0| = 0) moves z2 by exactly -1.1 L tau
    np.testing.assert_allclose(dz2, -1.1 * L * tau, rtol=1e-9)
    assert err_ok[2] < 10 * L * tau
    assert err_paper[2] > 100 * err_ok[2]
    assert err_paper[0] > 100 * err_ok[0]  # the drift reaches the signal estimate as well


def test_boundary_layer_keeps_convergence():
    """eps > 0 (tuning): tanh boundary layers, scaled by homogeneity, act like noise of size
    eps, so Levant's noise law bounds the derivative error by ~ L^(1/2) eps^(1/2) (margin 3)."""
    eps = 1e-4
    with jax.enable_x64(True):
        err, _ = _run(1, TAUS[2], L1, 1, eps=eps)
    assert err[1] < 3 * np.sqrt(L1 * eps)


def test_elementwise_on_roll_pitch_pairs():
    """A (2,) signal is differentiated elementwise: equal to the scalar run of each entry."""
    tau = 1e-3
    k = jnp.arange(200) * tau
    f = jnp.stack([jnp.sin(W * k), jnp.cos(W * k)], axis=-1)

    def run(sig, z):
        def body(z, fk):
            z = levant2_step(z, fk, L2, tau)
            return z, z.z1

        return jax.lax.scan(body, z, sig)[1]

    both = run(f, levant2_init(f[0]))
    one = run(f[:, 1], levant2_init(f[0, 1]))
    np.testing.assert_allclose(np.asarray(both[:, 1]), np.asarray(one), rtol=1e-6)
