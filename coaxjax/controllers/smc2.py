"""Second-order sliding-mode attitude laws, paper eqs. (30) (roll) and (49) (pitch), and two
genuine 2-sliding algorithms, on the sliding variable of smc.py.

Tracking error e = angle - angle_d, e' = rate - rate_d; s = e' + k1 e (as in smc.py), which has
relative degree 1: with tau = -L_bar + I [angle_d'' - k1 e' + u] (the corrected equivalent
control of (27), erratum C5), s' = u + d, d = k_* w / I (gust; plus model mismatch).

form "paper" (eq. (30)/(49) as printed; NOT a second-order sliding-mode algorithm):
  u = -beta1 sign(s) - beta2 sign(z1)          z1: Levant-1 estimate of s'   (28)-(30)
  sign(s') goes straight into the torque of a relative-degree-1 s: s' itself switches, so only
  s = 0 is reached (a first-order sliding mode with accuracy |s| ~ tau, like smc.py).
  Reaching needs beta1 - beta2 > |d| (while sign(s') = -sign(s), s' = -(beta1 - beta2) sign s + d).
form "super_twisting" (default; Levant 1993, 1998; Shtessel et al. 2014 sec. 4.3):
  u = -beta1 |s|^(1/2) sign(s) + v,   v' = -beta2 sign(s)
  u is continuous, its derivative switches: s = s' = 0 in finite time when |d'| <= C and
  beta1 = 1.5 sqrt(C), beta2 = 1.1 C (Levant 1998/2003's choice, Shtessel et al. 2014 (4.41)).
  Needs no differentiator (L is not used).
form "twisting" (Levant 1993; Shtessel et al. 2014 sec. 4.2), on u' with Levant's first-order
  differentiator for s' (Levant 2003, output feedback):
  u' = -beta1 sign(s) - beta2 sign(z1),  s'' = u' + d'
  finite-time s = s' = 0 when |d'| <= C, beta1 - beta2 > C and beta2 > C (the conditions with
  K_m = K_M = 1: (beta1 + beta2) - C > (beta1 - beta2) + C and (beta1 - beta2) > C).
  L bounds |s''| <= beta1 + beta2 + C.
2-sliding accuracy with sampling step tau (Levant 1993, 2003): |s| ~ tau^2, |s'| ~ tau
(tests/test_sliding_accuracy.py measures the exponents).
The integrated u (super_twisting: v; twisting: u) is kept within the actuator range
(|I u| <= torque limit + |L_bar|; the integrator stops at the bound: anti-windup).
The differentiator state is set to (s, 0) at the first sample; at sample k the law uses the
estimate of s'(t_k) (from samples up to k-1) and then feeds s(t_k) to the differentiator.
Gains: SMC2Gains(k1, beta1, beta2, L) for every form, their meaning per form above; each form
has its default file (configs/gains/smc2.toml: super_twisting, smc2_paper.toml, smc2_twisting.toml).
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
    signed_pow,
)
from coaxjax.controllers.differentiators import (
    Levant1State,
    boundary_scale,
    check_n_sub,
    levant1_step,
)
from coaxjax.controllers.smc import sliding_variable

FORMS = ("super_twisting", "twisting", "paper")


class SMC2Gains(NamedTuple):
    """k1 [1/s]; beta1, beta2: switching gains (paper: [rad/s^2]; super_twisting: beta1
    [rad^(1/2) s^(-3/2)] on |s|^(1/2), beta2 [rad/s^3]; twisting: [rad/s^3] on u');
    L [rad/s^3] differentiator constant (unused by super_twisting). Leaves () or (2,)."""

    k1: jnp.ndarray
    beta1: jnp.ndarray
    beta2: jnp.ndarray
    L: jnp.ndarray


class SMC2State(NamedTuple):
    """diff: Levant-1 estimates of (s, s'); u [rad/s^2]: the integrated part of the control
    (super_twisting: v; twisting: u; paper: 0); started: False until the first sample."""

    diff: Levant1State
    u: jnp.ndarray
    started: jnp.ndarray


def make_smc2(
    model: AxisModel, *, eps: float = 0.0, form: str = "super_twisting", n_sub: int = 1
) -> Controller:
    """Second-order SMC: form "super_twisting" (default), "twisting" or "paper" ((30)/(49) as
    printed, corrected as (27)); see the module docstring.

    eps: 0 exact signs, > 0 tanh boundary layers of width eps [rad/s] on s and sqrt(L eps) on
    s' (as in the differentiator); n_sub: static Euler sub-steps of the differentiator per
    control period (1 = Levant's sampled differentiator, see docs/controllers.md).
    """
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    check_n_sub(n_sub)

    def init(gains: SMC2Gains) -> SMC2State:
        zero = jnp.zeros_like(jnp.asarray(gains.k1))
        return SMC2State(Levant1State(zero, zero), zero, jnp.zeros(zero.shape, bool))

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
        sign_s = sign(s, eps)
        sign_ds = sign(z.z1 / boundary_scale(gains.L, eps, 1, 1), eps)
        e_dot = meas.rate - ref.rate
        u_max = (model.torque_limit + jnp.abs(model.moment)) / model.inertia
        if form == "paper":
            u, u_next = -gains.beta1 * sign_s - gains.beta2 * sign_ds, state.u  # (30)/(49)
        elif form == "super_twisting":
            # Levant 1993: u = -beta1 |s|^(1/2) sign s + v, v' = -beta2 sign s (explicit Euler)
            u = -gains.beta1 * signed_pow(s, 0.5, eps) + state.u
            u_next = jnp.clip(state.u - dt * gains.beta2 * sign_s, -u_max, u_max)
        else:  # twisting, Levant 1993: u' = -beta1 sign s - beta2 sign s', u held over dt
            u = state.u
            u_next = jnp.clip(state.u - dt * (gains.beta1 * sign_s + gains.beta2 * sign_ds),
                              -u_max, u_max)  # fmt: skip
        v = ref.accel - gains.k1 * e_dot + u  # equivalent control corrected as (27), C5
        tau = -model.moment + model.inertia * v
        diff = levant1_step(z, s, gains.L, dt, n_sub, eps)  # (28)-(29)
        new = SMC2State(diff, u_next, jnp.ones_like(state.started))
        return saturate(tau, model.torque_limit), new

    return Controller(init, step)
