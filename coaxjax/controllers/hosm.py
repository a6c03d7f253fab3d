"""High-order sliding-mode attitude law, paper eqs. (34) (roll) and (50) (pitch), with
Levant's second-order robust exact differentiator (31)-(33) in its corrected form.

Tracking error e = angle - angle_d, e' = rate - rate_d; s = e' + k1 e (as in smc.py).
  (z0, z1, z2) = Levant-2 differentiator of s, L bounds |s'''|          (31)-(33) corrected
  psi = s'' + 2 (|s'|^3 + |s|^2)^(1/6) sign(s' + |s|^(2/3) sign(s))     with s' = z1, s'' = z2
  form "paper":  tau = sat( -L_bar + I [ angle_d'' - k1 e' - alpha psi ] )        (34)/(50)
  form "levant": tau = sat( -L_bar + I [ angle_d'' - k1 e' - alpha sign(psi) ] )
                 (Levant 2003, nested 3-sliding controller)
The same erratum as (27) applies (-k1 e' instead of -k1 e, plus the feed-forward angle_d'').
s is measured exactly; z1, z2 estimate s', s''. Units: (34) mixes powers of s; it is
dimensionally consistent only with s measured in rad/s and time in s, as here.
The differentiator state is set to (s, 0, 0) at the first sample; at sample k the law uses
the estimates for t_k (from samples up to k-1), then feeds s(t_k) to the differentiator.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from coaxjax.controllers.base import (
    AxisMeasurement,
    AxisModel,
    AxisReference,
    Controller,
    abs_pow,
    saturate,
    sign,
    signed_pow,
)
from coaxjax.controllers.differentiators import Levant2State, levant2_step
from coaxjax.controllers.smc import sliding_variable

FORMS = ("paper", "levant")


class HOSMGains(NamedTuple):
    """k1 [1/s]; alpha (paper form: [s]; Levant form: [rad/s^2]); L [rad/s^4]."""

    k1: jnp.ndarray
    alpha: jnp.ndarray
    lam: jnp.ndarray
    L: jnp.ndarray


class HOSMState(NamedTuple):
    """diff: Levant-2 estimates of (s, s', s''); u [rad/s^2], u_dot [rad/s^3]: the switching
    part of the control and its derivative; started: False until the first sample."""

    diff: Levant2State
    u: jnp.ndarray
    u_dot: jnp.ndarray
    started: jnp.ndarray


def nested_3sliding(s, s_dot, s_ddot, eps: float = 0.0):
    """psi = s'' + 2 (|s'|^3 + |s|^2)^(1/6) sign(s' + |s|^(2/3) sign s) (eq. 34, Levant 2003)."""
    n = abs_pow(abs_pow(s_dot, 3.0) + abs_pow(s, 2.0), 1.0 / 6.0)
    return s_ddot + 2.0 * n * sign(s_dot + signed_pow(s, 2.0 / 3.0, eps), eps)


def make_hosm(
    model: AxisModel, *, eps: float = 0.0, form: str = "paper", n_sub: int = 1
) -> Controller:
    """HOSM (34)/(50), corrected. form: "paper" (default) or "levant"; eps: 0 exact signs,
    > 0 tanh boundary layer (law and differentiator); n_sub: Euler sub-steps per period."""
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")

    def init(gains: HOSMGains) -> HOSMState:
        zero = jnp.zeros_like(jnp.asarray(gains.k1))
        return HOSMState(Levant2State(zero, zero, zero), zero, zero, jnp.zeros(zero.shape, bool))

    def step(
        gains: HOSMGains,
        state: HOSMState,
        meas: AxisMeasurement,
        ref: AxisReference,
        dt: float,
    ) -> tuple[jnp.ndarray, HOSMState]:
        s = sliding_variable(gains.k1, meas, ref)
        z = Levant2State(
            jnp.where(state.started, state.diff.z0, s),
            jnp.where(state.started, state.diff.z1, 0.0),
            jnp.where(state.started, state.diff.z2, 0.0),
        )
        psi = nested_3sliding(s, z.z1 / gains.lam, z.z2 / gains.lam**2, eps)
        sw = psi if form == "paper" else sign(psi, eps)
        u_ddot = -gains.alpha * sw  # (34)/(50): the 3-sliding term drives u''
        e_dot = meas.rate - ref.rate
        v = ref.accel - gains.k1 * e_dot + state.u  # (34)/(50) corrected
        tau = -model.moment + model.inertia * v
        diff = levant2_step(z, s, gains.L, dt, n_sub, eps)  # (31)-(33) corrected
        u = state.u + dt * state.u_dot + 0.5 * dt**2 * u_ddot  # exact for u'' held over dt
        u_dot = state.u_dot + dt * u_ddot
        # anti-windup: |I u| cannot exceed the actuator range, and u' stops at the bound
        u_max = (model.torque_limit + jnp.abs(model.moment)) / model.inertia
        u_dot = jnp.where(jnp.abs(u) > u_max, jnp.where(u * u_dot > 0, 0.0, u_dot), u_dot)
        u = jnp.clip(u, -u_max, u_max)
        new = HOSMState(diff, u, u_dot, jnp.ones_like(state.started))
        return saturate(tau, model.torque_limit), new

    return Controller(init, step)
