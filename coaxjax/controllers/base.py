"""Controller interface (optax style) and the numerical primitives every law shares.

A controller is `Controller(init, step)`, built by a factory that closes over fixed settings:
  init(gains) -> state
  step(gains, state, measurement, reference, dt) -> (torque, state)
Laws are written elementwise, so the same code runs one axis (scalars) or roll and pitch at
once (every leaf of shape (2,), order (roll, pitch)). Gains are a NamedTuple pytree per law.
Controllers see only measurements and references, never the plant.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class AxisMeasurement(NamedTuple):
    """Measured angle [rad] and body rate [rad/s] of the axis (shape () or (2,))."""

    angle: jnp.ndarray
    rate: jnp.ndarray


class AxisReference(NamedTuple):
    """Desired angle [rad] and its first two derivatives [rad/s, rad/s^2]."""

    angle: jnp.ndarray
    rate: jnp.ndarray
    accel: jnp.ndarray


class AxisModel(NamedTuple):
    """What a model-based law may know of its design model (14)-(17): fixed settings.

    inertia: I_xx / I_yy [kg m^2]; moment: L_bar / M_bar [N m]; k_star [N m / (m/s)];
    torque_limit: actuator saturation [N m] (applied by the law to its output).
    """

    inertia: jnp.ndarray
    moment: jnp.ndarray
    k_star: jnp.ndarray
    torque_limit: jnp.ndarray


class Controller(NamedTuple):
    """A pure controller: `init(gains) -> state`, `step(gains, state, meas, ref, dt)`."""

    init: Callable[[Any], Any]
    step: Callable[[Any, Any, AxisMeasurement, AxisReference, Any], tuple[jnp.ndarray, Any]]


def sign(x: jnp.ndarray, eps: float = 0.0) -> jnp.ndarray:
    """sign(x) (exact, sign(0) = 0) when eps == 0, else the boundary layer tanh(x / eps).

    `eps` is a static Python float closed over by the factory: exact for evaluation, smoothed
    only while tuning (docs/tuning.md, "Boundary layer (eps) schedule").
    """
    if eps == 0.0:
        return jnp.sign(x)
    return jnp.tanh(x / eps)


@jax.custom_jvp
def _abs_pow(x: jnp.ndarray, p: jnp.ndarray) -> jnp.ndarray:
    return jnp.abs(x) ** p


@_abs_pow.defjvp
def _abs_pow_jvp(primals, tangents):
    x, p = primals
    dx, dp = tangents
    ax = jnp.abs(x)
    y = ax**p
    # d|x|^p/dx = p |x|^(p-1) sign(x): infinite at 0 for p < 1. The double-where keeps the
    # unselected branch finite and the derivative is taken as 0 there (subgradient choice).
    nz = ax > 0
    safe = jnp.where(nz, ax, 1.0)
    dydx = jnp.where(nz, p * safe ** (p - 1.0) * jnp.sign(x), 0.0)
    dydp = jnp.where(nz, y * jnp.log(safe), 0.0)
    return y, dydx * dx + dydp * dp


def _static_pow(ax: jnp.ndarray, p: float) -> jnp.ndarray:
    """ax^p for ax >= 0 and a fixed exponent p > 0, without `pow`.

    XLA's CPU backend lowers float32 `pow` to a scalar libm call (21 % of the HOSM rollout,
    docs/performance.md); these forms vectorise: repeated products for p = 1, 2, 3, sqrt for
    1/2, otherwise exp(p log ax) (0 at ax = 0), within 2.5 (1 + |p ln ax|) float32 ulps of the
    exact power (tests/test_controllers.py; libm's powf with the float32 p: about half that).
    Other dtypes keep `ax ** p`.
    """
    if ax.dtype != jnp.float32:
        return ax**p
    if p in (1.0, 2.0, 3.0):
        y = ax
        for _ in range(int(p) - 1):
            y = y * ax
        return y
    if p == 0.5:
        return jnp.sqrt(ax)
    return jnp.exp(p * jnp.log(ax))


@partial(jax.custom_jvp, nondiff_argnums=(1,))
def _abs_pow_static(x: jnp.ndarray, p: float) -> jnp.ndarray:
    return _static_pow(jnp.abs(x), p)


@_abs_pow_static.defjvp
def _abs_pow_static_jvp(p, primals, tangents):
    (x,), (dx,) = primals, tangents
    ax = jnp.abs(x)
    y = _static_pow(ax, p)
    nz = ax > 0  # as _abs_pow_jvp: derivative 0 at x = 0 (subgradient choice)
    safe = jnp.where(nz, ax, 1.0)
    dydx = jnp.where(nz, p * y / safe * jnp.sign(x), 0.0)
    return y, dydx * dx


def abs_pow(x: jnp.ndarray, p: Any) -> jnp.ndarray:
    """|x|^p with a finite custom JVP at x = 0 (safe power).

    A Python-number exponent p > 0 (every law's case) takes the vectorisable `_static_pow`
    path; an array exponent (differentiable in p) uses `pow`.
    """
    x = jnp.asarray(x)
    if isinstance(p, int | float) and not isinstance(p, bool) and p > 0:
        return _abs_pow_static(x, float(p))
    return _abs_pow(x, jnp.asarray(p, dtype=x.dtype))


def signed_pow(x: jnp.ndarray, p: Any, eps: float = 0.0) -> jnp.ndarray:
    """|x|^p sign(x), the fractional power of the sliding-mode laws, with finite gradients."""
    return abs_pow(x, p) * sign(x, eps)


def saturate(x: jnp.ndarray, limit: jnp.ndarray) -> jnp.ndarray:
    """sigma_a(x) of eq. (25) (with the erratum -a <= x <= a): clip to [-limit, limit]."""
    return jnp.clip(x, -limit, limit)
