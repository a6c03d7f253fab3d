"""The 1-cosine family of `coaxjax worst-case`: bounded variables, their gust, the replay file.

Variables z, (N, 7) per lane: [amplitude, length, hold, onset], mapped into their option
intervals by a sigmoid, p = lo + (hi - lo) sigmoid(z) (|z| <= Z_CLIP keeps Adam's moments
finite; sigmoid(6) = 0.9975 of the interval), and a 3-vector of the direction (sphere: z/|z|;
horizontal: (z_x, z_y, 0)/|.|; vertical: (0, 0, sign z_z), not differentiable, explored by the
samples and the refinement; fixed: the option's vector). Gradients: forward mode through the
loop (one tangent per active variable, all lanes at once), sliding-mode signs smoothed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.config import Scenario
from coaxjax.gusts.base import GustModel
from coaxjax.gusts.discrete import (
    DEFAULTS,
    OneMinusCosineParams,
    PeakShape,
    explicit_one_minus_cosine,
    peak_factor,
    peak_shape,
)
from coaxjax.rollout import make_batch_rollout
from coaxjax.validation import load_toml
from coaxjax.worst_case.replay import replay_document
from coaxjax.worst_case.search import SearchFunctions, Space, maximised_values, objective

SCALARS = ("amplitude", "length", "hold", "onset")  # the sigmoid-mapped variables, in order
N_VARS = len(SCALARS) + 3  # + the direction 3-vector
SEARCH_EPS = 0.01  # boundary layer of the smoothed signs for the gradients (docs/tuning.md)
LEARNING_RATE = 0.3  # Adam step in z units (sigmoid slope <= 1/4: <= 7.5 % of an interval)
REFINE_SIGMA = 0.15  # refinement perturbations in z units (the first round's step)
Z_CLIP = 6.0  # |z| bound of the scalar variables
PATIENCE = 3  # ascent iterations without a better exact value before the refinement takes over


class Family(NamedTuple):
    """A bounded 1-cosine family. lo, hi: (4,) bounds of SCALARS (amplitude fraction, d_m [m],
    h [m], t_0 [s]); direction: 'sphere' | 'horizontal' | 'vertical' | (3,) fixed vector;
    intensity: the reference amplitude [m/s] (V_m = a * intensity * peak_factor(d_m, n));
    airspeed [m/s]: the speed converting distance to time; altitude [m], scaling, axis_azimuth
    [deg]: the amplitude bound's settings (coaxjax.gusts.discrete)."""

    lo: np.ndarray
    hi: np.ndarray
    direction: Any
    intensity: float
    airspeed: float
    altitude: float = 10.0
    scaling: str = DEFAULTS["scaling"]
    axis_azimuth: float = 0.0

    @property
    def shape(self) -> PeakShape:
        """The amplitude bound's PeakShape."""
        return peak_shape(self.altitude, self.scaling, self.axis_azimuth)


def one_minus_cosine_family(scenario: Scenario) -> Family:
    """The 1-cosine family a sweep of `scenario` draws (its gust options; 1-cosine defaults
    for the options it does not set; the altitude of its path unless [gust] sets one). The
    scenario's gust must be one_minus_cosine."""
    o = {**DEFAULTS, "altitude": scenario.path.altitude, **dict(scenario.gust_options)}
    lo = np.array([o[k][0] for k in SCALARS], float)
    hi = np.array([o[k][1] for k in SCALARS], float)
    d = o["direction"]
    d = d if isinstance(d, str) else tuple(float(c) for c in d)
    return Family(
        lo,
        hi,
        d,
        float(scenario.intensity),
        float(o["airspeed"]),
        float(o["altitude"]),
        o["scaling"],
        float(o.get("axis_azimuth", 0.0)),
    )


