"""The tuning objective: per-realisation cost, risk measure, training and held-out keys.

Part of the `coaxjax.tune` package (its docstring and docs/tuning.md describe the method).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from coaxjax.config import (
    Scenario,
)
from coaxjax.metrics import Metrics
from coaxjax.rollout import make_batch_rollout, realisation_keys
from coaxjax.tune.config import ObjectiveSpec, TuneConfig

# --------------------------------------------------------------------------------------------
# Objective
# --------------------------------------------------------------------------------------------


def realisation_cost(
    m: Metrics, u_limit: jnp.ndarray, spec: ObjectiveSpec, duration: float, t0: float
) -> jnp.ndarray:
    """Cost c_i of one realisation [deg^2] (module docstring); leaves of `m` any shape.

    u_limit: (2,) torque limits (roll, pitch) [N m]. A failed realisation costs
    P (1 + lost fraction of [t0, T]); its partial metrics are not used (no gradient from it).
    """
    e2 = m.l2_error_roll**2 + m.l2_error_pitch**2  # eq. (54) squared, deg^2
    u2 = (m.l2_effort_roll / u_limit[0]) ** 2 + (m.l2_effort_pitch / u_limit[1]) ** 2  # (55)
    c = e2 + spec.lambda_effort * u2 + spec.position_weight * m.rms_position_error**2
    t_fail = jnp.nan_to_num(m.failure_time, nan=duration)
    lost = jnp.clip((duration - t_fail) / (duration - t0), 0.0, 1.0)
    return jnp.where(m.failed, spec.failure_penalty * (1.0 + lost), c)


def risk_measure(costs: jnp.ndarray, spec: ObjectiveSpec) -> jnp.ndarray:
    """Mean or CVaR_alpha over the last axis (N realisations): CVaR = mean of the worst
    k = ceil((1 - alpha) N) costs, the empirical CVaR (Rockafellar & Uryasev 2000) when
    (1 - alpha) N is an integer. Differentiable almost everywhere (sort)."""
    if spec.risk == "mean":
        return jnp.mean(costs, axis=-1)
    n = costs.shape[-1]
    k = max(1, math.ceil((1.0 - spec.cvar_level) * n - 1e-9))
    return jnp.mean(jnp.sort(costs, axis=-1)[..., n - k :], axis=-1)


class Evaluation(NamedTuple):
    """objective: () J; per_intensity: (J,) risk at each training intensity; costs: (J, N);
    metrics: Metrics with (J, N) leaves."""

    objective: jnp.ndarray
    per_intensity: jnp.ndarray
    costs: jnp.ndarray
    metrics: Metrics


def make_cost(
    scenario: Scenario, controller: str, spec: ObjectiveSpec, *, eps: float = 0.0
) -> Callable[[Any, jnp.ndarray, jnp.ndarray], Evaluation]:
    """f(gains, keys (J, N), intensities (J,)) -> Evaluation, the objective of a gain pytree
    over J intensities x N gust realisations (pure, jittable, differentiable in the gains)."""
    batch = make_batch_rollout(scenario, controller, eps=eps)  # N realisations as lanes
    v = scenario.vehicle
    duration, t0 = scenario.n_steps * scenario.control_dt, scenario.t0

    def f(gains, keys, intensities) -> Evaluation:
        m = jax.vmap(lambda ks, x: batch(gains, ks, x))(keys, intensities)
        u_limit = jnp.stack([v.tau_phi_max, v.tau_theta_max]).astype(m.l2_effort_roll.dtype)
        costs = realisation_cost(m, u_limit, spec, duration, t0)
        risk = risk_measure(costs, spec)
        return Evaluation(jnp.mean(risk), risk, costs, m)

    return f


def training_keys(cfg: TuneConfig, iteration: Any) -> jnp.ndarray:
    """(J, N) gust keys of training iteration k: realisation_keys(seed, j, k N + i)."""
    idx = iteration * cfg.realisations + jnp.arange(cfg.realisations)
    return jnp.stack([realisation_keys(cfg.seed, j, idx) for j in range(len(cfg.intensities))])


def evaluation_keys(seed: int, cfg: TuneConfig) -> jnp.ndarray:
    """(J, M) keys realisation_keys(seed, j, i), i < M = cfg.heldout_realisations.

    With the held-out seed: the held-out set (never trained on). With the training seed: the
    first M training realisations (those of iterations 0 .. M/N - 1), the in-sample set.
    """
    idx = np.arange(cfg.heldout_realisations)
    return jnp.stack([realisation_keys(seed, j, idx) for j in range(len(cfg.intensities))])
