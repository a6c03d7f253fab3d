"""Fixed-step integrators as pure functions (jittable, differentiable).

A vector field is `f(x, u) -> x'` with `u` held constant over the step (sample-and-hold).
`hold_and_substep` applies one held input over `n` plant sub-steps of `dt / n`.
Precision follows the inputs: float32 by default, float64 under `jax.enable_x64`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

VectorField = Callable[[jnp.ndarray, Any], jnp.ndarray]
Stepper = Callable[[VectorField, jnp.ndarray, Any, Any], jnp.ndarray]


def rk4_step(f: VectorField, x: jnp.ndarray, u: Any, dt: Any) -> jnp.ndarray:
    """Classical 4th-order Runge-Kutta step (global error O(dt^4))."""
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def euler_step(f: VectorField, x: jnp.ndarray, u: Any, dt: Any) -> jnp.ndarray:
    """Explicit Euler step (global error O(dt)); used for the sliding-mode differentiators."""
    return x + dt * f(x, u)


def make_semi_implicit_euler(position_idx: jnp.ndarray, velocity_idx: jnp.ndarray) -> Stepper:
    """Semi-implicit (symplectic) Euler for a state split into positions and velocities.

    The velocities are advanced first with the full derivative at x, then the positions with the
    derivative evaluated at the updated velocities (global error O(dt), bounded energy drift).
    For the 12-state: positions (x, y, z, phi, theta, psi), velocities (xdot, ydot, zdot, p, q, r).
    """
    pos = jnp.asarray(position_idx)
    vel = jnp.asarray(velocity_idx)

    def step(f: VectorField, x: jnp.ndarray, u: Any, dt: Any) -> jnp.ndarray:
        x_v = x.at[vel].add(dt * f(x, u)[vel])
        return x_v.at[pos].add(dt * f(x_v, u)[pos])

    return step


semi_implicit_euler_12 = make_semi_implicit_euler(
    jnp.array([0, 1, 2, 6, 7, 8]), jnp.array([3, 4, 5, 9, 10, 11])
)


def hold_and_substep(
    stepper: Stepper, f: VectorField, x: jnp.ndarray, u: Any, dt: Any, n: int
) -> jnp.ndarray:
    """Integrate over one control period dt with u held, in `n` (static) sub-steps of dt / n."""
    h = dt / n
    if n == 1:
        return stepper(f, x, u, h)
    return jax.lax.fori_loop(0, n, lambda _, xi: stepper(f, xi, u, h), x)