def family_gust(scenario: Scenario, family: Family) -> GustModel:
    """The explicit 1-cosine gust model (parameters given per lane) of `family`."""
    return explicit_one_minus_cosine(
        dt=scenario.gust_dt,
        airspeed=family.airspeed,
        altitude=family.altitude,
        scaling=family.scaling,
        axis_azimuth=family.axis_azimuth,
    )


def to_params(family: Family, z: jnp.ndarray) -> OneMinusCosineParams:
    """(N, 7) unconstrained variables -> OneMinusCosineParams with (N,) / (N, 3) leaves, every
    scalar inside its interval (sigmoid), the direction a unit vector of the family's kind."""
    lo, hi = jnp.asarray(family.lo, z.dtype), jnp.asarray(family.hi, z.dtype)
    s = lo + (hi - lo) * jax.nn.sigmoid(z[:, :4])  # bounded by construction
    v = z[:, 4:]
    d = family.direction
    if d == "sphere":
        u = v
    elif d == "horizontal":
        u = v * jnp.array([1.0, 1.0, 0.0], z.dtype)
    elif d == "vertical":  # +z or -z: no gradient (a sign), explored by sampling
        u = jnp.zeros_like(v).at[:, 2].set(jnp.where(v[:, 2] >= 0, 1.0, -1.0))
    else:
        u = jnp.broadcast_to(jnp.asarray(d, z.dtype), v.shape)
    u = u / jnp.linalg.norm(u, axis=1, keepdims=True)
    return OneMinusCosineParams(s[:, 0], s[:, 1], s[:, 2], s[:, 3], u)


def active_variables(family: Family) -> list[int]:
    """Indices of the variables that change the gust (intervals of nonzero width, the
    direction components the family lets vary smoothly): the gradient's tangents."""
    idx = [i for i in range(4) if family.hi[i] > family.lo[i]]
    d = family.direction
    if d == "sphere":
        idx += [4, 5, 6]
    elif d == "horizontal":
        idx += [4, 5]
    return idx


def sample_variables(family: Family, key: jax.Array, n: int) -> jnp.ndarray:
    """(n, 7) variables of n gusts drawn as the random model draws them: each scalar uniform
    in its interval (z = logit of the fraction, clipped to +-Z_CLIP), the direction a
    standard-normal 3-vector (uniform on the sphere after normalisation; its x, y for
    'horizontal', the sign of its z for 'vertical')."""
    k1, k2 = jax.random.split(key)
    f = jax.random.uniform(k1, (n, 4), minval=1e-6, maxval=1.0 - 1e-6)
    z = jnp.clip(jnp.log(f) - jnp.log1p(-f), -Z_CLIP, Z_CLIP)
    return jnp.concatenate([z, jax.random.normal(k2, (n, 3))], axis=1)


