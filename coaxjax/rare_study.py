"""`coaxjax rare-event` and `coaxjax envelope`: failure probabilities far below what a sweep can
see, and the gust-tolerance envelope found by search, for the closed loop.

rare-event: P(event) per controller at one intensity, in the standard-normal space of the
scenario's turbulence (coaxjax/noise_space.py), by subset simulation or cross-entropy
importance sampling (coaxjax/rare_event.py). Sample number i of a run is the sweep's
realisation i of `seed` (realisation_keys(seed, 0, i)): its key gives the gust normals (level 0
of subset simulation is the sweep's first n realisations) and seeds the realistic loop's sensor
noise, which every proposal redraws from its prior (a fresh key). The event is
"METRIC > VALUE" (a failed realisation counts as exceeding, as in the sweep's envelope) or
"failed" (graded by max_position_error against the scenario's failure limit).

envelope: the largest intensity with P(METRIC <= VALUE) >= q per controller (coaxjax/envelope.py),
by per-lane bisection on the intensity of N fixed realisations (common random numbers).

Both write DIR/summary.json and one DIR/<controller>/ per controller (result.json, plus the
event realisations' normals and keys in events.npz for replay, or tolerated.npz); a run is
resumable per controller (--resume; coaxjax.studies owns the run directory).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax import rare_event
from coaxjax.config import Scenario, check_duration, lane_winds, load_scenario
from coaxjax.envelope import envelope_dict, search_envelope
from coaxjax.metrics import METRIC_KEYS, UNITS, Metrics
from coaxjax.noise_space import gust_noise_shape, gust_normals, make_noise_driven_gust
from coaxjax.rollout import make_batch_rollout, realisation_keys
from coaxjax.simulate import override_gust, resolve_controllers, resolve_gains
from coaxjax.studies import Run, Study, run_study
from coaxjax.validation import ConfigError

ENVELOPE_METHODS = ("search", "subset")
EVENT_METRICS = tuple(k for k in METRIC_KEYS if k not in ("failed", "failure_time"))
_CONDITION = re.compile(r"^\s*([A-Za-z_0-9]+)\s*(<=|>=|>|<)\s*([^\s]+)\s*$")


class Event(NamedTuple):
    """The event Y > threshold of the score Y = sign * metric (`event_score`; a failed
    realisation has Y = +inf, so it always counts): sign +1 for 'METRIC > VALUE' (threshold =
    VALUE), -1 for 'METRIC < VALUE' (threshold = -VALUE, e.g. failure_margin < 0); text: as
    given."""

    metric: str
    threshold: float
    text: str
    sign: float = 1.0


def _condition(text: str, ops: tuple[str, str], source: str) -> tuple[str, str, float]:
    """(metric, op, value) of 'METRIC OP VALUE', op one of `ops`."""
    m = _CONDITION.match(text)
    if not m or m.group(2) not in ops:
        raise ConfigError(
            source, "", f"{text!r} is not 'METRIC {ops[0]} VALUE' or 'METRIC {ops[1]} VALUE' "
            f"(METRIC one of {', '.join(EVENT_METRICS)})",
        )  # fmt: skip
    metric, value = m.group(1), m.group(3)
    if metric not in EVENT_METRICS:
        raise ConfigError(source, "", f"unknown metric {metric!r} (allowed: "
                          f"{', '.join(EVENT_METRICS)})")  # fmt: skip
    try:
        threshold = float(value)
    except ValueError:
        raise ConfigError(source, "", f"threshold {value!r} is not a number") from None
    if not math.isfinite(threshold):
        raise ConfigError(source, "", f"threshold {value!r} must be finite")
    return metric, m.group(2), threshold


def parse_event(texts: Sequence[str], scenario: Scenario, source: str = "--event") -> Event:
    """The event of --event flags: at most one 'METRIC > VALUE' or 'METRIC < VALUE', and/or
    'failed' (a failed realisation is always an event).

    'failed' alone is max_position_error > the scenario's failure limit (max_position_error,
    m) or failed: the same realisations as `failed`, graded for the level thresholds."""
    texts = [t.strip() for t in texts]
    conds = [t for t in texts if t != "failed"]
    if len(conds) > 1:
        raise ConfigError(source, "", f"at most one 'METRIC > VALUE' event, got {len(conds)}")
    if not conds:
        if not texts:
            raise ConfigError(source, "", "missing (allowed: 'METRIC > VALUE', "
                              "'METRIC < VALUE' or failed)")  # fmt: skip
        return Event("max_position_error", float(scenario.max_position_error), "failed")
    metric, op, value = _condition(conds[0], (">", "<"), source)
    text = f"{metric} {op} {value:g}" + (" or failed" if "failed" in texts else "")
    sign = 1.0 if op == ">" else -1.0
    return Event(metric, sign * value, text, sign)


def parse_limit(text: str, source: str = "--limit") -> Event:
    """The envelope's 'METRIC <= VALUE' or 'METRIC >= VALUE' a realisation must meet, as the
    Event of its violation (a failed realisation violates every limit)."""
    metric, op, value = _condition(text, ("<=", ">="), source)
    sign = 1.0 if op == "<=" else -1.0
    return Event(metric, sign * value, f"{metric} {op} {value:g}", sign)


def event_score(m: Metrics, metric: str, sign: float = 1.0) -> np.ndarray:
    """(N,) the event's performance Y: sign * the metric, +inf where the realisation failed."""
    y = sign * np.asarray(getattr(m, metric), np.float64)
    return np.where(np.asarray(m.failed), np.inf, y)


