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
    m: Metrics,
    u_limit: jnp.ndarray,
    spec: ObjectiveSpec,
    duration: float,
    t0: float,
    lambda_effort: Any = None,
) -> jnp.ndarray:
    """Cost c_i of one realisation [deg^2] (module docstring); leaves of `m` any shape.

    u_limit: (2,) torque limits (roll, pitch) [N m]. A failed realisation costs
    P (1 + lost), lost = (T - t_fail) / (T - t0) the time after the failure in window lengths:
    1 at t0, above 1 for a failure before it (burn-in included; at most 1 + (B + t0) / (T - t0)
    for a burn-in B), so the penalty keeps falling with the failure time over the whole flight;
    its partial metrics are not used (no gradient from it). lambda_effort (traced, e.g. a
    Pareto study's weights) replaces spec.lambda_effort.
    """
    lam = spec.lambda_effort if lambda_effort is None else lambda_effort
    e2 = m.l2_error_roll**2 + m.l2_error_pitch**2  # eq. (54) squared, deg^2
    u2 = (m.l2_effort_roll / u_limit[0]) ** 2 + (m.l2_effort_pitch / u_limit[1]) ** 2  # (55)
    c = e2 + lam * u2 + spec.position_weight * m.rms_position_error**2
    t_fail = jnp.nan_to_num(m.failure_time, nan=duration)
    lost = jnp.maximum((duration - t_fail) / (duration - t0), 0.0)  # graded, burn-in too
    return jnp.where(m.failed, spec.failure_penalty * (1.0 + lost), c)


def risk_measure(costs: jnp.ndarray, spec: ObjectiveSpec, cvar: Any = None) -> jnp.ndarray:
    """Mean or CVaR_alpha over the last axis (N realisations): CVaR = mean of the worst
    k = ceil((1 - alpha) N) costs, the empirical CVaR (Rockafellar & Uryasev 2000) when
    (1 - alpha) N is an integer. Differentiable almost everywhere (sort). cvar (a traced bool,
    e.g. a Pareto study's mean and CVaR runs sharing one compilation) replaces spec.risk:
    both are computed and one is selected, exactly."""
    mean = jnp.mean(costs, axis=-1)
    if cvar is None and spec.risk == "mean":
        return mean
    n = costs.shape[-1]
    k = max(1, math.ceil((1.0 - spec.cvar_level) * n - 1e-9))
    tail = jnp.mean(jnp.sort(costs, axis=-1)[..., n - k :], axis=-1)
    return tail if cvar is None else jnp.where(cvar, tail, mean)


class Evaluation(NamedTuple):
    """objective: () J; per_intensity: (J,) risk at each training intensity; costs: (J, N);
    metrics: Metrics with (J, N) leaves (each with a leading S for a population of S gain
    sets, make_cost(population=True))."""

    objective: jnp.ndarray
    per_intensity: jnp.ndarray
    costs: jnp.ndarray
    metrics: Metrics


class SpendLedger:
    """Realisation-steps a cost function simulates, counted where it calls the rollout: each
    trace of the call appends lanes x (burn-in + window steps). A jitted step traces its cost
    once, so a step's spend per call is what one trace of it (`traced_spend`) appends."""

    def __init__(self, steps_per_rollout: int):
        self.steps_per_rollout = steps_per_rollout
        self.entries: list[int] = []

    def record(self, lanes: int) -> None:
        self.entries.append(int(lanes) * self.steps_per_rollout)


