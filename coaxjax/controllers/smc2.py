"""Second-order sliding-mode attitude law, paper eqs. (30) (roll) and (49) (pitch), with
Levant's first-order robust exact differentiator (28)-(29) estimating s'.

Tracking error e = angle - angle_d, e' = rate - rate_d; s = e' + k1 e (as in smc.py).
  (z0, z1) = Levant-1 differentiator of s with Lipschitz constant L (|s''| <= L)  (28)-(29)
  tau = sat( -L_bar + I [ angle_d'' - k1 e' - beta1 sign(s) - beta2 sign(z1) ] )   (30)/(49)
The same erratum as (27) applies (-k1 e' instead of -k1 e, plus the feed-forward angle_d'').
s is measured exactly (it is computed from the measurement), z1 estimates s'. Reaching needs
beta1 - beta2 > |k_* w| / I (while sign(s') = -sign(s), s' = -(beta1 - beta2) sign(s) + k_* w/I).
The differentiator state is set to (s, 0) at the first sample; at sample k the law uses the
estimate of s'(t_k) (from samples up to k-1) and then feeds s(t_k) to the differentiator.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from coaxjax.controllers.base import (
    AxisMeasurement,
    AxisModel,
    AxisReference,
    Controller,
    saturate,
    sign,
)
from coaxjax.controllers.differentiators import (
    Levant1State,
    boundary_scale,
    check_n_sub,
    levant1_step,
)
from coaxjax.controllers.smc import sliding_variable


class SMC2Gains(NamedTuple):
    """k1 [1/s]; beta1, beta2 [rad/s^2] switching gains; L [rad/s^3] differentiator constant."""

    k1: jnp.ndarray
    beta1: jnp.ndarray
    beta2: jnp.ndarray
    L: jnp.ndarray


class SMC2State(NamedTuple):
    """diff: Levant-1 estimates of (s, s'); started: False until the first sample is seen."""

    diff: Levant1State
    started: jnp.ndarray


def make_smc2(model: AxisModel, *, eps: float = 0.0, n_sub: int = 1) -> Controller:
    """Second-order SMC (30)/(49), corrected.

    eps: 0 exact signs, > 0 tanh boundary layers of width eps [rad/s] on s and sqrt(L eps) on
    s' (as in the differentiator); n_sub: static Euler sub-steps of the differentiator per
    control period (1 = Levant's sampled differentiator, see docs/controllers.md).
    """
    check_n_sub(n_sub)

    def init(gains: SMC2Gains) -> SMC2State:
        zero = jnp.zeros_like(jnp.asarray(gains.k1))
        return SMC2State(Levant1State(zero, zero), jnp.zeros(zero.shape, bool))

    def step(
        gains: SMC2Gains,
        state: SMC2State,
        meas: AxisMeasurement,
        ref: AxisReference,
        dt: float,
    ) -> tuple[jnp.ndarray, SMC2State]:
        s = sliding_variable(gains.k1, meas, ref)
        z = Levant1State(
            jnp.where(state.started, state.diff.z0, s),
            jnp.where(state.started, state.diff.z1, 0.0),
        )
        e_dot = meas.rate - ref.rate
        v = (
            ref.accel
            - gains.k1 * e_dot
            - gains.beta1 * sign(s, eps)
            - gains.beta2 * sign(z.z1 / boundary_scale(gains.L, eps, 1, 1), eps)
        )  # (30)/(49) corrected
        tau = -model.moment + model.inertia * v
        diff = levant1_step(z, s, gains.L, dt, n_sub, eps)  # (28)-(29)
        return saturate(tau, model.torque_limit), SMC2State(diff, jnp.ones_like(state.started))

    return Controller(init, step)
