"""Adaptive backstepping attitude law with a gust-torque estimate, paper eqs. (35)-(44)
(roll) and (51)-(53) (pitch).

  e  = angle - angle_d                         (paper: e_phi = phi - phi_d)
  a1 = angle_d' - k1 e                         virtual rate (under eq. 37)
  z2 = rate - a1 = e' + k1 e                   [rad/s]
  tau = sat( -L_bar - k_* w_hat + I [ angle_d'' - k1 e' - e - k2 z2 ] )     (42)/(51)
  d/dt (k_* w_hat) = gamma z2 / I              derived from (38), replaces the garbled (44)
With V2 = e^2/2 + z2^2/2 + (k_* w - k_* w_hat)^2 / (2 gamma) (38) and constant w,
V2' = -k1 e^2 - k2 z2^2 (43). The state holds the torque estimate kw_hat = k_* w_hat [N m]
(no division by k_*, which may be 0); w_hat = kw_hat / k_* (see `gust_estimate`).
Units: the "-e" term of (42) has an implicit 1 s^-2; gamma is in (N m s / rad)^2.
The linearised error dynamics (e, z2, kw_tilde) have the characteristic polynomial
  s^3 + (k1 + k2) s^2 + (k1 k2 + 1 + gamma / I^2) s + k1 gamma / I^2.
Optional projection (off by default): kw_hat is kept in [-kw_max, kw_max] [N m]; the clipped
Euler update is the discrete projection onto that interval (projection modification,
Ioannou & Sun 1996).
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


class AdaptiveBacksteppingGains(NamedTuple):
    """k1 [1/s], k2 [1/s], gamma [(N m s/rad)^2] adaptation gain. Leaves () or (2,)."""

    k1: jnp.ndarray
    k2: jnp.ndarray
    gamma: jnp.ndarray


class AdaptiveBacksteppingState(NamedTuple):
    """kw_hat: estimate of the gust torque k_* w [N m], same shape as the gains."""

    kw_hat: jnp.ndarray


def gust_estimate(state: AdaptiveBacksteppingState, model: AxisModel) -> jnp.ndarray:
    """w_hat = kw_hat / k_* [m/s] (0 where k_* = 0)."""
    ks = jnp.asarray(model.k_star)
    safe = jnp.where(ks == 0, 1.0, ks)
    return jnp.where(ks == 0, 0.0, state.kw_hat / safe)


def make_adaptive_backstepping(
    model: AxisModel, *, eps: float = 0.0, kw_max: float | None = None
) -> Controller:
    """Adaptive backstepping (42)/(51) with the adaptation law derived from (38).

    kw_max: optional projection bound on |k_* w_hat| [N m] (None: no projection).
    `eps` is accepted for a uniform factory signature (no sign inside).
    """
    del eps
    if kw_max is not None and (
        isinstance(kw_max, bool)
        or not isinstance(kw_max, int | float)
        or not 0 < kw_max < float("inf")
    ):
        raise ValueError(f"kw_max must be > 0, got {kw_max}")

    def init(gains: AdaptiveBacksteppingGains) -> AdaptiveBacksteppingState:
        return AdaptiveBacksteppingState(jnp.zeros_like(jnp.asarray(gains.k1)))

    def step(
        gains: AdaptiveBacksteppingGains,
        state: AdaptiveBacksteppingState,
        meas: AxisMeasurement,
        ref: AxisReference,
        dt: float,
    ) -> tuple[jnp.ndarray, AdaptiveBacksteppingState]:
        e = meas.angle - ref.angle
        e_dot = meas.rate - ref.rate
        z2 = e_dot + gains.k1 * e  # z2 = rate - alpha1, alpha1 = rate_d - k1 e
        v = ref.accel - gains.k1 * e_dot - e - gains.k2 * z2  # (42)/(51)
        tau = -model.moment - state.kw_hat + model.inertia * v
        kw_hat = state.kw_hat + dt * gains.gamma * z2 / model.inertia  # from (38), cf. (44)/(53)
        if kw_max is not None:
            kw_hat = jnp.clip(kw_hat, -kw_max, kw_max)
        return saturate(tau, model.torque_limit), AdaptiveBacksteppingState(kw_hat)

    return Controller(init, step)