def grid_variables(family: Family, budget: int, levels: Sequence[int] | None = None) -> np.ndarray:
    """(n <= budget, 7) variables of a product grid over the active dimensions (endpoints
    included), uniform in each parameter: scalars at fractions linspace(0, 1, L) of their
    interval (z = logit, clipped to +-Z_CLIP: the ends within 0.25 % of the bounds), direction
    azimuth (L levels over [0, 360) deg) and elevation (L levels over [-90, 90] deg) on the
    sphere, azimuth for 'horizontal', both signs for 'vertical'. levels: L per active
    dimension (scalars in SCALARS order, then azimuth, elevation); None: the same L >= 2 on
    every dimension with L^d <= budget."""
    scal = [i for i in range(4) if family.hi[i] > family.lo[i]]
    d = family.direction
    n_dir = {"sphere": 2, "horizontal": 1}.get(d, 0) if isinstance(d, str) else 0
    dims = len(scal) + n_dir
    signs = 2 if d == "vertical" else 1
    if levels is None:
        level = max(2, int(math.floor((budget / signs) ** (1.0 / max(dims, 1)) + 1e-9)))
        levels = [level] * dims
    if len(levels) != dims or min(levels, default=2) < 1:
        raise ValueError(f"levels must give {dims} counts >= 1 (active dimensions), got {levels}")

    def logit(n: int) -> np.ndarray:
        f = np.linspace(0.0, 1.0, n) if n > 1 else np.array([0.5])
        with np.errstate(divide="ignore"):
            return np.clip(np.log(f) - np.log1p(-f), -Z_CLIP, Z_CLIP)

    axes = [logit(n) for n in levels[: len(scal)]]
    if n_dir:
        axes.append(np.linspace(0.0, 2 * np.pi, levels[len(scal)], endpoint=False))
    if n_dir == 2:
        n_el = levels[len(scal) + 1]
        axes.append(np.linspace(-np.pi / 2, np.pi / 2, n_el) if n_el > 1 else np.zeros(1))
    if signs == 2:
        axes.append(np.array([-1.0, 1.0]))
    mesh = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    z = np.zeros((len(mesh), N_VARS))
    z[:, scal] = mesh[:, : len(scal)]
    if n_dir:
        az = mesh[:, len(scal)]
        el = mesh[:, len(scal) + 1] if n_dir == 2 else np.zeros(len(mesh))
        z[:, 4:] = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    elif signs == 2:
        z[:, 6] = mesh[:, -1]
    else:
        z[:, 6] = 1.0
    return z[:budget]


def params_record(family: Family, z: np.ndarray) -> dict[str, Any]:
    """The worst gust's parameters of one lane's variables (7,), as summary.json gives them:
    amplitude [m/s] (V_m = a * intensity * peak_factor), amplitude_fraction a, length d_m [m],
    hold h [m], onset t_0 [s], direction (3,) unit vector."""
    p = to_params(family, jnp.asarray(z, jnp.float32)[None])
    a = float(np.asarray(p.amplitude)[0])
    factor = float(np.asarray(peak_factor(family.shape, p.length, p.direction))[0])
    return {
        "amplitude": a * family.intensity * factor,
        "amplitude_fraction": a,
        "length": float(np.asarray(p.length)[0]),
        "hold": float(np.asarray(p.hold)[0]),
        "onset": float(np.asarray(p.onset)[0]),
        "direction": [float(c) for c in np.asarray(p.direction)[0]],
    }


def project(z: jnp.ndarray) -> jnp.ndarray:
    """Iterates back into the variables' domain: scalars clipped to +-Z_CLIP, the direction
    3-vector normalised (the map to the gust is scale-invariant in it)."""
    d = z[:, 4:] / jnp.linalg.norm(z[:, 4:], axis=1, keepdims=True)
    return jnp.concatenate([jnp.clip(z[:, :4], -Z_CLIP, Z_CLIP), d], axis=1)


def bound_probes(family: Family) -> Callable[[jnp.ndarray], jnp.ndarray]:
    """probes(z (7,)) -> (k, 7): z with one active scalar at its lower or upper bound (logit
    -+Z_CLIP: the sigmoid's gradient vanishes there, so an ascent in z approaches a bound only
    slowly) and z with the direction mirrored in each axis that the family's directions span."""
    scal = [i for i in range(4) if family.hi[i] > family.lo[i]]
    d = family.direction
    axes = {"sphere": (4, 5, 6), "horizontal": (4, 5), "vertical": (6,)}.get(d, ()) \
        if isinstance(d, str) else ()  # fmt: skip

    def probes(z: jnp.ndarray) -> jnp.ndarray:
        moves = [z.at[i].set(s * Z_CLIP) for i in scal for s in (-1.0, 1.0)]
        moves += [z.at[j].multiply(-1.0) for j in axes]
        return project(jnp.stack(moves)) if moves else z[None]

    return probes


def discrete_space(family: Family) -> Space:
    """The search space of the 1-cosine family."""
    return Space(
        sample=lambda key, n: sample_variables(family, key, n),
        project=project,
        learning_rate=LEARNING_RATE,
        refine_sigma=REFINE_SIGMA,
        patience=PATIENCE,
        probes=bound_probes(family),
    )


