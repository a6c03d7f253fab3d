"""Optimizer chain and the two training steps: autodiff gradient and evolution strategy.

Part of the `coaxjax.tune` package (its docstring and docs/tuning.md describe the method).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
import optax

from coaxjax.tune.config import ES_STREAM, TuneConfig
from coaxjax.tune.objective import Evaluation, make_cost, training_keys
from coaxjax.tune.parameterisation import Parameterisation

# --------------------------------------------------------------------------------------------
# Optimizer and training steps
# --------------------------------------------------------------------------------------------


def make_schedule(cfg: TuneConfig) -> optax.Schedule:
    """Learning-rate schedule over cfg.iterations: constant, cosine or exponential decay to
    lr * final_fraction, after an optional linear warm-up."""
    lr, k = cfg.learning_rate, cfg.iterations
    steps = max(1, k - cfg.warmup)
    if cfg.schedule == "constant":
        main = optax.constant_schedule(lr)
    elif cfg.schedule == "cosine":
        main = optax.cosine_decay_schedule(lr, steps, alpha=cfg.final_fraction)
    else:
        main = optax.exponential_decay(lr, steps, cfg.final_fraction)
    if cfg.warmup == 0:
        return main
    warm = optax.linear_schedule(lr / (cfg.warmup + 1), lr, cfg.warmup)
    return optax.join_schedules([warm, main], [cfg.warmup])


def make_optimizer(cfg: TuneConfig) -> optax.GradientTransformation:
    """zero_nans (a diverged rollout cannot poison theta) -> clip_by_global_norm -> Adam."""
    return optax.chain(
        optax.zero_nans(),
        optax.clip_by_global_norm(cfg.clip),
        optax.adam(make_schedule(cfg), b1=cfg.b1, b2=cfg.b2),
    )


def eps_stage(stages: Sequence[float], iterations: int, iteration: int) -> float:
    """Boundary layer of iteration k: the stages split the iterations in equal shares."""
    s = len(stages)
    return stages[min(iteration * s // iterations, s - 1)]


class StepInfo(NamedTuple):
    """Per-iteration record, at theta before the update: objective J (of the smoothed law for
    'gradient', of the true law for 'es'), gradient norm (before clipping, of J / J_start),
    the failed fraction of the training batch, and whether the gradient was not finite."""

    objective: jnp.ndarray
    grad_norm: jnp.ndarray
    failed: jnp.ndarray
    nonfinite: jnp.ndarray


def es_gradient(
    f: Callable[[Any], tuple[jnp.ndarray, Any]],
    theta: Any,
    key: jax.Array,
    sigma: float,
    pairs: int,
) -> tuple[Any, jnp.ndarray, Any]:
    """Antithetic evolution-strategy gradient estimate of f at theta (Salimans et al. 2017):

      g = sum_p (f(theta + sigma n_p) - f(theta - sigma n_p)) n_p / (2 sigma P), n_p ~ N(0, I),

    an unbiased estimate of the gradient of the Gaussian-smoothed f (= grad f + O(sigma^2)).
    f: theta -> (scalar, aux), evaluated with one vmap over the 2 P + 1 points (theta itself
    too). Returns (g shaped like theta, f(theta), aux(theta)).
    """
    flat, unravel = jax.flatten_util.ravel_pytree(theta)
    n = jax.random.normal(key, (pairs, flat.size), flat.dtype)
    points = jnp.concatenate([flat[None], flat + sigma * n, flat - sigma * n])
    values, aux = jax.vmap(lambda x: f(unravel(x)))(points)
    diff = values[1 : 1 + pairs] - values[1 + pairs :]
    g = jnp.sum(diff[:, None] * n, axis=0) / (2.0 * sigma * pairs)
    return unravel(g), values[0], jax.tree.map(lambda a: a[0], aux)


def make_gradient_step(
    cfg: TuneConfig,
    controller: str,
    param: Parameterisation,
    optimizer: optax.GradientTransformation,
    eps: float,
    j_ref: float,
) -> Callable:
    """step(theta, opt_state, k) -> (theta, opt_state, StepInfo) by autodiff of J / j_ref on
    the smoothed law (boundary layer eps), training batch k.

    cfg.ad_mode "forward": jax.jacfwd, one pass carrying one tangent per parameter (4 to 8),
    memory independent of the horizon; "reverse": jax.value_and_grad, whose scan stores the
    residuals of every step (memory ~ horizon x realisations). docs/tuning.md compares them.
    """
    cost = make_cost(cfg.scenario, controller, cfg.objective, eps=eps)
    intens = jnp.asarray(cfg.intensities, jnp.float32)

    def objective(theta, keys):
        ev = cost(param.gains(theta), keys, intens)
        return ev.objective / j_ref, ev

    def step(theta, opt_state, k):
        keys = training_keys(cfg, k)
        if cfg.ad_mode == "reverse":
            (_, ev), g = jax.value_and_grad(objective, has_aux=True)(theta, keys)
        else:
            g, ev = jax.jacfwd(objective, has_aux=True)(theta, keys)
        return _apply(optimizer, param, theta, opt_state, g, ev)

    return step


def es_key(cfg: TuneConfig, iteration: Any) -> jax.Array:
    """Key of the ES perturbations of iteration k, from (seed, k) alone (resume-safe)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.key(cfg.seed), ES_STREAM), iteration)


def make_es_step(
    cfg: TuneConfig,
    controller: str,
    param: Parameterisation,
    optimizer: optax.GradientTransformation,
    j_ref: float,
) -> Callable:
    """step(theta, opt_state, k) -> (theta, opt_state, StepInfo) with the `es_gradient`
    estimate of J / j_ref of the TRUE law (eps = 0); every perturbation sees the same gust
    batch k (common random numbers), so the differences measure the gains, not the gusts."""
    cost = make_cost(cfg.scenario, controller, cfg.objective, eps=0.0)
    intens = jnp.asarray(cfg.intensities, jnp.float32)

    def step(theta, opt_state, k):
        keys = training_keys(cfg, k)

        def f(th):
            ev = cost(param.gains(th), keys, intens)
            return ev.objective / j_ref, ev

        g, _, ev = es_gradient(f, theta, es_key(cfg, k), cfg.es_sigma, cfg.es_pairs)
        return _apply(optimizer, param, theta, opt_state, g, ev)

    return step


def _apply(optimizer, param, theta, opt_state, g, ev: Evaluation):
    gnorm = optax.tree.norm(g)
    updates, opt_state = optimizer.update(g, opt_state, theta)
    theta = param.project(optax.apply_updates(theta, updates))
    failed = jnp.mean(ev.metrics.failed.astype(jnp.float32))
    return theta, opt_state, StepInfo(ev.objective, gnorm, failed, ~jnp.isfinite(gnorm))
