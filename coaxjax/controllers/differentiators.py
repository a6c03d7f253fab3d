"""Levant's robust exact differentiators (Levant 2003; Shtessel et al. 2014, sec. 6.7).

Pure functions over NamedTuple states, elementwise, so the same code differentiates one signal
(scalars) or roll and pitch at once (leaves of shape (2,)). The signal is sampled every `dt`
(sample-and-hold) and the differentiator integrates with explicit Euler in `n_sub` (static)
sub-steps of dt / n_sub with the sample held (docs/controllers.md).

Order 1 (paper eqs. 28-29 with kappa_0 = 1.5 L^(1/2), kappa_1 = 1.1 L):
  z0' = v0 = -1.5 L^(1/2) |z0 - f|^(1/2) sign(z0 - f) + z1
  z1'      = -1.1 L sign(z1 - v0)
Order 2 (corrected eqs. 31-33, see docs/controllers.md erratum C6):
  z0' = v0 = -2 L^(1/3) |z0 - f|^(2/3) sign(z0 - f) + z1
  z1' = v1 = -1.5 L^(1/2) |z1 - v0|^(1/2) sign(z1 - v0) + z2
  z2'      = -1.1 L sign(z2 - v1)
L [signal units / s^(n+1)] bounds |f^(n+1)|. Accuracy (Levant 2003): with sampling step tau
and no noise |z_i - f^(i)| <= mu_i L tau^(n+1-i); with noise of magnitude e
|z_i - f^(i)| <= lambda_i L^(i/(n+1)) e^((n+1-i)/(n+1)).
Sub-steps: with n_sub > 1 the differentiator runs nearly in continuous time on the held
(staircase) input, whose deviation from f (up to tau |f'|) acts as noise e ~ tau: the error
then scales as tau^((n+1-i)/(n+1)). n_sub = 1 (default) is Levant's sampled differentiator
(explicit Euler at the sampling step), whose first-order version keeps the L tau^(2-i) law;
tests/test_differentiators.py measures both (docs/controllers.md, "Differentiators").

`levant2_paper_step` is eq. (31)-(33) exactly as printed (|x1 - s|^(1/2) in (32) and
`sign|x2 - v1|` in (33), which is +1 whenever x2 != v1): kept only to show why it was corrected.

State convention: after `step(state, f_k, ...)` the state estimates (f, f', f'') at t_k + dt
(the Euler recursion z_{k+1} = z_k + dt F(z_k, f_k) aligns z_k with f(t_k)).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from coaxjax.controllers.base import abs_pow, sign, signed_pow

# Levant's coefficients lambda_i (Levant 2003; Shtessel et al. 2014, sec. 6.7).
LAMBDA_1 = (1.5, 1.1)  # order 1: (lambda for z0, lambda for z1)
LAMBDA_2 = (2.0, 1.5, 1.1)  # order 2


class Levant1State(NamedTuple):
    """Estimates of the signal (z0) and its first derivative (z1), same shape as the signal."""

    z0: jnp.ndarray
    z1: jnp.ndarray


class Levant2State(NamedTuple):
    """Estimates of the signal (z0) and its first two derivatives (z1, z2)."""

    z0: jnp.ndarray
    z1: jnp.ndarray
    z2: jnp.ndarray


def levant1_init(signal: Any, rate: Any = 0.0) -> Levant1State:
    """Start at the signal's value (z0 = f) with a derivative guess (default 0)."""
    f = jnp.asarray(signal)
    return Levant1State(f, jnp.broadcast_to(jnp.asarray(rate, f.dtype), f.shape))


def levant2_init(signal: Any, rate: Any = 0.0, accel: Any = 0.0) -> Levant2State:
    """Start at the signal's value with derivative guesses (default 0)."""
    f = jnp.asarray(signal)
    return Levant2State(
        f,
        jnp.broadcast_to(jnp.asarray(rate, f.dtype), f.shape),
        jnp.broadcast_to(jnp.asarray(accel, f.dtype), f.shape),
    )


def boundary_scale(L: jnp.ndarray, eps: float, i: int, n: int) -> jnp.ndarray | float:
    """(L / eps)^(i / (n + 1)): with eps the boundary-layer width on the signal, the sign of a
    quantity of derivative order i gets the width eps (L / eps)^(i/(n+1)) =
    L^(i/(n+1)) eps^((n+1-i)/(n+1)), the differentiator's own accuracy scaling (Levant 2003),
    so every sign is smoothed consistently with one eps. 1 when eps == 0 (exact signs)."""
    if eps == 0.0 or i == 0:
        return 1.0
    return (L / eps) ** (i / (n + 1))


def _spow(x, p, eps, scale):
    """|x|^p sign(x) with the sign's boundary layer eps * scale."""
    return abs_pow(x, p) * sign(x / scale, eps)


