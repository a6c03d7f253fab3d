"""Nested-saturation attitude law (Teel 1992), paper eqs. (22)-(26) (roll) and (47) (pitch).

Tracking error x1 = angle - angle_d [rad], x2 = rate - rate_d [rad/s]; design model
x1' = x2, x2' = v - angle_d'' with v = (tau + L_bar) / I (eqs. 14-15, 22-23).
  z1 = k2 k1 x1 + k2 x2,  z2 = k1 x2                                    (24)
  v  = angle_d'' - sigma_a2( z2 + sigma_a1(z1) )                         (26), tracking form
  tau = sat( I v - L_bar )                                              (26)/(47)
sigma_a is the saturation of eq. (25) with the erratum -a <= s <= a.
In z-coordinates z1' = k2 (z2 + w), z2' = k1 w with w = v - angle_d''. Global asymptotic
stability holds for k1, k2 > 0 and a2 > 2 a1 (docs/controllers.md): once |z2| <= a1 + small
(reached because z2' = -k1 sigma_a2(z2 + sigma_a1) opposes z2 whenever |z2| > a1), the outer
saturation is inactive, so z1' = -k2 sigma_a1(z1) -> 0 and then z2 -> 0. The condition is
built in by the parameterisation a2 = 2 a1 + a2_margin with a2_margin > 0.
In the linear region v - angle_d'' = -k1 k2 x1 - (k1 + k2) x2: closed-loop poles -k1, -k2.
a1 / k1 is the largest approach rate |x2| the law commands [rad/s].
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
)


class NestedSaturationGains(NamedTuple):
    """k1, k2 [1/s] (eq. 24); a1 [rad/s^2] inner saturation level; a2_margin [rad/s^2] > 0,
    outer level a2 = 2 a1 + a2_margin. Leaves () or (2,) (roll, pitch)."""

    k1: jnp.ndarray
    k2: jnp.ndarray
    a1: jnp.ndarray
    a2_margin: jnp.ndarray


class NestedSaturationState(NamedTuple):
    """The nested-saturation law is static: no state."""


def outer_level(gains: NestedSaturationGains) -> jnp.ndarray:
    """a2 = 2 a1 + a2_margin [rad/s^2]: the outer saturation level (a2 > 2 a1 for GAS)."""
    return 2.0 * gains.a1 + gains.a2_margin


def make_nested_saturation(
    model: AxisModel, *, eps: float = 0.0, feedforward: bool = True
) -> Controller:
    """Nested saturation (26)/(47) in tracking form.

    feedforward: add I angle_d'' (the paper regulates to a constant angle, where it is 0).
    `eps` is accepted for a uniform factory signature (saturations are not smoothed).
    """
    del eps
    if not isinstance(feedforward, bool):
        raise ValueError(f"feedforward must be true or false, got {feedforward!r}")

    def init(gains: NestedSaturationGains) -> NestedSaturationState:
        return NestedSaturationState()

    def step(
        gains: NestedSaturationGains,
        state: NestedSaturationState,
        meas: AxisMeasurement,
        ref: AxisReference,
        dt: float,
    ) -> tuple[jnp.ndarray, NestedSaturationState]:
        x1 = meas.angle - ref.angle
        x2 = meas.rate - ref.rate
        z1 = gains.k2 * gains.k1 * x1 + gains.k2 * x2  # (24)
        z2 = gains.k1 * x2  # (24)
        w = -saturate(z2 + saturate(z1, gains.a1), outer_level(gains))  # (26), sigma of (25)
        v = w + ref.accel if feedforward else w
        tau = model.inertia * v - model.moment  # (26)/(47)
        return saturate(tau, model.torque_limit), state

    return Controller(init, step)
