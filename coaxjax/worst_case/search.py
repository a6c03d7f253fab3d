"""The search core of `coaxjax worst-case`, independent of the gust family.

A search space is a `Space`: sample(key, n) draws n points z (n, *shape) from the family's own
distribution, project(z) maps iterates back into the family (bounds, the sphere), and the
`SearchFunctions` evaluate a batch of points with the exact law and differentiate the smoothed
one. `search` spends a budget of closed-loop simulations (one lane each; a gradient evaluation
carries its tangents or its adjoint through one simulation and counts as one):

1. global: n_random points drawn from the family, exact law;
2. local: the n_starts worst start a batched Adam ascent (optax) through `project`, or the
   space's own ascent step (the inverse-FORM fixed point on the turbulence sphere), every
   iterate re-evaluated with the exact law;
3. probes (where the space has them): the incumbent moved to the family's bounds and mirror
   images, repeated from each better point;
4. refine: Gaussian perturbations around the best exact point, projected, exact law.
`random_search` draws the same number of points from an independent stream (equal budget).
Ranking values are the metric (minus the metric for one searched as its minimum, MINIMISED:
the failure margin) with +inf for a failed realisation (a failure is worse than any finite
value); docs/stress.md.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.metrics import METRIC_KEYS, Metrics
from coaxjax.validation import ConfigError

# metrics the search may maximise: every per-realisation metric but the failure flag and time,
# and the larger of the roll and pitch maximum errors
DERIVED_METRICS = {"max_attitude_error": ("max_error_roll", "max_error_pitch")}
METRICS = tuple(k for k in METRIC_KEYS if k not in ("failed", "failure_time")) + tuple(
    DERIVED_METRICS
)
# metrics whose worst case is their minimum (the search maximises minus the metric)
MINIMISED = ("failure_margin",)
EVAL_LANES = 64  # lanes per exact-evaluation pass (a multiple of rollout.LANE_BLOCK)
# stream tags (fold_in of the seed's key, then of 19) of the random draws: no two phases share
STARTS_STREAM, RANDOM_SEARCH_STREAM, REFINE_STREAM, REFERENCE_STREAM = 1, 2, 3, 4


def check_metric(metric: str) -> str:
    """`metric` if the search can maximise it, else ConfigError(--metric)."""
    if metric not in METRICS:
        allowed = ", ".join(METRICS)
        raise ConfigError("--metric", "", f"unknown metric {metric!r} (allowed: {allowed})")
    return metric


def metric_values(m: Metrics, metric: str) -> jnp.ndarray:
    """The metric, (N,), NaN where the realisation failed."""
    if metric in DERIVED_METRICS:
        a, b = DERIVED_METRICS[metric]
        return jnp.maximum(getattr(m, a), getattr(m, b))
    return getattr(m, metric)


def sense(metric: str) -> float:
    """+1 for a metric whose worst case is its maximum, -1 for one searched as its minimum."""
    return -1.0 if metric in MINIMISED else 1.0


def maximised_values(m: Metrics, metric: str) -> jnp.ndarray:
    """What the search maximises, (N,): sense(metric) x the metric, NaN where failed."""
    return sense(metric) * metric_values(m, metric)


def objective(m: Metrics, metric: str) -> jnp.ndarray:
    """Ranking value, (N,): `maximised_values`, +inf where the realisation failed."""
    return jnp.where(m.failed, jnp.inf, maximised_values(m, metric))


def reported(value: float, metric: str) -> float | None:
    """A ranking value as the metric it ranks (None for a failure, +inf, or no value)."""
    return sense(metric) * value if np.isfinite(value) else None


def stream(seed: int, tag: int) -> jax.Array:
    """The key of one of the search's random streams (tags above)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), 19), tag)


class Space(NamedTuple):
    """sample(key, n) -> (n, *shape) points drawn as the family draws them; project(z) ->
    z inside the family (jnp, batch of points); learning_rate: Adam step in z units;
    refine_sigma: refinement perturbation in z units; max_starts: gradient lanes; patience:
    stop the ascent after that many iterations without a better exact value and give the
    simulations left to the refinement (None: run every iteration of `split_budget`);
    ascent(z, g) -> the next iterates from the iterates and their gradients (None: Adam at
    `learning_rate`, then `project`); probes(z (*shape,)) -> (k, *shape) points a move away
    from the incumbent that a local step does not reach (the family's bounds, mirror images),
    tried before the refinement until none is better (None: no probes)."""

    sample: Callable[[jax.Array, int], Any]
    project: Callable[[jnp.ndarray], jnp.ndarray]
    learning_rate: float
    refine_sigma: float
    max_starts: int = 16
    patience: int | None = None
    ascent: Callable[[jnp.ndarray, jnp.ndarray], jnp.ndarray] | None = None
    probes: Callable[[jnp.ndarray], jnp.ndarray] | None = None


class SearchFunctions(NamedTuple):
    """evaluate(z (EVAL_LANES, *shape)) -> (ranking values (EVAL_LANES,), Metrics), exact law;
    gradient(z (S, *shape)) -> (smoothed values (S,), gradient (S, *shape)), smoothed law,
    NaN value and zero gradient where the lane failed."""

    evaluate: Callable[[jnp.ndarray], tuple[jnp.ndarray, Metrics]]
    gradient: Callable[[jnp.ndarray], tuple[jnp.ndarray, jnp.ndarray]]


def evaluate_many(fns: SearchFunctions, z: np.ndarray) -> np.ndarray:
    """Exact ranking values (n,) of n points, in passes of EVAL_LANES lanes (the last padded by
    repeating its first point; padding is not counted as simulations)."""
    z = np.asarray(z, np.float32)
    out = []
    for i in range(0, len(z), EVAL_LANES):
        part = z[i : i + EVAL_LANES]
        pad = np.concatenate([part, np.repeat(part[:1], EVAL_LANES - len(part), 0)])
        out.append(np.asarray(fns.evaluate(jnp.asarray(pad))[0])[: len(part)])
    return np.concatenate(out) if out else np.zeros(0)