def _levant1_field(z: Levant1State, f: jnp.ndarray, L: jnp.ndarray, eps: float) -> Levant1State:
    l0, l1 = LAMBDA_1
    c1 = boundary_scale(L, eps, 1, 1)
    v0 = -l0 * jnp.sqrt(L) * signed_pow(z.z0 - f, 0.5, eps) + z.z1  # (28), Levant 2003
    dz1 = -l1 * L * sign((z.z1 - v0) / c1, eps)  # (29)
    return Levant1State(v0, dz1)


def _levant2_field(z: Levant2State, f: jnp.ndarray, L: jnp.ndarray, eps: float) -> Levant2State:
    l0, l1, l2 = LAMBDA_2
    c1, c2 = boundary_scale(L, eps, 1, 2), boundary_scale(L, eps, 2, 2)
    v0 = -l0 * jnp.cbrt(L) * signed_pow(z.z0 - f, 2.0 / 3.0, eps) + z.z1  # (31)
    v1 = -l1 * jnp.sqrt(L) * _spow(z.z1 - v0, 0.5, eps, c1) + z.z2  # (32) corrected
    dz2 = -l2 * L * sign((z.z2 - v1) / c2, eps)  # (33) corrected: sign(z2 - v1)
    return Levant2State(v0, v1, dz2)


def _levant2_paper_field(
    z: Levant2State, f: jnp.ndarray, L: jnp.ndarray, eps: float
) -> Levant2State:
    l0, l1, l2 = LAMBDA_2
    c1, c2 = boundary_scale(L, eps, 1, 2), boundary_scale(L, eps, 2, 2)
    v0 = -l0 * jnp.cbrt(L) * signed_pow(z.z0 - f, 2.0 / 3.0, eps) + z.z1  # (31) as printed
    # (32) as printed: |x1 - s|^(1/2) sign(x1 - v0)
    v1 = -l1 * jnp.sqrt(L) * abs_pow(z.z1 - f, 0.5) * sign((z.z1 - v0) / c1, eps) + z.z2
    dz2 = -l2 * L * sign(jnp.abs(z.z2 - v1) / c2, eps)  # (33) as printed: sign|x2 - v1|
    return Levant2State(v0, v1, dz2)


def check_n_sub(n_sub: Any) -> int:
    """n_sub must be a (static) integer >= 1; ValueError otherwise."""
    if isinstance(n_sub, bool) or not isinstance(n_sub, int) or n_sub < 1:
        raise ValueError(f"n_sub must be an integer >= 1, got {n_sub!r}")
    return n_sub


def _euler_substeps(
    field: Callable[..., Any], state: Any, signal: Any, L: Any, dt: Any, n_sub: int, eps: float
) -> Any:
    """n_sub explicit Euler steps of dt / n_sub with the sample `signal` held."""
    check_n_sub(n_sub)
    f = jnp.asarray(signal)
    L = jnp.asarray(L, f.dtype)
    h = dt / n_sub

    def body(_, z):
        dz = field(z, f, L, eps)
        return jax.tree.map(lambda a, b: a + h * b, z, dz)

    if n_sub == 1:
        return body(0, state)
    return jax.lax.fori_loop(0, n_sub, body, state)


def levant1_step(
    state: Levant1State, signal: Any, L: Any, dt: Any, n_sub: int = 1, eps: float = 0.0
) -> Levant1State:
    """Advance the first-order differentiator over one sampling period dt.

    signal: the sample f(t_k), shape () or (2,); L: bound on |f''|; dt: sampling period [s];
    n_sub: static number of Euler sub-steps; eps: 0 exact signs, > 0 tanh boundary layer of
    width eps on the signal (scaled for the derivative-order signs, see `boundary_scale`).
    Returns the estimates of (f, f') at t_k + dt.
    """
    return _euler_substeps(_levant1_field, state, signal, L, dt, n_sub, eps)


def levant2_step(
    state: Levant2State, signal: Any, L: Any, dt: Any, n_sub: int = 1, eps: float = 0.0
) -> Levant2State:
    """Advance the (corrected) second-order differentiator over one sampling period dt.

    L bounds |f'''|; otherwise as `levant1_step`. Returns estimates of (f, f', f'') at t_k + dt.
    """
    return _euler_substeps(_levant2_field, state, signal, L, dt, n_sub, eps)


def levant2_paper_step(
    state: Levant2State, signal: Any, L: Any, dt: Any, n_sub: int = 1, eps: float = 0.0
) -> Levant2State:
    """Eqs. (31)-(33) as printed (kappa_i = lambda_i L^(i/3)); z2 drifts at -1.1 L. Tests only."""
    return _euler_substeps(_levant2_paper_field, state, signal, L, dt, n_sub, eps)