def check_samples_per_level(n: int) -> None:
    """Subset simulation's n: a whole number of chains n p0 (p0 = 0.1) dividing n, n >= 20."""
    if n < 20 or n % round(n * 0.1):
        raise ConfigError("--samples-per-level", "", f"must be a multiple of 10 and >= 20, got "
                          f"{n}")  # fmt: skip


def study_scenario(
    config: str | Path, intensity: Any, duration: float | None, burn_in: float | None
) -> Scenario:
    """The scenario of a run: the config with --duration / --burn-in / --intensity applied."""
    sc = load_scenario(config)
    if burn_in is not None:
        sc = sc.with_burn_in(burn_in, "--burn-in", "")
    if duration is not None:
        d = check_duration(duration, sc.control_dt, sc.gust_dt, sc.t0, "--duration", "")
        sc = sc.replace(duration=d)
    sc = sc.check_onset("--duration" if duration is not None else "--burn-in", "")
    return override_gust(sc, None, None if intensity is None else str(intensity))


class NoiseSpace(NamedTuple):
    """The closed loop as a rare-event problem: draw(start, m) and performance(u, aux) of
    coaxjax/rare_event.py; aux = the keys' data (m, 2) uint32."""

    draw: Callable[[int, int], tuple[np.ndarray, np.ndarray]]
    performance: Callable[[np.ndarray, np.ndarray], np.ndarray]
    shape: tuple[int, int]


def _sweep_draw(scenario: Scenario, seed: int):
    """draw(start, m) of the sweep's realisations start.. of `seed`: (their gust normals, the
    data of their keys)."""
    normals = jax.jit(lambda keys: gust_normals(scenario, keys))

    def draw(start: int, m: int) -> tuple[np.ndarray, np.ndarray]:
        keys = realisation_keys(seed, 0, np.arange(start, start + m))
        return np.asarray(normals(keys)), np.asarray(jax.random.key_data(keys))

    return draw


