"""Worst-case gust search through the differentiable loop: `coaxjax worst-case`.

Certification-style clearance (COFCLUO's optimisation-based clearance, Menon et al. 2007;
J. G. Jones's statistical discrete gust): within a bounded gust family, find the gust that
maximises a metric of the closed loop. The family is the one a sweep with the scenario's
1-cosine gust draws at random: amplitude fraction, gust length d_m, hold h, onset t_0 within
their option intervals, and the direction option (docs/gusts.md). The search (docs/stress.md):

1. global: n_random samples drawn from the family, evaluated with the exact law;
2. local: the n_starts worst of them start a batched Adam ascent (optax) on the unconstrained
   variables z, mapped into the bounds by a sigmoid (p = lo + (hi - lo) sigmoid(z)) and the
   direction by normalisation; gradients by forward-mode AD through the loop with the
   sliding-mode signs smoothed (tanh(s / eps)); every iterate re-evaluated with the exact law;
3. refine: Gaussian perturbations in z around the best exact point, exact law.
The budget counts closed-loop simulations of one lane (a gradient evaluation carries its
tangents through one simulation and counts as one); random search and a product grid run at
the same budget for comparison. Every reported value comes from the exact law (eps = 0), the
worst gust is written as a scenario TOML that `coaxjax simulate --config` replays, and the
reported `worst_metric` is that replay's value.

Variables z, (N, 7) per lane: [amplitude, length, hold, onset] (sigmoid into their intervals)
and a 3-vector of the direction (sphere: z/|z|; horizontal: (z_x, z_y, 0)/|.|; vertical:
(0, 0, sign z_z), not differentiable, explored by the samples and the refinement; fixed: the
option's vector).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.config import Scenario
from coaxjax.gusts.discrete import DEFAULTS, OneMinusCosineParams, explicit_one_minus_cosine
from coaxjax.metrics import METRIC_KEYS, UNITS, Metrics
from coaxjax.rollout import make_batch_rollout, realisation_keys
from coaxjax.validation import ConfigError

GUSTS = ("one_minus_cosine", "dryden")
SCALARS = ("amplitude", "length", "hold", "onset")  # the sigmoid-mapped variables, in order
N_VARS = len(SCALARS) + 3  # + the direction 3-vector
# metrics the search may maximise: every per-realisation metric but the failure flag and time,
# and the larger of the roll and pitch maximum errors
DERIVED_METRICS = {"max_attitude_error": ("max_error_roll", "max_error_pitch")}
METRICS = tuple(k for k in METRIC_KEYS if k not in ("failed", "failure_time")) + tuple(
    DERIVED_METRICS
)
DEFAULT_METRIC = "l2_error_roll"
DEFAULT_BUDGET = 1000
DEFAULT_CONFIG = "worst_case_realistic"
EVAL_LANES = 64  # lanes per exact-evaluation pass (a multiple of rollout.LANE_BLOCK)
SEARCH_EPS = 0.01  # boundary layer of the smoothed signs for the gradients (docs/tuning.md)
LEARNING_RATE = 0.3  # Adam step in z units (sigmoid slope <= 1/4: <= 7.5 % of an interval)
REFINE_SIGMA = 0.15  # refinement perturbations in z units
Z_CLIP = 6.0  # |z| bound of the scalar variables: sigmoid(6) = 0.9975 of the interval
# stream tags (fold_in) of the search's random draws, so that no two phases share draws
_RANDOM_STARTS, _RANDOM_SEARCH, _REFINE = 1, 2, 3


class Family(NamedTuple):
    """A bounded 1-cosine family. lo, hi: (4,) bounds of SCALARS (amplitude fraction, d_m [m],
    h [m], t_0 [s]); direction: 'sphere' | 'horizontal' | 'vertical' | (3,) fixed vector;
    intensity: V_m,max [m/s]; airspeed [m/s]: the speed converting distance to time."""

    lo: np.ndarray
    hi: np.ndarray
    direction: Any
    intensity: float
    airspeed: float


def one_minus_cosine_family(scenario: Scenario) -> Family:
    """The 1-cosine family a sweep of `scenario` draws (its gust options; 1-cosine defaults
    for the options it does not set). The scenario's gust must be one_minus_cosine."""
    o = {**DEFAULTS, **dict(scenario.gust_options)}
    lo = np.array([o[k][0] for k in SCALARS], float)
    hi = np.array([o[k][1] for k in SCALARS], float)
    d = o["direction"]
    d = d if isinstance(d, str) else tuple(float(c) for c in d)
    return Family(lo, hi, d, float(scenario.intensity), float(o["airspeed"]))


