"""PID attitude law with anti-windup, paper eqs. (21) (roll) and (46) (pitch).

  e = angle_d - angle,  e' = rate_d - rate,  xi = integral of e  [rad s]
  u   = kp e + ki xi + kd e'                               (21)/(46)
  tau = sat(u)                                             actuator limit
Anti-windup (not in the paper; the actuator saturates, so the integrator must not wind up):
  "back_calculation" (default; Astrom & Hagglund 1995, integrator windup):
      xi' = e + (tau - u) / (ki T_t),  T_t = sqrt(T_i T_d) = sqrt(kd / ki) unless given
  "clamping" (conditional integration): xi' = e, except 0 while the output is saturated and
      e pushes further into the saturation
  "none": xi' = e.
The integrator is advanced with explicit Euler at the control period, after the output is
computed (xi_{k+1} = xi_k + dt xi'_k): in the unsaturated regime this is the textbook
discrete PID with a forward-Euler integrator.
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

ANTI_WINDUP = ("back_calculation", "clamping", "none")


class PIDGains(NamedTuple):
    """kp [N m/rad], ki [N m/(rad s)], kd [N m s/rad]; leaves () or (2,) (roll, pitch)."""

    kp: jnp.ndarray
    ki: jnp.ndarray
    kd: jnp.ndarray


class PIDState(NamedTuple):
    """xi: integral of the angle error [rad s], same shape as the gains."""

    integral: jnp.ndarray


def make_pid(
    model: AxisModel,
    *,
    eps: float = 0.0,
    anti_windup: str = "back_calculation",
    tracking_time: float | None = None,
) -> Controller:
    """PID law (21)/(46) with anti-windup.

    anti_windup: one of ANTI_WINDUP. tracking_time: back-calculation time constant T_t [s];
    None uses Astrom's rule T_t = sqrt(T_i T_d) = sqrt(kd / ki), computed from the gains.
    `eps` is accepted for a uniform factory signature (no sign inside).
    """
    del eps
    if anti_windup not in ANTI_WINDUP:
        raise ValueError(f"anti_windup must be one of {ANTI_WINDUP}, got {anti_windup!r}")
    if tracking_time is not None and (
        isinstance(tracking_time, bool)
        or not isinstance(tracking_time, int | float)
        or not 0 < tracking_time < float("inf")
    ):
        raise ValueError(f"tracking_time must be > 0, got {tracking_time}")

    def init(gains: PIDGains) -> PIDState:
        return PIDState(jnp.zeros_like(jnp.asarray(gains.kp)))

    def step(
        gains: PIDGains,
        state: PIDState,
        meas: AxisMeasurement,
        ref: AxisReference,
        dt: float,
    ) -> tuple[jnp.ndarray, PIDState]:
        e = ref.angle - meas.angle
        e_dot = ref.rate - meas.rate
        u = gains.kp * e + gains.ki * state.integral + gains.kd * e_dot  # (21)/(46)
        tau = saturate(u, model.torque_limit)
        if anti_windup == "back_calculation":
            t_t = jnp.sqrt(gains.kd / gains.ki) if tracking_time is None else tracking_time
            xi_dot = e + (tau - u) / (gains.ki * t_t)  # Astrom & Hagglund back-calculation
        elif anti_windup == "clamping":
            pushing = (u != tau) & (jnp.sign(e) == jnp.sign(u))
            xi_dot = jnp.where(pushing, 0.0, e)  # conditional integration
        else:
            xi_dot = e
        return tau, PIDState(state.integral + dt * xi_dot)

    return Controller(init, step)