def closed_loop_space(
    scenario: Scenario, controller: str, gains: Any, intensity: float, seed: int, event: Event
) -> NoiseSpace:
    """draw: the sweep's realisations start.. of `seed` (their gust normals and keys);
    performance: the event score of the noise-driven closed loop (rollout `gust_model=`)."""
    from coaxjax import worker

    driven = make_noise_driven_gust(scenario)
    batch = jax.jit(make_batch_rollout(scenario, controller, gust_model=driven))

    def performance(u: np.ndarray, aux: np.ndarray) -> np.ndarray:
        keys = jax.random.wrap_key_data(jnp.asarray(aux))
        run = lambda: batch(gains, keys, intensity, None, jnp.asarray(u))  # noqa: E731
        return event_score(worker.call_interruptibly(run), event.metric, event.sign)

    return NoiseSpace(_sweep_draw(scenario, seed), performance, gust_noise_shape(scenario))


def decade_envelopes(tail: Sequence[dict[str, Any]], p_min: float) -> dict[str, Any]:
    """The subset envelope at every decade P = 1e-1, 1e-2, ... >= p_min (and at p_min): {P:
    {"tolerated_intensity", "ci"}} from a result's `tail` (each level's intensity, cumulative P
    and CoV), by `rare_event.tail_quantile` on the levels it describes (T = -Y)."""
    cum = [t["probability_violated"] for t in tail]
    cov = [math.inf if t["cov"] is None else t["cov"] for t in tail]  # None: written for inf

    def level_cov(k: int) -> float:  # delta_k from the cumulative CoVs (squares add)
        prev = cov[k - 1] if k else 0.0
        return math.sqrt(max(0.0, cov[k] ** 2 - prev**2)) if math.isfinite(cov[k]) else math.inf

    levels = [{"threshold": -t["intensity"],
               "conditional_probability": c / (cum[k - 1] if k else 1.0), "cov": level_cov(k)}
              for k, (t, c) in enumerate(zip(tail, cum, strict=True))]  # fmt: skip
    ps = [10.0**-k for k in range(1, 1 + math.floor(-math.log10(p_min) + 1e-9))]
    out = {}
    for p in sorted({*ps, p_min}, reverse=True):
        y, (y_lo, y_hi) = rare_event.tail_quantile(levels, p)
        out[f"{p:g}"] = {"tolerated_intensity": -y, "ci": [max(0.0, -y_hi), -y_lo]}
    return out


def _passes_at(
    batch: Callable[..., Metrics], gains: Any, keys: jax.Array, limit: Event, high: float,
    steps: int, winds: tuple[Scenario, ...] | None, gust_inputs: Any = None,
) -> Callable[[np.ndarray], np.ndarray]:  # fmt: skip
    """passes(levels (N,)) -> (N,) bool: lane i meets `limit` at intensity levels[i] (snapped to
    the envelope grid's point high m / 2^steps and flown in that point's wind, where winds)."""
    from coaxjax import worker

    def passes(levels: np.ndarray) -> np.ndarray:
        lanes = {}
        if winds is not None:  # the grid point m of each lane, and its wind
            m = np.rint(np.asarray(levels) / high * 2**steps).astype(np.int32)
            levels, lanes = high * m / 2**steps, {"wind_index": jnp.asarray(m)}
        x = jnp.asarray(levels, jnp.float32)
        run = lambda: batch(gains, keys, x, None, gust_inputs, **lanes)  # noqa: E731
        y = event_score(worker.call_interruptibly(run), limit.metric, limit.sign)
        return ~(y > limit.threshold)

    return passes


def tolerance_space(
    scenario: Scenario, controller: str, gains: Any, limit: Event, high: float, steps: int,
    seed: int,
) -> NoiseSpace:  # fmt: skip
    """The envelope as a rare-event problem: performance(u, aux) = -T, T the largest intensity
    in [0, high] at which the realisation (gust normals u, sensor-noise key aux) meets `limit`,
    by per-lane bisection (`envelope.tolerated_intensities`, steps + 2 flights per sample, each
    intensity in its own wind where the scenario's wind follows the intensity). With T falling
    monotonically into failure, P(-T > -I) = P(T < I) = P(the limit is violated at I)."""
    from coaxjax.envelope import tolerated_intensities

    winds = envelope_grid(scenario, high, steps)
    driven = make_noise_driven_gust(scenario, winds)
    batch = jax.jit(make_batch_rollout(scenario, controller, gust_model=driven, winds=winds))

    def performance(u: np.ndarray, aux: np.ndarray) -> np.ndarray:
        keys = jax.random.wrap_key_data(jnp.asarray(aux))
        passes = _passes_at(batch, gains, keys, limit, high, steps, winds, jnp.asarray(u))
        return -tolerated_intensities(passes, len(aux), high, steps=steps)[0]

    return NoiseSpace(_sweep_draw(scenario, seed), performance, gust_noise_shape(scenario))