def metric_values(m: Metrics, metric: str) -> jnp.ndarray:
    """The metric to maximise, (N,), NaN where the realisation failed."""
    if metric in DERIVED_METRICS:
        a, b = DERIVED_METRICS[metric]
        return jnp.maximum(getattr(m, a), getattr(m, b))
    return getattr(m, metric)


def objective(m: Metrics, metric: str) -> jnp.ndarray:
    """Ranking value, (N,): the metric, +inf where the realisation failed (a failure is worse
    than any finite value)."""
    return jnp.where(m.failed, jnp.inf, metric_values(m, metric))


# --------------------------------------------------------------------------------------------
# Variables <-> gust parameters
# --------------------------------------------------------------------------------------------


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


def grid_variables(family: Family, budget: int) -> np.ndarray:
    """(n <= budget, 7) variables of a product grid over the active dimensions (endpoints
    included) with the same number L >= 2 of levels per dimension, L^d <= budget. Direction:
    azimuth (L levels over [0, 360) deg) and elevation (L levels over [-90, 90] deg) on the
    sphere, azimuth for 'horizontal', both signs for 'vertical'."""
    scal = [i for i in range(4) if family.hi[i] > family.lo[i]]
    d = family.direction
    n_dir = {"sphere": 2, "horizontal": 1}.get(d, 0) if isinstance(d, str) else 0
    dims = len(scal) + n_dir
    signs = 2 if d == "vertical" else 1
    levels = max(2, int(math.floor((budget / signs) ** (1.0 / max(dims, 1)) + 1e-9)))
    logit_edge = Z_CLIP  # the grid's endpoints: sigmoid(+-Z_CLIP), within 0.25 % of the bounds
    axes = [np.linspace(-logit_edge, logit_edge, levels) for _ in scal]
    if n_dir:
        axes.append(np.linspace(0.0, 2 * np.pi, levels, endpoint=False))
    if n_dir == 2:
        axes.append(np.linspace(-np.pi / 2, np.pi / 2, levels))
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
    amplitude [m/s] (V_m), amplitude_fraction, length d_m [m], hold h [m], onset t_0 [s],
    direction (3,) unit vector."""
    p = to_params(family, jnp.asarray(z, jnp.float32)[None])
    a = float(np.asarray(p.amplitude)[0])
    return {
        "amplitude": a * family.intensity,
        "amplitude_fraction": a,
        "length": float(np.asarray(p.length)[0]),
        "hold": float(np.asarray(p.hold)[0]),
        "onset": float(np.asarray(p.onset)[0]),
        "direction": [float(c) for c in np.asarray(p.direction)[0]],
    }


# --------------------------------------------------------------------------------------------
# The search for one controller
# --------------------------------------------------------------------------------------------


class SearchFunctions(NamedTuple):
    """evaluate(z (EVAL_LANES, 7)) -> (values, Metrics) with the exact law; value_and_grad(z
    (S, 7)) -> (smoothed values (S,), gradient (S, 7)) with the smoothed law."""

    evaluate: Callable[[jnp.ndarray], tuple[jnp.ndarray, Metrics]]
    gradient: Callable[[jnp.ndarray], tuple[jnp.ndarray, jnp.ndarray]]


def make_search_functions(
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
    gust = explicit_one_minus_cosine(dt=scenario.gust_dt, airspeed=family.airspeed)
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
        return metric_values(m, metric), m.failed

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


def evaluate_many(fns: SearchFunctions, z: np.ndarray) -> np.ndarray:
    """Exact ranking values (n,) of n lanes of variables, in passes of EVAL_LANES lanes (the
    last padded by repeating its first lane; padding is not counted)."""
    z = np.asarray(z, np.float32)
    out = []
    for i in range(0, len(z), EVAL_LANES):
        part = z[i : i + EVAL_LANES]
        pad = np.concatenate([part, np.repeat(part[:1], EVAL_LANES - len(part), 0)])
        out.append(np.asarray(fns.evaluate(jnp.asarray(pad))[0])[: len(part)])
    return np.concatenate(out) if out else np.zeros(0)


class Budget(NamedTuple):
    """How a budget of simulations is spent: n_random + iterations * 2 * n_starts + n_refine."""

    n_random: int
    n_starts: int
    iterations: int
    n_refine: int


def split_budget(budget: int) -> Budget:
    """A quarter global samples, up to 16 starts, 10 % refinement (at least 1), the rest gradient
    iterations (each costs one gradient and one exact evaluation per start)."""
    n_random = max(1, budget // 4)
    n_starts = max(1, min(16, n_random, budget // 20))
    n_refine = max(1, budget // 10)
    iterations = max(0, (budget - n_random - n_refine) // (2 * n_starts))
    n_refine = budget - n_random - 2 * n_starts * iterations
    return Budget(n_random, n_starts, iterations, n_refine)


def search(
    fns: SearchFunctions,
    family: Family,
    budget: int,
    seed: int,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Multi-start gradient ascent (module docstring) with `budget` simulations.

    Returns {'z': (7,) best variables, 'value': exact ranking value (+inf: failed),
    'simulations': budget, 'history': (n,) exact values in evaluation order, 'phases':
    per-phase bests}. progress(k) is called with the simulations just spent.
    """
    import optax

    tick = progress or (lambda k: None)
    b = split_budget(budget)
    base = jax.random.fold_in(jax.random.key(seed), 19)
    z0 = np.asarray(sample_variables(family, jax.random.fold_in(base, _RANDOM_STARTS), b.n_random))
    v0 = evaluate_many(fns, z0)
    tick(b.n_random)
    history = [v0]
    order = np.argsort(np.where(np.isnan(v0), -np.inf, v0))[::-1]
    z = jnp.asarray(z0[order[: b.n_starts]], jnp.float32)
    best_z, best_v = z0[order[0]], v0[order[0]]
    phases = {"random": float(best_v)}
    opt = optax.adam(LEARNING_RATE)
    state = opt.init(z)
    for _ in range(b.iterations):
        _, g = fns.gradient(z)
        updates, state = opt.update(-g, state, z)  # ascent: minimise -metric
        z = optax.apply_updates(z, updates)
        z = z.at[:, :4].set(jnp.clip(z[:, :4], -Z_CLIP, Z_CLIP))
        z = z.at[:, 4:].set(z[:, 4:] / jnp.linalg.norm(z[:, 4:], axis=1, keepdims=True))
        v = evaluate_many(fns, np.asarray(z))
        tick(2 * b.n_starts)
        history.append(v)
        i = int(np.nanargmax(np.where(np.isnan(v), -np.inf, v)))
        if v[i] > best_v:
            best_z, best_v = np.asarray(z[i]), v[i]
    phases["gradient"] = float(best_v)
    if b.n_refine:
        noise = jax.random.normal(jax.random.fold_in(base, _REFINE), (b.n_refine, N_VARS))
        zr = np.asarray(best_z)[None] + REFINE_SIGMA * np.asarray(noise)
        vr = evaluate_many(fns, zr)
        tick(b.n_refine)
        history.append(vr)
        i = int(np.nanargmax(np.where(np.isnan(vr), -np.inf, vr)))
        if vr[i] > best_v:
            best_z, best_v = zr[i], vr[i]
    phases["refine"] = float(best_v)
    return {
        "z": np.asarray(best_z, np.float32),
        "value": float(best_v),
        "simulations": budget,
        "history": np.concatenate(history),
        "phases": phases,
        "budget_split": b._asdict(),
    }