def _argmax(v: np.ndarray) -> int:
    return int(np.argmax(np.where(np.isnan(v), -np.inf, v)))


class Budget(NamedTuple):
    """How a budget of simulations is spent: n_random + iterations * 2 * n_starts + n_refine."""

    n_random: int
    n_starts: int
    iterations: int
    n_refine: int


def split_budget(budget: int, max_starts: int = 16) -> Budget:
    """A quarter global samples, up to max_starts starts, about a quarter refinement (at least
    1), the rest gradient iterations (each costs one gradient and one exact evaluation per
    start)."""
    n_random = max(1, budget // 4)
    n_starts = max(1, min(max_starts, n_random, budget // 20))
    n_refine = max(1, budget // 4)
    iterations = max(0, (budget - n_random - n_refine) // (2 * n_starts))
    n_refine = budget - n_random - 2 * n_starts * iterations
    return Budget(n_random, n_starts, iterations, n_refine)


def search(
    fns: SearchFunctions,
    space: Space,
    budget: int,
    seed: int,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Multi-start gradient ascent (module docstring) with `budget` simulations.

    Returns {'z': best point, 'value': its exact ranking value (+inf: failed), 'simulations',
    'history': (budget,) exact values in evaluation order, 'phases': best after each phase,
    'budget_split'}. progress(k) is called with the simulations just spent.
    """
    import optax

    tick = progress or (lambda k: None)
    b = split_budget(budget, space.max_starts)
    z0 = np.asarray(space.sample(stream(seed, STARTS_STREAM), b.n_random))
    v0 = evaluate_many(fns, z0)
    tick(b.n_random)
    history = [v0]
    order = np.argsort(np.where(np.isnan(v0), -np.inf, v0))[::-1]
    z = jnp.asarray(z0[order[: b.n_starts]], jnp.float32)
    best_z, best_v = z0[order[0]], float(v0[order[0]])
    phases = {"random": best_v}
    opt = optax.adam(space.learning_rate)
    state = opt.init(z)
    stalled, done = 0, 0
    for _ in range(b.iterations):
        _, g = fns.gradient(z)
        if space.ascent is not None:
            z = space.ascent(z, g)
        else:
            updates, state = opt.update(-g, state, z)  # ascent: Adam minimises -metric
            z = space.project(optax.apply_updates(z, updates))
        v = evaluate_many(fns, np.asarray(z))
        tick(2 * b.n_starts)
        history.append(v)
        done += 1
        i = _argmax(v)
        stalled += 1
        if v[i] > best_v:
            best_z, best_v, stalled = np.asarray(z[i]), float(v[i]), 0
        if space.patience is not None and stalled >= space.patience:
            break  # rugged metric: the ascent wanders; the refinement climbs (docs/stress.md)
    phases["gradient"] = best_v
    after_ascent = b.n_refine + 2 * b.n_starts * (b.iterations - done)  # what the ascent left
    left = after_ascent
    # probes: the incumbent's bound and mirror moves, again from each better one (a pattern
    # search on the moves a Gaussian step in the unbounded variables cannot make)
    while space.probes is not None:
        zp = np.asarray(space.probes(jnp.asarray(best_z)))[: max(0, left - 1)]
        if not len(zp):
            break
        vp = evaluate_many(fns, zp)
        tick(len(zp))
        history.append(vp)
        left -= len(zp)
        i = _argmax(vp)
        if not vp[i] > best_v:
            break
        best_z, best_v = zp[i], float(vp[i])
    phases["probes"] = best_v
    probed = after_ascent - left
    # refinement: rounds of up to EVAL_LANES Gaussian perturbations around the incumbent; the
    # step halves after a round that does not improve (a (1, lambda) local random search)
    sigma, r = space.refine_sigma, 0
    while left > 0:
        n = min(EVAL_LANES, left)
        key = jax.random.fold_in(stream(seed, REFINE_STREAM), r)
        noise = jax.random.normal(key, (n, *best_z.shape))
        zr = np.asarray(space.project(jnp.asarray(best_z)[None] + sigma * noise))
        vr = evaluate_many(fns, zr)
        tick(n)
        history.append(vr)
        i = _argmax(vr)
        if vr[i] > best_v:
            best_z, best_v = zr[i], float(vr[i])
        else:
            sigma *= 0.5
        left, r = left - n, r + 1
    phases["refine"] = best_v
    return {
        "z": np.asarray(best_z, np.float32),
        "value": best_v,
        "simulations": budget,
        "history": np.concatenate(history),
        "phases": phases,
        "budget_split": {
            **b._asdict(),
            "iterations_run": done,
            "refinements_run": after_ascent - probed,
            "probes_run": probed,
        },  # fmt: skip
    }


def random_search(fns: SearchFunctions, space: Space, budget: int, seed: int) -> dict[str, Any]:
    """Worst of `budget` points drawn from the family (a stream of its own, not the search's)."""
    z = np.asarray(space.sample(stream(seed, RANDOM_SEARCH_STREAM), budget))
    v = evaluate_many(fns, z)
    i = _argmax(v)
    return {"z": z[i], "value": float(v[i]), "simulations": budget, "values": v}


def point_search(fns: SearchFunctions, z: np.ndarray) -> dict[str, Any]:
    """Worst of the given points (a grid)."""
    v = evaluate_many(fns, z)
    i = _argmax(v)
    return {"z": np.asarray(z[i]), "value": float(v[i]), "simulations": len(z)}