def crude_monte_carlo(
    scenario: Scenario, controller: str, gains: Any, intensity: float, seed: int,
    event: Event, n: int, chunk: int = 4096,
) -> dict[str, Any]:  # fmt: skip
    """Crude Monte Carlo of the same event with the key-driven loop (a sweep's realisations of
    `seed`): probability k/n, Wilson 95 % CI, CoV sqrt((1 - p) / (n p))."""
    from coaxjax.stats import wilson_interval

    batch = jax.jit(make_batch_rollout(scenario, controller))
    k = 0
    for start in range(0, n, chunk):
        keys = realisation_keys(seed, 0, np.arange(start, min(n, start + chunk)))
        y = event_score(batch(gains, keys, intensity), event.metric, event.sign)
        k += int(np.sum(y > event.threshold))
    p = k / n
    cov = math.sqrt((1 - p) / (n * p)) if k else math.inf
    return {"probability": p, "cov": cov, "ci": list(wilson_interval(k, n)), "events": k,
            "simulations": n, "method": "crude_monte_carlo", "event": event.text}  # fmt: skip


# --- run directories (per-controller resume: coaxjax.studies) -------------------------------


def _study(command: str, request: dict[str, Any], names: Sequence[str],
           compute: Callable[[str, Path], dict], finish: Callable) -> Study:  # fmt: skip
    """The Study of rare-event or envelope: one unit per controller, computed into
    DIR/<controller>/ (its result.json written beside the files `compute` writes there)."""
    from coaxjax import results

    def unit(name: str, run: Run) -> dict[str, Any]:
        d = run.out / name
        d.mkdir(exist_ok=True)
        record = compute(name, d)
        results.write_json(d / "result.json", record)
        return record

    return Study(command, request, tuple(names), unit, finish)


def _request(sc: Scenario, gains: str | Path | None, **settings: Any) -> dict[str, Any]:
    """What a rare-event or envelope run computes: its settings, the resolved scenario and the
    digest of a --gains file (a resumed run must ask for the same)."""
    from coaxjax.rundir import file_digest

    digest = file_digest(gains) if gains and Path(gains).is_file() else None
    return {**settings, "duration": sc.duration, "burn_in": sc.burn_in, "scenario": sc.to_dict(),
            "gains": str(gains) if gains else None, "gains_sha256": digest}  # fmt: skip


def _progress(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="sim", desc=desc, disable=not enabled, leave=False)


def estimate_dict(e: rare_event.Estimate, event: Event) -> dict[str, Any]:
    """summary.json fields of one controller's estimate."""
    return {
        "probability": e.probability,
        "cov": e.cov,
        "ci": list(e.ci),
        "simulations": e.simulations,
        "method": e.method,
        "event": event.text,
        "converged": e.converged,
        "events_saved": int(len(e.event_y)),
        "levels": e.levels,
        **e.extra,
    }