def random_search(fns: SearchFunctions, family: Family, budget: int, seed: int) -> dict[str, Any]:
    """Worst of `budget` gusts drawn from the family (its own stream, not the search's)."""
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), 19), _RANDOM_SEARCH)
    z = np.asarray(sample_variables(family, key, budget))
    v = evaluate_many(fns, z)
    i = int(np.nanargmax(np.where(np.isnan(v), -np.inf, v)))
    return {"z": z[i], "value": float(v[i]), "simulations": budget, "values": v}


def grid_search(fns: SearchFunctions, family: Family, budget: int) -> dict[str, Any]:
    """Worst point of the product grid `grid_variables(family, budget)`."""
    z = grid_variables(family, budget)
    v = evaluate_many(fns, z)
    i = int(np.nanargmax(np.where(np.isnan(v), -np.inf, v)))
    return {"z": z[i], "value": float(v[i]), "simulations": len(z)}


# --------------------------------------------------------------------------------------------
# Replay scenario and the command
# --------------------------------------------------------------------------------------------


def replay_toml(scenario: Scenario, family: Family, z: np.ndarray, controller: str) -> dict:
    """The scenario TOML (as a dict) that replays the gust of variables z: the source
    scenario's tables with a [gust] whose intervals are the single worst values and whose
    direction is the worst unit vector, and the resolved mean wind written out."""
    from coaxjax.validation import load_toml

    data = load_toml(scenario.source) if scenario.source != "<defaults>" else {}
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    sc = dict(data.get("scenario", {}))
    sc["name"] = f"worst_{controller}"
    sc["description"] = (
        f"worst 1-cosine gust for {controller} found by coaxjax worst-case in {scenario.name}"
    )
    for k in ("vehicle", "gains"):
        if k in sc and Path(str(sc[k])).exists():
            sc[k] = str(Path(str(sc[k])).resolve())
    if scenario.gains:
        sc["gains"] = str(Path(scenario.gains).resolve())
    data["scenario"] = sc
    p = params_record(family, z)
    old = data.get("gust", {})
    gust = {"model": "one_minus_cosine", "intensity": family.intensity, "drag": scenario.gust_drag}
    if "airspeed" in old:
        gust["airspeed"] = old["airspeed"]
    for k in SCALARS:
        v = p["amplitude_fraction"] if k == "amplitude" else p[k]
        gust[k] = [v, v]
    gust["direction"] = p["direction"]
    data["gust"] = gust
    if scenario.wind is not None and math.hypot(*scenario.mean_wind) > 0.0:
        data["wind"] = {
            "speed": math.hypot(*scenario.mean_wind),
            "reference": "altitude",
            "direction": scenario.wind.direction,
            "reason": f"the mean wind of {scenario.source} at the flight altitude",
        }
    return data


