"""First-order sliding-mode attitude law, paper eqs. (27) (roll) and (48) (pitch).

Tracking error e = angle - angle_d [rad], e' = rate - rate_d [rad/s] (the paper regulates
to a constant angle_d and writes s = p + k1 (phi - phi_d)).
  s   = e' + k1 e                                              sliding variable [rad/s]
  s'  = (tau + L_bar + k_* w) / I - angle_d'' + k1 e'           along (14)-(15)
  tau = sat( -L_bar + I [ angle_d'' - k1 e' - beta1 sign(s) ] )   (27)/(48), corrected
so that s' = -beta1 sign(s) + k_* w / I: s reaches 0 in finite time when beta1 > |k_* w| / I,
then e' = -k1 e. Erratum (docs/controllers.md, C3): (27) prints -k1 (phi - phi_d) where the
equivalent control needs -k1 (p - p_d), and omits the feed-forward angle_d''.
With sampling dt the sliding is "quasi": |s| ~ (beta1 + |k_* w|/I) dt, |e| ~ that / k1.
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


class SMCGains(NamedTuple):
    """k1 [1/s] sliding-surface slope; beta1 [rad/s^2] switching gain. Leaves () or (2,)."""

    k1: jnp.ndarray
    beta1: jnp.ndarray


class SMCState(NamedTuple):
    """The first-order sliding-mode law is static: no state."""


def sliding_variable(k1, meas: AxisMeasurement, ref: AxisReference):
    """s = (rate - rate_d) + k1 (angle - angle_d) [rad/s], the manifold under eq. (26)."""
    return (meas.rate - ref.rate) + k1 * (meas.angle - ref.angle)


def make_smc(model: AxisModel, *, eps: float = 0.0) -> Controller:
    """First-order SMC (27)/(48), corrected. eps: 0 exact sign, > 0 tanh(s / eps) [rad/s]."""

    def init(gains: SMCGains) -> SMCState:
        return SMCState()

    def step(
        gains: SMCGains,
        state: SMCState,
        meas: AxisMeasurement,
        ref: AxisReference,
        dt: float,
    ) -> tuple[jnp.ndarray, SMCState]:
        s = sliding_variable(gains.k1, meas, ref)
        e_dot = meas.rate - ref.rate
        v = ref.accel - gains.k1 * e_dot - gains.beta1 * sign(s, eps)  # (27)/(48) corrected
        tau = -model.moment + model.inertia * v
        return saturate(tau, model.torque_limit), state

    return Controller(init, step)
