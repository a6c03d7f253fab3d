"""Equal-probability turbulence for `coaxjax worst-case --gust dryden` (J. G. Jones's idea of
searching equally probable gusts, in the filters' white-noise space).

A turbulence realisation is the standard-normal array xi (n_blocks + 1, n_noise) that drives the
Dryden filters (coaxjax.noise_space: row 0 the initial state, row b + 1 the white noise of gust
step b). Its prior is N(0, I_d), d = xi.size, so ||xi||^2 ~ chi^2_d and the sphere
||xi||^2 = q, q = chi^2_d quantile of 1 - p, bounds the realisations whose squared norm is
exceeded with probability p: every point on it is equally probable. The search maximises the
metric on that sphere (projected Adam ascent, reverse-mode gradient through the loop, signs
smoothed); the most probable failure along the worst direction u is the smallest r with a
failure at r u, found by two passes of EVAL_LANES radii (an upper bound on the smallest
failing norm over all directions).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.config import Scenario
from coaxjax.rollout import make_batch_rollout
from coaxjax.worst_case.search import (
    EVAL_LANES,
    SearchFunctions,
    Space,
    evaluate_many,
    maximised_values,
    objective,
)

DEFAULT_EXCEEDANCE = 0.01  # p: P(||xi||^2 > q) of the equal-probability sphere
SEARCH_EPS = 0.01  # boundary layer of the smoothed signs for the gradients (docs/tuning.md)
LEARNING_RATE = 0.05  # Adam step per noise component: ~5 % of the radius per step
REFINE_SIGMA = 0.05  # refinement perturbation per component (then projected)
MAX_STARTS = 8  # gradient lanes (reverse mode stores the scan: memory grows with lanes)
FAILURE_RANGE = 2.0  # the failure line search covers r in (0, FAILURE_RANGE * radius]


def sphere_radius(dim: int, exceedance: float) -> float:
    """r with P(||xi||^2 > r^2) = exceedance for xi ~ N(0, I_dim) (chi^2_dim quantile)."""
    from scipy.stats import chi2

    return math.sqrt(float(chi2.isf(exceedance, dim)))


def exceedance_of(radius: float, dim: int) -> float:
    """P(||xi|| > radius) for xi ~ N(0, I_dim)."""
    from scipy.stats import chi2

    return float(chi2.sf(radius**2, dim))


def turbulence_space(shape: tuple[int, ...], radius: float) -> Space:
    """Points on the sphere of `radius` in the noise space of shape `shape`; samples uniform on
    it (normalised standard normals: the prior's direction distribution)."""

    def project(z):
        axes = tuple(range(1, z.ndim))
        return radius * z / jnp.sqrt(jnp.sum(z**2, axis=axes, keepdims=True))

    def sample(key, n):
        return project(jax.random.normal(key, (n, *shape)))

    return Space(sample, project, LEARNING_RATE, REFINE_SIGMA, MAX_STARTS)


def make_turbulence_functions(
    scenario: Scenario,
    controller: str,
    gains: Any,
    metric: str,
    key: jax.Array,
    *,
    eps: float = SEARCH_EPS,
) -> SearchFunctions:
    """Jitted exact evaluation and smoothed reverse-mode gradient of the metric over xi
    (N, n_blocks + 1, n_noise). Every lane shares the realisation key `key` (sensor noise)."""
    from coaxjax.noise_space import make_noise_driven_gust

    gust = make_noise_driven_gust(scenario)
    exact = make_batch_rollout(scenario, controller, gust_model=gust)
    smooth = make_batch_rollout(scenario, controller, gust_model=gust, eps=eps)
    x = scenario.intensity

    @jax.jit
    def evaluate(z):
        m = exact(gains, jnp.broadcast_to(key, (z.shape[0],)), x, gust_inputs=z)
        return objective(m, metric), m

    def total(z):
        m = smooth(gains, jnp.broadcast_to(key, (z.shape[0],)), x, gust_inputs=z)
        v = maximised_values(m, metric)
        ok = ~m.failed & jnp.isfinite(v)
        return jnp.sum(jnp.where(ok, v, 0.0)), (v, ok)

    @jax.jit
    def gradient(z):
        (_, (v, ok)), g = jax.value_and_grad(total, has_aux=True)(z)  # lanes independent
        okb = ok.reshape((-1,) + (1,) * (z.ndim - 1))
        return jnp.where(ok, v, jnp.nan), jnp.where(okb & jnp.isfinite(g), g, 0.0)

    return SearchFunctions(evaluate, gradient)


def most_probable_failure(
    fns: SearchFunctions, z_worst: np.ndarray, radius: float
) -> dict[str, Any]:
    """Smallest r <= FAILURE_RANGE * radius at which r u fails, u = z_worst / |z_worst|: a pass
    of EVAL_LANES radii over (0, r_max], then one over the bracketing interval. Returns
    {'failure_noise_norm': r or None, 'simulations': 2 * EVAL_LANES (or EVAL_LANES)}."""
    u = np.asarray(z_worst, np.float32) / np.linalg.norm(z_worst)
    lo, hi = 0.0, FAILURE_RANGE * radius
    sims = 0
    found = None
    for _ in range(2):
        r = np.linspace(lo, hi, EVAL_LANES + 1)[1:]
        v = evaluate_many(fns, r[:, None, None] * u[None])
        sims += EVAL_LANES
        fail = np.flatnonzero(v == np.inf)
        if len(fail) == 0:
            break
        k = int(fail[0])
        found = float(r[k])
        lo, hi = (float(r[k - 1]) if k else lo), float(r[k])
    return {"failure_noise_norm": found, "simulations": sims}