def make_cost(
    scenario: Scenario,
    controller: str,
    spec: ObjectiveSpec,
    *,
    eps: float = 0.0,
    population: bool = False,
    vmap_intensities: bool = False,
    winds: tuple[Scenario, ...] | None = None,
) -> Callable[[Any, jnp.ndarray, jnp.ndarray], Evaluation]:
    """f(gains, keys (J, N), intensities (J,), lambda_effort=None, cvar=None) -> Evaluation,
    the objective of a gain pytree over J intensities x N gust realisations (pure, jittable,
    differentiable in the gains); a traced lambda_effort replaces spec's and a traced cvar
    (bool) spec.risk (one compilation for every weight and both risk measures).

    The J x N realisations run as the lanes of ONE rollout, each lane with its own intensity
    (`make_batch_rollout` accepts an (N,) intensity). With population=True the gains carry a
    leading axis of S gain sets and the S x J x N (gain set, realisation) pairs are the lanes
    (gains per lane, `gains_axis=0`); the Evaluation's leaves then lead with S.
    vmap_intensities=True is the alternative layout (a vmap over the J intensities of N-lane
    rollouts), kept to measure the difference (docs/tuning.md, "Intensity per lane").
    winds: the pinned scenario of each of the J intensities, in their order, when the wind is
    that of each intensity (`config.lane_winds`; TuneConfig.winds).
    f.ledger (SpendLedger) counts the realisation-steps each trace simulates.
    """
    batch = make_batch_rollout(scenario, controller, eps=eps,
                               gains_axis=0 if population else None, winds=winds)  # fmt: skip
    several = winds is not None and len(winds) > 1
    v = scenario.vehicle
    duration, t0 = scenario.n_steps * scenario.control_dt, scenario.t0
    ledger = SpendLedger(scenario.n_burn_steps + scenario.n_steps)

    def lanes(wind_index):
        return wind_index if several else None

    def metrics(gains, keys, intensities) -> Metrics:
        nj, n = keys.shape
        index = jnp.arange(nj, dtype=jnp.int32)  # each intensity's wind (when several)
        if vmap_intensities:
            ledger.record(nj * n)
            one = lambda ks, x, j: batch(gains, ks, x, wind_index=lanes(jnp.full(n, j)))  # noqa: E731
            return jax.vmap(one)(keys, intensities, index)
        lane_int = jnp.repeat(jnp.asarray(intensities), n)  # (J N,): lane j N + i at x_j
        lane_index = jnp.repeat(index, n)
        if not population:
            ledger.record(nj * n)
            m = batch(gains, keys.reshape(-1), lane_int, wind_index=lanes(lane_index))
            return jax.tree.map(lambda a: a.reshape(nj, n), m)
        s = jax.tree.leaves(gains)[0].shape[0]
        ledger.record(s * nj * n)
        lane_gains = jax.tree.map(lambda a: jnp.repeat(a, nj * n, axis=0), gains)  # (S J N, 2)
        m = batch(lane_gains, jnp.tile(keys.reshape(-1), s), jnp.tile(lane_int, s),
                  wind_index=lanes(jnp.tile(lane_index, s)))  # fmt: skip
        return jax.tree.map(lambda a: a.reshape(s, nj, n), m)

    def f(gains, keys, intensities, lambda_effort=None, cvar=None) -> Evaluation:
        m = metrics(gains, keys, intensities)
        u_limit = jnp.stack([v.tau_phi_max, v.tau_theta_max]).astype(m.l2_effort_roll.dtype)
        costs = realisation_cost(m, u_limit, spec, duration, t0, lambda_effort)
        risk = risk_measure(costs, spec, cvar)
        return Evaluation(jnp.mean(risk, axis=-1), risk, costs, m)

    f.ledger = ledger
    return f


def traced_spend(ledger: SpendLedger, fn: Callable, *args: Any) -> int:
    """Realisation-steps one call of `fn(*args)` simulates: traced (jax.eval_shape, nothing
    is computed) with `ledger` counting the rollout calls inside."""
    ledger.entries.clear()
    jax.eval_shape(fn, *args)
    spent = sum(ledger.entries)
    ledger.entries.clear()
    return spent


def training_keys(cfg: TuneConfig, iteration: Any, realisations: int | None = None) -> jnp.ndarray:
    """(J, N) gust keys of training iteration k: realisation_keys(seed, j, k N + i), N =
    `realisations` (default cfg.realisations; the ES method's own count, TuneConfig.budget_for)."""
    n = cfg.realisations if realisations is None else realisations
    idx = iteration * n + jnp.arange(n)
    return jnp.stack([realisation_keys(cfg.seed, j, idx) for j in range(len(cfg.intensities))])


def evaluation_keys(seed: int, cfg: TuneConfig) -> jnp.ndarray:
    """(J, M) keys realisation_keys(seed, j, i), i < M = cfg.heldout_realisations.

    With the held-out seed: the held-out set (never trained on). With the training seed: the
    first M training realisations (those of iterations 0 .. M/N - 1), the in-sample set.
    """
    idx = np.arange(cfg.heldout_realisations)
    return jnp.stack([realisation_keys(seed, j, idx) for j in range(len(cfg.intensities))])