def worst_case_scenario(scenario: Scenario, gust: str) -> Scenario:
    """The scenario whose family is searched: its own gust when it is `gust`, otherwise
    `gust` with its defaults at the scenario's intensity (as `simulate --gust` does)."""
    from coaxjax.simulate import override_gust

    if gust not in GUSTS:
        raise ConfigError("--gust", "", f"unknown gust {gust!r} (allowed: {', '.join(GUSTS)})")
    if gust == "dryden":
        raise ConfigError(
            "--gust",
            "",
            "dryden: the equal-probability turbulence search needs the noise-driven Dryden "
            "primitive, which this version does not have yet (allowed now: one_minus_cosine)",
        )
    return override_gust(scenario, gust if scenario.gust != gust else None, None)


def check_metric(metric: str) -> str:
    if metric not in METRICS:
        raise ConfigError(
            "--metric", "", f"unknown metric {metric!r} (allowed: {', '.join(METRICS)})"
        )
    return metric


def worst_case_controller(
    scenario: Scenario,
    controller: str,
    gains: Any,
    metric: str,
    budget: int,
    seed: int,
    out: Path,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Search, compare and replay one controller; writes DIR/worst_<controller>.toml and
    returns its summary record (plus '_trajectory' and '_history' arrays for the npz)."""
    from coaxjax import results
    from coaxjax.config import load_scenario
    from coaxjax.simulate import simulate_one

    family = one_minus_cosine_family(scenario)
    key = realisation_keys(seed, 0, np.arange(1))[0]  # the realisation `simulate --seed` runs
    fns = make_search_functions(scenario, controller, gains, family, metric, key)
    t = time.perf_counter()
    found = search(fns, family, budget, seed, progress)
    t_search = time.perf_counter() - t
    t = time.perf_counter()
    rnd = random_search(fns, family, budget, seed)
    t_random = time.perf_counter() - t
    grid = grid_search(fns, family, budget)
    best = max((found, rnd, grid), key=lambda r: r["value"])  # never report less than found
    path = results.write_toml(
        out / f"worst_{controller}.toml", replay_toml(scenario, family, best["z"], controller)
    )
    replay = load_scenario(path)
    metrics, traj = simulate_one(replay, controller, gains, seed)
    failed = bool(metrics["failed"])
    if metric in DERIVED_METRICS:
        worst = max(metrics[k] for k in DERIVED_METRICS[metric])
    else:
        worst = metrics[metric]
    finite = lambda v: None if not math.isfinite(v) else v  # noqa: E731  JSON: no inf
    return {
        "metric": metric,
        "unit": UNITS.get(metric, UNITS.get(DERIVED_METRICS.get(metric, ("",))[0], "")),
        "worst_metric": None if failed else worst,
        "failed": failed,
        "failure_time": finite(metrics["failure_time"]) if failed else None,
        "found_by": "search" if best is found else ("random" if best is rnd else "grid"),
        "search_worst": finite(found["value"]),
        "search_failed": found["value"] == math.inf,
        "simulations": found["simulations"],
        "search_phases": {k: finite(v) for k, v in found["phases"].items()},
        "budget_split": found["budget_split"],
        "random_search_worst": finite(rnd["value"]),
        "random_search_failed": rnd["value"] == math.inf,
        "random_search_simulations": rnd["simulations"],
        "grid_worst": finite(grid["value"]),
        "grid_failed": grid["value"] == math.inf,
        "grid_simulations": grid["simulations"],
        **params_record(family, best["z"]),
        "replay": {"config": path.name, "seed": seed, "metrics": metrics},
        "wall_s": {"search": t_search, "random_search": t_random},
        "_trajectory": traj,
        "_history": found["history"],
    }


def family_record(family: Family) -> dict[str, Any]:
    """The searched family as summary.json gives it (bounds [low, high] per parameter)."""
    rec = {"model": "one_minus_cosine", "intensity": family.intensity}
    for k, lo, hi in zip(SCALARS, family.lo, family.hi, strict=True):
        rec[k] = [float(lo), float(hi)]
    rec["direction"] = (
        family.direction if isinstance(family.direction, str) else list(family.direction)
    )
    rec["airspeed"] = family.airspeed
    return rec


def _request(scenario: Scenario, gust: str, metric: str, budget: int, seed: int) -> dict:
    """What a run computes (a resumed run must ask for the same)."""
    from coaxjax.rundir import file_digest

    src = scenario.source
    digest = file_digest(src) if src != "<defaults>" and Path(src).exists() else ""
    return {"config": str(src), "config_sha256": digest, "gust": gust, "metric": metric,
            "budget": budget, "seed": seed}  # fmt: skip


def run_worst_case(
    controller: str | Sequence[str] = "all",
    gust: str = "one_minus_cosine",
    config: str | Path | None = None,
    budget: int = DEFAULT_BUDGET,
    metric: str = DEFAULT_METRIC,
    seed: int = 0,
    out: str | Path = "out/worst_case",
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """`coaxjax worst-case`: the worst gust of the family for every requested controller.

    Writes DIR/summary.json, DIR/worst_<controller>.toml (replayable by `coaxjax simulate
    --config`), DIR/worst_case.npz (trajectories and search histories, for the notebooks),
    DIR/worst_case.png and, per finished controller, DIR/controllers/<name>.json, which a
    `--resume` run keeps instead of recomputing.
    """
    import shutil

    from tqdm.auto import tqdm

    from coaxjax import controllers as ctl
    from coaxjax import results
    from coaxjax.config import load_scenario
    from coaxjax.rundir import holds_run, lock
    from coaxjax.simulate import resolve_controllers, resolve_gains, write_trajectories
    from coaxjax.worker import call_interruptibly

    if resume and overwrite:
        raise ConfigError("--overwrite", "", "cannot be combined with --resume")
    metric = check_metric(metric)
    if budget < 4:
        raise ConfigError("--budget", "", f"must be >= 4 simulations, got {budget}")
    names = resolve_controllers(controller)
    scenario = worst_case_scenario(load_scenario(config or DEFAULT_CONFIG), gust)
    gains = resolve_gains(names, scenario.gains, scenario)
    request = _request(scenario, gust, metric, budget, seed)
    out = Path(out)
    with lock(out):
        if holds_run(out) and not (resume or overwrite):
            raise ConfigError("--out", "", f"{out} already holds a run; continue it with "
                              "--resume or replace it with --overwrite")  # fmt: skip
        if overwrite:
            for p in out.iterdir():
                if p.name != ".coaxjax.lock":
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
        done_dir = out / "controllers"
        per: dict[str, dict] = {}
        arrays: dict[str, dict] = {}
        bar = tqdm(
            total=len(names) * budget, unit="sim", desc="worst-case search", disable=not progress
        )
        for name in names:
            done = done_dir / f"{name}.json"
            if resume and done.exists():
                import json

                rec = json.loads(done.read_text())
                if rec.get("request") != request:
                    raise ConfigError("--resume", "", f"{out} holds a run of another request "
                                      f"({rec.get('request')}); use --overwrite")  # fmt: skip
                per[name] = rec["result"]
                data = np.load(out / "controllers" / f"{name}.npz")
                arrays[name] = {k: data[k] for k in data.files}
                bar.update(budget)
                continue
            bar.set_postfix_str(name)
            rec = call_interruptibly(
                worst_case_controller, scenario, name, gains[name], metric, budget, seed, out,
                bar.update,
            )  # fmt: skip
            traj, hist = rec.pop("_trajectory"), rec.pop("_history")
            arrays[name] = {**traj, "search_history": hist}
            results.write_npz(out / "controllers" / f"{name}.npz", **arrays[name])
            results.write_json(done, {"request": request, "result": rec})
            per[name] = rec
        bar.close()
        write_trajectories(out / "worst_case.npz", arrays)
        from coaxjax.plots.worst_case import worst_case_figure

        fig = worst_case_figure(arrays, per, out / "worst_case.png")
        summary = {
            "command": "worst-case",
            "request": request,
            "scenario": scenario.to_dict(),
            "family": family_record(one_minus_cosine_family(scenario)),
            "metric": metric,
            "units": UNITS,
            "controllers": per,
            "gains": {n: ctl.gains_to_dict(n, gains[n]) for n in names},
            "files": ["worst_case.npz", fig.name, *[f"worst_{n}.toml" for n in names]],
            "replay": "coaxjax simulate --config DIR/worst_<controller>.toml --controller "
            f"<controller> --seed {seed}",
        }
        results.write_summary(out, summary)
    return summary
