"""PD attitude law, paper eqs. (20) (roll) and (45) (pitch).

  e = angle_d - angle,  e' = rate_d - rate             (paper: e_phi = phi_d - phi)
  tau = sat( kp e + kd e' )                            (20)/(45), sat at the actuator limit

No cancellation of L_bar / M_bar: a constant moment d leaves the steady offset
angle - angle_d = d / kp (paper appendix A, eq. A5-A6).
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


class PDGains(NamedTuple):
    """kp [N m/rad], kd [N m s/rad]; leaves () or (2,) (roll, pitch)."""

    kp: jnp.ndarray
    kd: jnp.ndarray


class PDState(NamedTuple):
    """The PD law is static: no state."""


def make_pd(model: AxisModel, *, eps: float = 0.0) -> Controller:
    """PD law (20)/(45). `eps` is accepted for a uniform factory signature (no sign inside)."""
    del eps

    def init(gains: PDGains) -> PDState:
        return PDState()

    def step(
        gains: PDGains,
        state: PDState,
        meas: AxisMeasurement,
        ref: AxisReference,
        dt: float,
    ) -> tuple[jnp.ndarray, PDState]:
        e = ref.angle - meas.angle
        e_dot = ref.rate - meas.rate
        tau = gains.kp * e + gains.kd * e_dot  # (20)/(45)
        return saturate(tau, model.torque_limit), state

    return Controller(init, step)
