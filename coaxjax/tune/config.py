"""Tuning configuration: configs/tuning/*.toml validated into a `TuneConfig`.

Part of the `coaxjax.tune` package (its docstring and docs/tuning.md describe the method).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from coaxjax.config import (
    ConfigError,
    Scenario,
    as_bool,
    as_float,
    as_int,
    as_seed,
    as_str,
    check_duration,
    check_keys,
    get_table,
    lane_winds,
    load_scenario,
    load_toml,
    parse_intensities,
    resolve_path,
    wind_of,
)
from coaxjax.gusts import MAX_INTENSITY  # noqa: F401 - re-exported (tune.MAX_INTENSITY)
from coaxjax.validation import MAX_REALISATIONS, REALISATIONS_WHY

METHODS = ("gradient", "es")
RISKS = ("mean", "cvar")
SCHEDULES = ("constant", "cosine", "exponential")
AD_MODES = ("reverse", "forward")
DEFAULT_CONFIG = "default"  # configs/tuning/default.toml

TUNE_KEYS = {
    "tuning": (
        "scenario",
        "duration",
        "burn_in",
        "gust",
        "intensities",
        "wind_of",
        "iterations",
        "realisations",
        "seed",
        "method",
        "gains",
        "max_log_ratio",
        "checkpoint_every",
    ),
    "methods": None,  # controller -> method override
    "objective": ("lambda_effort", "position_weight", "risk", "cvar_level", "failure_penalty"),
    "optimizer": ("learning_rate", "schedule", "final_fraction", "warmup", "clip", "b1", "b2"),
    "smoothing": ("eps", "ad_mode", "controllers"),
    "es": ("sigma", "pairs", "realisations"),
    "heldout": ("seed", "realisations", "eval_every"),
    "pareto": ("weights", "count", "low", "high", "compare_cvar"),
}
ES_STREAM = 0x7E5E5  # fold_in tag of the ES noise stream (never an intensity index)


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


class Budget(NamedTuple):
    """The training compute of one controller (docs/tuning.md, "Budget"): `iterations`
    optimizer steps, each simulating `gain_sets` gain sets on the same `realisations` gust
    realisations per intensity at each of `intensities` intensities, each rollout
    `steps_per_rollout` control steps (burn-in + window). realisation_steps is their product:
    the same for every controller and method (the ES spends it on fewer gusts per step)."""

    iterations: int
    realisations: int
    gain_sets: int
    intensities: int
    steps_per_rollout: int

    @property
    def realisation_steps(self) -> int:
        return (
            self.iterations
            * self.gain_sets
            * self.intensities
            * self.realisations
            * self.steps_per_rollout
        )


@dataclasses.dataclass(frozen=True)
class ObjectiveSpec:
    """Weights of the per-realisation cost (module docstring): lambda_effort [deg^2],
    position_weight [deg^2 / m^2], failure_penalty P [deg^2]; risk 'mean' or 'cvar' at
    cvar_level alpha in (0, 1)."""

    lambda_effort: float = 1.0
    position_weight: float = 0.0
    risk: str = "mean"
    cvar_level: float = 0.9
    failure_penalty: float = 1000.0


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """A resolved tuning configuration (configs/tuning/*.toml, docs/tuning.md)."""

    scenario: Scenario
    intensities: tuple[float, ...]
    intensity_labels: tuple[str, ...]
    wind_of: Any = None  # tuning.wind_of as written (None: each intensity in its own wind)
    iterations: int = 20
    realisations: int = 8
    seed: int = 1
    method: str = "gradient"
    methods: tuple[tuple[str, str], ...] = ()
    gains: str | None = None
    max_log_ratio: float = 2.3
    checkpoint_every: int = 5
    objective: ObjectiveSpec = ObjectiveSpec()
    learning_rate: float = 0.05
    schedule: str = "cosine"
    final_fraction: float = 0.1
    warmup: int = 0
    clip: float = 1.0
    b1: float = 0.9
    b2: float = 0.999
    eps: tuple[float, ...] = (0.03, 0.01)
    eps_by_controller: tuple[tuple[str, tuple[float, ...]], ...] = ()
    ad_mode: str = "forward"
    es_sigma: float = 0.05
    es_pairs: int = 4
    es_realisations: int = 0  # 0: realisations / (2 pairs), at the same iterations
    pareto_weights: tuple[float, ...] = ()  # effort weights of a Pareto study (docs/tuning.md)
    pareto_compare_cvar: bool = False  # also tune at the middle weight with risk = "cvar"
    heldout_seed: int = 1001
    heldout_realisations: int = 32
    eval_every: int = 5
    source: str = "<defaults>"

    @property
    def winds(self) -> tuple[Scenario, ...] | None:
        """The pinned scenario of each training intensity when the wind is that of each
        intensity (`config.lane_winds`), else None (one wind)."""
        return lane_winds(self.scenario, self.intensities, self.source, "tuning.intensities")

    def method_for(self, controller: str) -> str:
        return dict(self.methods).get(controller, self.method)

    def budget_for(self, controller: str) -> Budget:
        """The training budget of `controller` under its method. 'gradient': `iterations`
        steps of one gain set on `realisations` gusts per intensity. 'es': 2 P gain sets (the
        antithetic population, evosax OpenES) on es_realisations gusts per intensity, for
        iterations x realisations / (2 P es_realisations) steps: the same realisation-steps
        (load_tune_config refuses settings where that is not a whole number)."""
        steps = self.scenario.n_burn_steps + self.scenario.n_steps
        nj = len(self.intensities)
        if self.method_for(controller) == "gradient":
            return Budget(self.iterations, self.realisations, 1, nj, steps)
        sets = 2 * self.es_pairs
        n_es = self.es_realisations or self.realisations // sets
        return Budget(self.iterations * self.realisations // (sets * n_es), n_es, sets, nj, steps)

    def cvar_is_mean(self, controller: str) -> bool:
        """Whether CVaR_alpha of the n gusts per intensity that one gain set of `controller`
        trains on is their mean: its worst k = ceil((1 - alpha) n) are all n (the ES with one
        gust per gain set). A CVaR objective then trains on the mean objective; only its scale
        J_ref and the never-worse check (CVaR of the in-sample gusts) would differ."""
        n = self.budget_for(controller).realisations
        return math.ceil((1.0 - self.objective.cvar_level) * n - 1e-9) >= n

    def eps_for(self, controller: str) -> tuple[float, ...]:
        """Boundary-layer stages of `controller` (in the units of its sign arguments)."""
        return dict(self.eps_by_controller).get(controller, self.eps)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["scenario"] = self.scenario.to_dict()
        d["methods"] = dict(self.methods)
        d["eps_by_controller"] = {k: list(v) for k, v in self.eps_by_controller}
        return d

    def fingerprint(self, controller: str, start: Mapping[str, Any]) -> str:
        """Hash of everything that determines the tuning path of `controller`."""
        d = self.to_dict()
        for k in ("source", "checkpoint_every", "eval_every"):
            d.pop(k)
        d["scenario"].pop("source", None)
        d["controller"] = controller
        d["start"] = start
        blob = json.dumps(d, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def load_tune_config(
    config: str | Path | None = None,
    iterations: int | None = None,
    realisations: int | None = None,
    pareto: int | None = None,
) -> TuneConfig:
    """Validate a tuning TOML (configs/tuning/<name>.toml or a path), apply the CLI overrides
    (--iterations, --realisations, --pareto K) and resolve it. Absent keys take the
    TuneConfig defaults.

    Every problem raises ConfigError naming the file and the key.
    """
    from coaxjax import controllers as ctl
    from coaxjax.gusts import GUSTS

    path = resolve_path(config or DEFAULT_CONFIG, "tuning")
    data = load_toml(path)
    check_keys(data, TUNE_KEYS, path)
    t = {}
    for name, allowed in TUNE_KEYS.items():
        t[name] = get_table(data, name, path)
        if allowed is not None:
            check_keys(t[name], allowed, path, f"{name}.")
    dflt = TuneConfig.__dataclass_fields__
    odflt = ObjectiveSpec()

    def num(table: str, key: str, field: str | None = None, **kw: Any) -> float:
        default = dflt[field or key].default if table != "objective" else getattr(odflt, key)
        # every tuning number enters the float32 computation
        return as_float(t[table].get(key, default), path, f"{table}.{key}", float32=True, **kw)

    def integer(table: str, key: str, field: str | None = None, minimum: int = 1) -> int:
        value = t[table].get(key, dflt[field or key].default)
        return as_int(value, path, f"{table}.{key}", minimum=minimum)

    def count(table: str, key: str, field: str | None = None, minimum: int = 1) -> int:
        """A realisation count: at most MAX_REALISATIONS."""
        value = t[table].get(key, dflt[field or key].default)
        return as_int(value, path, f"{table}.{key}", minimum=minimum, maximum=MAX_REALISATIONS,
                      why=REALISATIONS_WHY)  # fmt: skip

    def choice(table: str, key: str, choices: Sequence[str], field: str | None = None) -> str:
        default = dflt[field or key].default if table != "objective" else getattr(odflt, key)
        return as_str(t[table].get(key, default), path, f"{table}.{key}", choices)

    tu = t["tuning"]
    scenario = load_scenario(as_str(tu.get("scenario", "paper"), path, "tuning.scenario"))
    if "gust" in tu:
        scenario = scenario.with_gust(as_str(tu["gust"], path, "tuning.gust", list(GUSTS)))
    if "duration" in tu:
        duration = check_duration(tu["duration"], scenario.control_dt, scenario.gust_dt,
                                  scenario.t0, path, "tuning.duration")  # fmt: skip
        scenario = scenario.replace(duration=duration)
    if "burn_in" in tu:  # default: the scenario's, so the horizon starts after the start-up
        scenario = scenario.with_burn_in(tu["burn_in"], path, "tuning.burn_in")
    scenario = scenario.check_onset(
        path, "tuning.duration" if "duration" in tu else "tuning.burn_in"
    )
    if "wind_of" in tu:  # every training intensity in the wind of that one intensity
        scenario = wind_of(scenario, tu["wind_of"], path, "tuning.wind_of")
    pinned = tu.get("wind_of")
    raw = tu.get("intensities", [scenario.intensity])
    intensities, labels = parse_intensities(raw, scenario.gust, path, "tuning.intensities")
    # the wind of each intensity (or one fixed wind), Taylor's hypothesis at it
    lane_winds(scenario, intensities, path, "tuning.intensities")

    iters = integer("tuning", "iterations")
    if iterations is not None:
        iters = as_int(iterations, "--iterations", "", minimum=1)
    n = count("tuning", "realisations")
    if realisations is not None:
        n = as_int(realisations, "--realisations", "", minimum=1, maximum=MAX_REALISATIONS,
                   why=REALISATIONS_WHY)  # fmt: skip
    if iters * n >= 2**32:  # training realisation k N + i is a uint32 index
        raise ConfigError(path, "tuning.iterations", f"iterations x realisations = {iters * n:g} "
                          "must be < 2^32: the training realisations' uint32 index would wrap "
                          "and repeat gusts")  # fmt: skip
    methods = []
    for name, value in t["methods"].items():
        if name not in ctl.CONTROLLERS:
            raise ConfigError(
                path,
                f"methods.{name}",
                "unknown controller (allowed: " + ", ".join(ctl.CONTROLLERS) + ")",
            )
        methods.append((name, as_str(value, path, f"methods.{name}", METHODS)))
    gains = scenario.gains
    if tu.get("gains"):
        gpath = Path(as_str(tu["gains"], path, "tuning.gains"))
        if not gpath.is_absolute() and not gpath.exists():
            gpath = path.parent / gpath
        if not gpath.is_file():
            raise ConfigError(path, "tuning.gains", f"no gains file {tu['gains']}")
        ctl.load_gains(gpath)  # validated now, before anything is computed
        gains = str(gpath)
    seed = as_seed(t["tuning"].get("seed", dflt["seed"].default), path, "tuning.seed")
    heldout_seed = as_seed(
        t["heldout"].get("seed", dflt["heldout_seed"].default), path, "heldout.seed"
    )
    if heldout_seed == seed:
        raise ConfigError(
            path,
            "heldout.seed",
            f"must differ from tuning.seed ({seed}): training and held-out gusts must be disjoint",
        )

    def stages(value: Any, key: str) -> tuple[float, ...]:
        if not isinstance(value, list) or not value:
            raise ConfigError(path, key, "must be a non-empty list of numbers > 0")
        eps = tuple(as_float(v, path, f"{key}[{i}]", positive=True) for i, v in enumerate(value))
        if any(b > a for a, b in zip(eps, eps[1:], strict=False)):
            raise ConfigError(path, key, f"stages must not increase, got {list(eps)}")
        if len(eps) > iters:
            raise ConfigError(path, key, f"{len(eps)} stages for {iters} iterations")
        return eps

    pairs = integer("es", "pairs", "es_pairs")
    es_n = count("es", "realisations", "es_realisations", minimum=0)
    uses_es = choice("tuning", "method", METHODS) == "es" or any(m == "es" for _, m in methods)
    if uses_es:  # equal compute: 2P gain sets x es_n gusts x ES iterations = iterations x n
        per = es_n or n // (2 * pairs)
        key = "es.realisations" if es_n else "es.pairs"
        if per < 1 or (iters * n) % (2 * pairs * per):
            raise ConfigError(path, key, f"the evolution strategy must spend the gradient's "
                              f"budget exactly: iterations x realisations = {iters * n} must be "
                              f"a multiple of 2 pairs x es.realisations = {2 * pairs * max(per, 1)}"
                              " (choose es.realisations dividing it)")  # fmt: skip
    pareto = parse_pareto(t["pareto"], path, pareto)

    sm = t["smoothing"]
    by_ctrl = get_table(sm, "controllers", path, "smoothing.")
    check_keys(by_ctrl, ctl.CONTROLLERS, path, "smoothing.controllers.")
    return TuneConfig(
        scenario=scenario,
        intensities=tuple(intensities),
        intensity_labels=tuple(labels),
        wind_of=pinned,
        iterations=iters,
        realisations=n,
        seed=seed,
        method=choice("tuning", "method", METHODS),
        methods=tuple(methods),
        gains=gains,
        max_log_ratio=num("tuning", "max_log_ratio", positive=True, high=10.0),
        checkpoint_every=integer("tuning", "checkpoint_every"),
        objective=ObjectiveSpec(
            lambda_effort=num("objective", "lambda_effort", nonnegative=True),
            position_weight=num("objective", "position_weight", nonnegative=True),
            risk=choice("objective", "risk", RISKS),
            cvar_level=num("objective", "cvar_level", positive=True, high=0.99),  # CVaR_0: the mean
            failure_penalty=num("objective", "failure_penalty", positive=True),
        ),
        learning_rate=num("optimizer", "learning_rate", positive=True, high=10.0),
        schedule=choice("optimizer", "schedule", SCHEDULES),
        final_fraction=num("optimizer", "final_fraction", positive=True, high=1.0),
        warmup=integer("optimizer", "warmup", minimum=0),
        clip=num("optimizer", "clip", positive=True),
        b1=num("optimizer", "b1", low=0.0, high=0.9999),
        b2=num("optimizer", "b2", low=0.0, high=0.99999),
        eps=stages(sm.get("eps", list(dflt["eps"].default)), "smoothing.eps"),
        eps_by_controller=tuple(
            (c, stages(v, f"smoothing.controllers.{c}")) for c, v in by_ctrl.items()
        ),
        ad_mode=choice("smoothing", "ad_mode", AD_MODES),
        es_sigma=num("es", "sigma", "es_sigma", positive=True, high=1.0),
        es_pairs=pairs,
        es_realisations=es_n,
        pareto_weights=pareto,
        pareto_compare_cvar=as_bool(
            t["pareto"].get("compare_cvar", False), path, "pareto.compare_cvar"
        ),
        heldout_seed=heldout_seed,
        heldout_realisations=count("heldout", "realisations", "heldout_realisations"),
        eval_every=integer("heldout", "eval_every"),
        source=str(path),
    )


# default effort weights [deg^2] of `--pareto K`: the laws' error^2 spans ~1e-3 (sliding modes)
# to ~10 deg^2 (PD), their (effort / limit)^2 ~ 0.03-0.5, so a front needs decades of lambda
PARETO_RANGE = (0.01, 100.0)


def pareto_weights(count: int, low: float = PARETO_RANGE[0], high: float = PARETO_RANGE[1]):
    """K effort weights lambda, geometric from low to high (one weight: their geometric mean)."""
    if count == 1:
        return (math.sqrt(low * high),)
    ratio = (high / low) ** (1.0 / (count - 1))
    return tuple(float(low * ratio**i) for i in range(count))


def parse_pareto(
    table: Mapping[str, Any], path: Path, count: int | None = None
) -> tuple[float, ...]:
    """[pareto]: `weights = [...]` (effort weights lambda [deg^2], increasing) or `count = K`
    with `low`, `high` (geometric). `count` (--pareto K) replaces both with K geometric weights
    from low to high. Empty table and no count: no Pareto study."""
    if count is not None:
        count = as_int(count, "--pareto", "", minimum=1)
    if "weights" in table and "count" in table:
        raise ConfigError(path, "pareto.weights", "give either weights or count, not both")
    if "weights" in table and count is None:
        w = table["weights"]
        if not isinstance(w, list) or not w:
            raise ConfigError(path, "pareto.weights", "must be a non-empty list of numbers > 0")
        ws = tuple(
            as_float(v, path, f"pareto.weights[{i}]", positive=True) for i, v in enumerate(w)
        )
        if any(b <= a for a, b in zip(ws, ws[1:], strict=False)):
            raise ConfigError(path, "pareto.weights", f"must increase strictly, got {list(ws)}")
        return ws
    low = as_float(table.get("low", PARETO_RANGE[0]), path, "pareto.low", positive=True)
    high = as_float(table.get("high", PARETO_RANGE[1]), path, "pareto.high", positive=True)
    if high <= low:
        raise ConfigError(path, "pareto.high", f"must exceed pareto.low ({low})")
    if count is None and "count" not in table:
        return ()
    if count is None:
        count = as_int(table["count"], path, "pareto.count", minimum=1)
    return pareto_weights(count, low, high)
