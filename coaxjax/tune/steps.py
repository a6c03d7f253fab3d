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


def make_schedule(cfg: TuneConfig, iterations: int | None = None) -> optax.Schedule:
    """Learning-rate schedule over `iterations` (default cfg.iterations; the ES method's own
    count, TuneConfig.budget_for): constant, cosine or exponential decay to
    lr * final_fraction, after an optional linear warm-up."""
    lr, k = cfg.learning_rate, cfg.iterations if iterations is None else iterations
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


def make_optimizer(cfg: TuneConfig, iterations: int | None = None) -> optax.GradientTransformation:
    """zero_nans (a diverged rollout cannot poison theta) -> clip_by_global_norm -> Adam, with
    the schedule over `iterations` (make_schedule)."""
    return optax.chain(
        optax.zero_nans(),
        optax.clip_by_global_norm(cfg.clip),
        optax.adam(make_schedule(cfg, iterations), b1=cfg.b1, b2=cfg.b2),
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
    """step(theta, opt_state, k, lam=None, scale=None, cvar=None) -> (theta, opt_state,
    StepInfo) by autodiff of J / j_ref (traced `scale`, effort weight `lam` and risk switch
    `cvar` replace j_ref and the config's, so every Pareto weight and both risk measures reuse
    one compilation) on the smoothed law (boundary
    layer eps), training batch k (cfg.realisations gusts per intensity, one gain set:
    TuneConfig.budget_for). step.ledger counts its rollouts.

    cfg.ad_mode "forward": jax.jacfwd, one pass carrying one tangent per parameter (4 to 8),
    memory independent of the horizon; "reverse": jax.value_and_grad, whose scan stores the
    residuals of every step (memory ~ horizon x realisations). docs/tuning.md compares them.
    """
    cost = make_cost(cfg.scenario, controller, cfg.objective, eps=eps, winds=cfg.winds)
    intens = jnp.asarray(cfg.intensities, jnp.float32)

    def objective(theta, keys, lam, scale, cvar):
        ev = cost(param.gains(theta), keys, intens, lam, cvar)
        return ev.objective / scale, ev

    def step(theta, opt_state, k, lam=None, scale=None, cvar=None):
        keys = training_keys(cfg, k)
        scale = j_ref if scale is None else scale
        if cfg.ad_mode == "reverse":
            grad = jax.value_and_grad(objective, has_aux=True)
            (_, ev), g = grad(theta, keys, lam, scale, cvar)
        else:
            g, ev = jax.jacfwd(objective, has_aux=True)(theta, keys, lam, scale, cvar)
        return _apply(optimizer, param, theta, opt_state, g, ev)

    step.ledger = cost.ledger
    return step


def es_key(cfg: TuneConfig, iteration: Any) -> jax.Array:
    """Key of the ES perturbations of iteration k, from (seed, k) alone (resume-safe)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.key(cfg.seed), ES_STREAM), iteration)


def make_open_es(cfg: TuneConfig, theta0: Any, optimizer: optax.GradientTransformation):
    """evosax's OpenES (Salimans et al. 2017) over the flat theta: an antithetic population of
    2 P = 2 cfg.es_pairs gain sets at std cfg.es_sigma (log-gain units), raw fitness (identity
    shaping: the estimate g = sum_i J_i z_i / (2 P sigma), the `es_gradient` formula without
    its centre point), our optax chain as its optimizer."""
    from evosax.algorithms import Open_ES
    from evosax.core.fitness_shaping import identity_fitness_shaping_fn

    flat, _ = jax.flatten_util.ravel_pytree(theta0)
    return Open_ES(
        population_size=2 * cfg.es_pairs,
        solution=flat,
        use_antithetic_sampling=True,
        optimizer=optimizer,
        std_schedule=optax.constant_schedule(cfg.es_sigma),
        fitness_shaping_fn=identity_fitness_shaping_fn,
    )


def es_init(cfg: TuneConfig, theta0: Any, optimizer: optax.GradientTransformation) -> Any:
    """The evosax OpenES state at theta0 (the ES method's optimizer state, checkpointed)."""
    es = make_open_es(cfg, theta0, optimizer)
    flat, _ = jax.flatten_util.ravel_pytree(theta0)
    return es.init(jax.random.key(0), flat, es.default_params)  # OpenES's init draws nothing


def make_es_step(
    cfg: TuneConfig,
    controller: str,
    param: Parameterisation,
    optimizer: optax.GradientTransformation,
    j_ref: float,
    theta0: Any,
) -> Callable:
    """step(theta, es_state, k, lam=None, scale=None, cvar=None) -> (theta, es_state,
    StepInfo) (lam, scale, cvar as in make_gradient_step): one generation of evosax's
    OpenES (`make_open_es`) on J / j_ref of the TRUE law (eps = 0). The 2 P gain sets of the
    population and the training gusts of batch k (budget_for: es_realisations per intensity)
    run as the lanes of one rollout, every gain set on the same gusts (common random numbers),
    so the antithetic differences measure the gains, not the gusts. theta is the OpenES mean,
    projected onto the gain box after each update. StepInfo.objective: the population's mean
    J (the Gaussian-smoothed objective at theta). step.ledger counts its rollouts."""
    es = make_open_es(cfg, theta0, optimizer)
    params = es.default_params
    _, unravel = jax.flatten_util.ravel_pytree(theta0)
    cost = make_cost(
        cfg.scenario, controller, cfg.objective, eps=0.0, population=True, winds=cfg.winds
    )
    intens = jnp.asarray(cfg.intensities, jnp.float32)
    n_es = cfg.budget_for(controller).realisations

    def step(theta, es_state, k, lam=None, scale=None, cvar=None):
        keys = training_keys(cfg, k, n_es)
        scale = j_ref if scale is None else scale
        key = es_key(cfg, k)
        flat, _ = jax.flatten_util.ravel_pytree(theta)
        es_state = es_state.replace(mean=flat)
        pop, es_state = es.ask(key, es_state, params)  # (2P, d): mean + sigma z, z antithetic
        gains = jax.vmap(lambda x: param.gains(unravel(x)))(pop)  # leaves (2P, 2)
        ev = cost(gains, keys, intens, lam, cvar)
        values = ev.objective / scale  # (2P,)
        es_state, _ = es.tell(key, pop, values, es_state, params)  # (state, metrics)
        theta_new = param.project(unravel(es_state.mean))
        es_state = es_state.replace(mean=jax.flatten_util.ravel_pytree(theta_new)[0])
        z = (pop - flat) / cfg.es_sigma
        g = values @ z / (2 * cfg.es_pairs * cfg.es_sigma)  # OpenES's estimate, for the record
        gnorm = jnp.linalg.norm(g)
        failed = jnp.mean(ev.metrics.failed.astype(jnp.float32))
        info = StepInfo(jnp.mean(ev.objective), gnorm, failed, ~jnp.isfinite(gnorm))
        return theta_new, es_state, info

    step.ledger = cost.ledger
    return step


def _apply(optimizer, param, theta, opt_state, g, ev: Evaluation):
    gnorm = optax.tree.norm(g)
    updates, opt_state = optimizer.update(g, opt_state, theta)
    theta = param.project(optax.apply_updates(theta, updates))
    failed = jnp.mean(ev.metrics.failed.astype(jnp.float32))
    return theta, opt_state, StepInfo(ev.objective, gnorm, failed, ~jnp.isfinite(gnorm))
