"""High-order (3-)sliding-mode attitude law, paper eqs. (34) (roll) and (50) (pitch) with the
outer sign the paper omits (Levant's nested 3-sliding law, the default), and (34) as printed,
which is a continuous law (form "paper_continuous", not a sliding mode); both with Levant's
second-order robust exact differentiator (31)-(33) in its corrected form.

Tracking error e = angle - angle_d, e' = rate - rate_d; s = e' + k1 e (as in smc.py), which
has relative degree 1 (s' contains tau). With the 3-sliding expression (Levant 2003)
  psi(s, s', s'') = s'' + 2 (|s'|^3 + |s|^2)^(1/6) sign(s' + |s|^(2/3) sign(s))
evaluated on the time-scaled derivatives psi_lam = psi(s, z1 / lam, z2 / lam^2)
(z1, z2: Levant-2 estimates of s', s''; lam [1/s] is Levant's homogeneous time scale, lam = 1
gives the printed coefficients; homogeneity, see docs/controllers.md):
  form "levant" (default): g = -alpha sign(psi_lam)   Levant's nested 3-sliding controller
      ((34) corrected with its outer sign). Integrated (below), s''' = g + d'' and s = s' =
      s'' = 0 in finite time for alpha large enough against |d''|, with the sampled accuracy
      |s| ~ tau^3, |s'| ~ tau^2, |s''| ~ tau (Levant 2003; tests/test_sliding_accuracy.py).
  form "paper_continuous": g = -alpha psi_lam          (34)/(50) as printed (no outer sign).
      Integrated, s''' = -alpha s'' - 2 alpha N sign(...) + d'' (N the bracket's 1/6 power):
      not homogeneous of negative degree, so no finite-time convergence, and the switching
      term vanishes at the origin: a continuous law with double integral action.
realization "integrated" (default): g drives the second derivative of the switching part u of
  the control (artificial increase of the relative degree to 3, Levant 2003 "chattering
  removal"; Shtessel et al. 2014), so that s''' = g + (gust terms) / I:
      u'' = g,   tau = sat( -L_bar + I [ angle_d'' - k1 e' + u ] )
  u and u' are integrated exactly over the held period; |I u| is kept within the actuator
  range (anti-windup: u' is stopped at the bound).
realization "direct": tau = sat( -L_bar + I [ angle_d'' - k1 e' + g ] ), (34) read literally;
  s'' then contains tau', an algebraic loop through the differentiator (docs/controllers.md,
  erratum C5: it does not converge with any gains tried). Kept to document why.
The same erratum as (27) applies (-k1 e' instead of -k1 (phi - phi_d), feed-forward angle_d'').
L bounds |s'''|: |u''| = alpha (levant) or alpha |psi_lam| (paper_continuous), plus gust terms.
Default gains per form: configs/gains/hosm.toml (levant), hosm_paper_continuous.toml.
At sample k the law uses the differentiator's estimates for t_k (from samples up to k-1),
then feeds s(t_k) to it; the differentiator starts at (s, 0, 0) at the first sample.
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
from coaxjax.controllers.differentiators import Levant2State, check_n_sub, levant2_step
from coaxjax.controllers.smc import sliding_variable

FORMS = ("levant", "paper_continuous")
REALIZATIONS = ("integrated", "direct")


class HOSMGains(NamedTuple):
    """k1 [1/s] surface slope; alpha: 3-sliding gain (integrated realization: Levant form
    [rad/s^4], paper_continuous [rad/s^3 per unit psi]); lam [1/s] time scale; L [rad/s^4] bound on
    |s'''| for the differentiator. Leaves () or (2,) (roll, pitch)."""

    k1: jnp.ndarray
    alpha: jnp.ndarray
    lam: jnp.ndarray
    L: jnp.ndarray


class HOSMState(NamedTuple):
    """diff: Levant-2 estimates of (s, s', s''); u [rad/s^2], u_dot [rad/s^3]: switching part
    of the control and its derivative (integrated realization); started: first sample seen."""

    diff: Levant2State
    u: jnp.ndarray
    u_dot: jnp.ndarray
    started: jnp.ndarray


def nested_3sliding(s, s_dot, s_ddot, eps: float = 0.0):
    """psi = s'' + 2 (|s'|^3 + |s|^2)^(1/6) sign(s' + |s|^(2/3) sign s) (eq. 34, Levant 2003).

    eps > 0: boundary layers eps on s and, by the homogeneity weights (3, 2, 1) of
    (s, s', s''), eps^(2/3) on the weight-2 argument of the outer sign.
    """
    n = abs_pow(abs_pow(s_dot, 3.0) + abs_pow(s, 2.0), 1.0 / 6.0)
    arg = s_dot + signed_pow(s, 2.0 / 3.0, eps)
    return s_ddot + 2.0 * n * sign(arg, eps ** (2.0 / 3.0))


def make_hosm(
    model: AxisModel,
    *,
    eps: float = 0.0,
    form: str = "levant",
    realization: str = "integrated",
    n_sub: int = 1,
) -> Controller:
    """HOSM (34)/(50), corrected (see module docstring).

    form: "levant" (default, 3-sliding) or "paper_continuous" ((34) as printed, continuous);
    realization: "integrated" (default) or "direct";
    eps: 0 exact signs, > 0 tanh boundary layers (width eps [rad/s] on s, scaled by
    homogeneity for the other signs and inside the differentiator);
    n_sub: static Euler sub-steps of the differentiator per control period.
    """
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    if realization not in REALIZATIONS:
        raise ValueError(f"realization must be one of {REALIZATIONS}, got {realization!r}")
    check_n_sub(n_sub)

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
        psi = nested_3sliding(s, z.z1 / gains.lam, z.z2 / gains.lam**2, eps)  # (34), time-scaled
        # (34)/(50); Levant's outer sign has weight 1: boundary layer eps^(1/3)
        g = -gains.alpha * (psi if form == "paper_continuous" else sign(psi, eps ** (1.0 / 3.0)))
        e_dot = meas.rate - ref.rate
        u_now = state.u if realization == "integrated" else g
        v = ref.accel - gains.k1 * e_dot + u_now  # (34)/(50), corrected as (27)
        tau = -model.moment + model.inertia * v
        diff = levant2_step(z, s, gains.L, dt, n_sub, eps)  # (31)-(33) corrected
        if realization == "integrated":
            u = state.u + dt * state.u_dot + 0.5 * dt**2 * g  # exact for u'' = g held over dt
            u_dot = state.u_dot + dt * g
            # anti-windup: |I u| stays within the actuator range, u' stops at the bound
            u_max = (model.torque_limit + jnp.abs(model.moment)) / model.inertia
            u_dot = jnp.where((jnp.abs(u) >= u_max) & (u * u_dot > 0), 0.0, u_dot)
            u = jnp.clip(u, -u_max, u_max)
        else:
            u, u_dot = state.u, state.u_dot
        new = HOSMState(diff, u, u_dot, jnp.ones_like(state.started))
        return saturate(tau, model.torque_limit), new

    return Controller(init, step)