def make_discrete_functions(
    scenario: Scenario,
    controller: str,
    gains: Any,
    family: Family,
    metric: str,
    key: jax.Array,
    *,
    eps: float = SEARCH_EPS,
) -> SearchFunctions:
    """Jitted exact evaluation and smoothed forward-mode gradient of the metric over the
    variables z. Every lane shares the realisation key `key` (sensor noise and stage
    initialisation: those of `coaxjax simulate --seed`), so lanes differ by their gust only."""
    gust = family_gust(scenario, family)
    exact = make_batch_rollout(scenario, controller, gust_model=gust)
    smooth = make_batch_rollout(scenario, controller, gust_model=gust, eps=eps)
    active = active_variables(family)

    def lanes_keys(n: int) -> jax.Array:
        return jnp.broadcast_to(key, (n,))

    @jax.jit
    def evaluate(z):
        m = exact(gains, lanes_keys(z.shape[0]), family.intensity, gust_inputs=to_params(family, z))
        return objective(m, metric), m

    def smooth_value(z):
        m = smooth(
            gains, lanes_keys(z.shape[0]), family.intensity, gust_inputs=to_params(family, z)
        )
        return maximised_values(m, metric), m.failed

    @jax.jit
    def gradient(z):
        # lanes are independent: tangent e_j on every lane gives d v_i / d z_ij for all i at
        # once, so len(active) tangents (vmapped) give the per-lane gradient (forward mode)
        eye = jnp.eye(N_VARS, dtype=z.dtype)[jnp.asarray(active)]

        def jvp(t):
            (v, failed), (dv, _) = jax.jvp(smooth_value, (z,), (jnp.broadcast_to(t, z.shape),))
            return v, failed, dv

        v, failed, dv = jax.vmap(jvp)(eye)
        g = jnp.zeros_like(z).at[:, jnp.asarray(active)].set(dv.T)
        ok = ~failed[0] & jnp.all(jnp.isfinite(g), axis=1)
        return jnp.where(ok, v[0], jnp.nan), jnp.where(ok[:, None], g, 0.0)

    return SearchFunctions(evaluate, gradient)


def replay_toml(scenario: Scenario, family: Family, z: np.ndarray, controller: str) -> dict:
    """The scenario TOML (as a dict) that replays the gust of variables z: the source
    scenario's tables with a [gust] whose intervals are the single worst values and whose
    direction is the worst unit vector, and the resolved mean wind written out (`replay`)."""
    p = params_record(family, z)
    gust = {"model": "one_minus_cosine", "intensity": family.intensity, "drag": scenario.gust_drag}
    src = load_toml(scenario.source).get("gust", {}) if scenario.source != "<defaults>" else {}
    if "airspeed" in src:
        gust["airspeed"] = src["airspeed"]
    for k in SCALARS:
        v = p["amplitude_fraction"] if k == "amplitude" else p[k]
        gust[k] = [v, v]
    gust["direction"] = p["direction"]
    gust["scaling"] = family.scaling
    gust["axis_azimuth"] = family.axis_azimuth
    if "altitude" in src:
        gust["altitude"] = src["altitude"]
    return replay_document(scenario, controller, gust)


def family_record(family: Family) -> dict[str, Any]:
    """The searched family as summary.json gives it (bounds [low, high] per parameter)."""
    rec = {"model": "one_minus_cosine", "intensity": family.intensity}
    for k, lo, hi in zip(SCALARS, family.lo, family.hi, strict=True):
        rec[k] = [float(lo), float(hi)]
    rec["direction"] = (
        family.direction if isinstance(family.direction, str) else list(family.direction)
    )
    rec["airspeed"] = family.airspeed
    rec["scaling"] = family.scaling
    rec["altitude"] = family.altitude
    rec["axis_azimuth"] = family.axis_azimuth
    return rec