def run_rare_event(
    controller: str,
    intensity: Any,
    events: Sequence[str],
    out: str | Path,
    *,
    method: str = "subset",
    budget: int = 50_000,
    samples_per_level: int = 2000,
    config: str | Path = "paper",
    duration: float | None = None,
    burn_in: float | None = None,
    seed: int = 0,
    gains: str | Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Estimate P(event) per controller (module docstring); writes `out`, returns the summary."""
    from coaxjax import results

    if method not in rare_event.METHODS:
        raise ConfigError("--method", "", f"unknown method {method!r} (allowed: "
                          f"{', '.join(rare_event.METHODS)})")  # fmt: skip
    sc = study_scenario(config, intensity, duration, burn_in)
    shape = gust_noise_shape(sc)  # ConfigError for a gust without a noise space
    event = parse_event(events, sc)
    check_samples_per_level(samples_per_level)
    if budget < 2 * samples_per_level:
        raise ConfigError("--budget", "", f"must be at least 2 x --samples-per-level = "
                          f"{2 * samples_per_level}, got {budget}")  # fmt: skip
    names = resolve_controllers(controller)
    gain_sets = resolve_gains(names, gains or sc.gains, sc)
    request = _request(sc, gains, config=str(config), controllers=names, intensity=sc.intensity,
                       event=event.text, method=method, budget=budget,
                       samples_per_level=samples_per_level, seed=seed)  # fmt: skip

    def compute(name: str, d: Path) -> dict[str, Any]:
        space = closed_loop_space(sc, name, gain_sets[name], sc.intensity, seed, event)
        with _progress(budget, f"rare-event {name}", progress) as bar:
            est = rare_event.METHODS[method](
                space.performance, space.draw, event.threshold, n=samples_per_level,
                budget=budget, progress=bar.update,
            )  # fmt: skip
        results.write_npz(d / "events.npz", normals=est.event_u, key_data=est.event_aux,
                          score=est.event_y, intensity=np.float64(sc.intensity))  # fmt: skip
        return estimate_dict(est, event)

    def finish(per: dict[str, dict], run: Run) -> dict[str, Any]:
        summary = {
            "command": "rare-event",
            "scenario": sc.to_dict(),
            "turbulence": sc.turbulence(),
            "noise_shape": list(shape),
            "event": event.text,
            "event_metric_units": UNITS[event.metric],
            "method": method,
            "seed": seed,
            "controllers": per,
            "files": [
                *[f"{n}/result.json" for n in names],
                *[f"{n}/events.npz" for n in names],
            ],  # fmt: skip
        }
        warnings = estimate_warnings(per, shape)
        return summary | ({"warnings": warnings} if warnings else {})

    study = _study("rare-event", request, names, compute, finish)
    return run_study(study, out, resume=resume, overwrite=overwrite)


MIN_EFFECTIVE_SAMPLES = 30  # below this an importance-sampling CI is not trusted (docs)


def estimate_warnings(per: dict[str, dict[str, Any]], shape: Sequence[int]) -> list[str]:
    """Lines for stderr where an estimate's CI cannot be trusted (docs/rare_events.md): a
    cross-entropy run with a small effective sample size, a subset run that ran out of budget."""
    out = []
    dim = int(np.prod(shape))
    for name, r in per.items():
        ess = r.get("effective_sample_size")
        if ess is not None and ess < MIN_EFFECTIVE_SAMPLES:
            out.append(
                f"{name}: cross-entropy effective sample size {ess:.3g} < "
                f"{MIN_EFFECTIVE_SAMPLES} in a {dim}-dimensional noise space: the estimate "
                "and its CI are not to be trusted; use --method subset"
            )
        if r.get("stalled"):
            top = r["levels"][-1]["threshold"]
            out.append(
                f"{name}: no sample above level {len(r['levels']) - 1} (every one at "
                f"{top:.6g}: the metric saturates there): the levels cannot rise; "
                f"{r['probability']:.3g} is an upper estimate that more --budget does not lower"
            )
        elif not r.get("converged", True):
            out.append(
                f"{name}: the budget ran out at level {len(r['levels'])}: "
                f"{r['probability']:.3g} is an upper estimate; raise --budget"
            )
    return out


def replay_events(out: str | Path, controller: str) -> Metrics:
    """Fly again the event realisations saved by `coaxjax rare-event` in `out` for
    `controller` (events.npz: their gust normals and keys); returns their Metrics."""
    from coaxjax.studies import MANIFEST

    out = Path(out)
    s = json.loads((out / MANIFEST).read_text())["request"]
    sc = study_scenario(s["config"], s["intensity"], s["duration"], s["burn_in"])
    gains = resolve_gains([controller], s["gains"] or sc.gains, sc)[controller]
    data = np.load(out / controller / "events.npz")
    keys = jax.random.wrap_key_data(jnp.asarray(data["key_data"]))
    batch = make_batch_rollout(sc, controller, gust_model=make_noise_driven_gust(sc))
    return jax.jit(batch)(gains, keys, float(data["intensity"]), None, jnp.asarray(data["normals"]))


def intensity_limit(sc: Scenario) -> float:
    """The largest intensity the scenario's turbulence allows, capped at gusts.MAX_INTENSITY.

    A fixed mean wind: Taylor's check (V >= 3 sigma_u). The wind of each intensity (V grows with
    sigma_w, V / sigma_u fixed): the gust step, dt <= (fastest filter time constant) / 5 with
    every time constant L / V shrinking as 1 / sigma_w."""
    from coaxjax.gusts import MAX_INTENSITY, gust_parameters

    ref = sc.at_intensity(1.0, "--max-intensity", "") if sc.wind_from_intensity else sc
    opts = {"altitude": ref.path.altitude, **dict(ref.gust_options)}
    p = gust_parameters(ref.gust, 1.0, **opts)
    if sc.wind_from_intensity and "max_dt" in p:
        return min(MAX_INTENSITY, p["max_dt"] / sc.gust_dt * (1 - 1e-9))
    if p.get("taylor_min_ratio", 0.0) > 0:
        return min(MAX_INTENSITY, p["taylor_ratio"] / p["taylor_min_ratio"] * (1 - 1e-9))
    return MAX_INTENSITY


def envelope_grid(sc: Scenario, high: float, steps: int) -> tuple[Scenario, ...] | None:
    """The winds of an envelope search: bisection from [0, high] in `steps` halvings only ever
    flies the intensities high m / 2^steps, so with the wind of each intensity the search is
    one batch over that grid's 2^steps + 1 pinned scenarios (`config.lane_winds`; the lane's
    index is m). None with a fixed wind."""
    grid = high * np.arange(2**steps + 1) / 2**steps
    return lane_winds(sc, grid, "--max-intensity", "grid")


def run_envelope(
    controller: str,
    limit: str,
    out: str | Path,
    *,
    probability: float = 0.95,
    method: str = "search",
    realisations: int = 1000,
    samples_per_level: int = 1000,
    max_intensity: float | None = None,
    steps: int = 12,
    config: str | Path = "paper",
    duration: float | None = None,
    burn_in: float | None = None,
    seed: int = 0,
    gains: str | Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """The gust-tolerance envelope per controller (module docstring): method "search", the
    order statistic of `realisations` fixed realisations' tolerated intensities; "subset", the
    1 - probability quantile of the tolerated intensity by subset simulation
    (`tolerance_space`, `samples_per_level` per level), for probabilities of violation far
    below 1 / realisations."""
    from coaxjax import results

    lim = parse_limit(limit)
    if not 0.0 < probability < 1.0:
        raise ConfigError("--probability", "", f"must be in (0, 1), got {probability:g}")
    if method not in ENVELOPE_METHODS:
        raise ConfigError("--method", "", f"unknown method {method!r} (allowed: "
                          f"{', '.join(ENVELOPE_METHODS)})")  # fmt: skip
    p0 = 0.1
    if method == "subset":
        check_samples_per_level(samples_per_level)
    if method == "subset" and 1.0 - probability > p0:
        raise ConfigError("--probability", "", f"the subset method is for q >= {1 - p0:g} (a "
                          f"violation probability <= {p0:g}), got {probability:g}; use "
                          "--method search")  # fmt: skip
    sc = study_scenario(config, None, duration, burn_in)
    high = intensity_limit(sc) if max_intensity is None else float(max_intensity)
    if max_intensity is not None:
        sc.at_intensity(high, "--max-intensity", "")  # Taylor's check at its wind
    winds = envelope_grid(sc, high, steps)
    names = resolve_controllers(controller)
    gain_sets = resolve_gains(names, gains or sc.gains, sc)
    text = lim.text
    request = _request(sc, gains, config=str(config), controllers=names, limit=text,
                       probability=probability, method=method, realisations=realisations,
                       samples_per_level=samples_per_level, max_intensity=high, steps=steps,
                       seed=seed)  # fmt: skip
    keys = realisation_keys(seed, 0, np.arange(realisations))

    def search(name: str, d: Path) -> dict[str, Any]:
        batch = jax.jit(make_batch_rollout(sc, name, winds=winds))
        passes = _passes_at(batch, gain_sets[name], keys, lim, high, steps, winds)

        with _progress((steps + 2) * realisations, f"envelope {name}", progress) as bar:
            env = search_envelope(passes, realisations, probability, high, steps=steps,
                                  progress=bar.update)  # fmt: skip
        results.write_npz(d / "tolerated.npz", tolerated=env.tolerated)
        return {**envelope_dict(env), "limit": text, "probability": probability,
                "method": "search"}  # fmt: skip

    def subset(name: str, d: Path) -> dict[str, Any]:
        space = tolerance_space(sc, name, gain_sets[name], lim, high, steps, seed)
        n, p = samples_per_level, 1.0 - probability
        levels = rare_event.levels_for(p, p0)  # ties (p_j > p0) may need one more
        budget = n + (levels + 1) * (n - round(n * p0))
        with _progress((n + levels * (n - round(n * p0))) * (steps + 2), f"envelope {name}",
                       progress) as bar:  # fmt: skip
            est = rare_event.subset_simulation(
                space.performance, space.draw, math.inf, n=n, p0=p0, budget=budget,
                progress=lambda k: bar.update(k * (steps + 2)), down_to=p,
            )  # fmt: skip
        cum = np.cumprod([lv["conditional_probability"] for lv in est.levels])
        covs = np.sqrt(np.cumsum([lv["cov"] ** 2 for lv in est.levels]))
        tail = [{"intensity": float(-lv["threshold"]), "probability_violated": float(c),
                 "cov": float(v)}
                for lv, c, v in zip(est.levels, cum, covs, strict=True)]  # fmt: skip
        env = decade_envelopes(tail, p)[f"{p:g}"]
        est_i, ci = env["tolerated_intensity"], env["ci"]
        return {"tolerated_intensity": est_i, "ci": ci, "at_least": est_i >= high,
                "ci_high_at_least": ci[1] >= high, "simulations": est.simulations * (steps + 2),
                "samples": est.simulations, "search_high": high, "tail": tail,
                "limit": text, "probability": probability, "method": "subset"}  # fmt: skip

    compute = search if method == "search" else subset

    def finish(per: dict[str, dict], run: Run) -> dict[str, Any]:
        summary = {
            "command": "envelope",
            "scenario": sc.to_dict(),
            "limit": text,
            "limit_units": UNITS[lim.metric],
            "probability": probability,
            "method": method,
            **(
                {"realisations": realisations}
                if method == "search"
                else {"samples_per_level": samples_per_level}
            ),
            "seed": seed,
            "controllers": per,
            "files": [
                *[f"{n}/result.json" for n in names],
                *([f"{n}/tolerated.npz" for n in names] if method == "search" else []),
                *(["violation_tail.png"] if method == "subset" else []),
            ],  # fmt: skip
        }
        if method == "subset":
            from coaxjax.plots.rare_events import violation_tail_figure

            for r in per.values():  # derived from `tail`, so a resumed run has them too
                r["envelopes"] = decade_envelopes(r["tail"], 1.0 - probability)

            violation_tail_figure(per, text, probability, run.out / "violation_tail.png")
        return summary

    study = _study("envelope", request, names, compute, finish)
    return run_study(study, out, resume=resume, overwrite=overwrite)
