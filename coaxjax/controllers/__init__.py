"""The seven roll/pitch attitude laws of the paper (eqs. 20-53) and Levant's differentiators.

Every law is a factory `make_<name>(model: AxisModel, *, eps=0.0, **law_settings)` returning
`Controller(init, step)` (see base.py); gains are a per-law NamedTuple whose leaves are () for
one axis or (2,) for (roll, pitch) at once. `eps` = 0 gives the exact sign functions
(evaluation), eps > 0 the tanh boundary layer (tuning only).

Registry (coaxjax/laws.py: one LawSpec per law, the only place a law is declared):
  LAWS, REGISTRY: the LawSpecs in order, and by name; law_spec(name) the one of `name`
  CONTROLLERS: name -> factory; GAINS: name -> Gains class (both from LAWS)
  default_gains(name, form=None) gains from configs/gains/<name>[_<form>].toml, leaves (2,) f32
  default_form(name)             the factory's default `form` (None: the law has no forms)
  load_gains(path, controllers)  {name: Gains} from a gains TOML (either format, gains.py)
  gains_to_dict(name, gains)     table for coaxjax.results.write_toml (multi-controller format)
  make_axis_model(vehicle)       AxisModel of (14)-(17), roll and pitch stacked, shape (2,)
  make_controller(name, vehicle, *, eps=0.0, **settings)
  check_settings(name, settings, source)   ConfigError for unknown / bad law settings
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp

from coaxjax.controllers.adaptive_backstepping import (
    AdaptiveBacksteppingGains,
    AdaptiveBacksteppingState,
    gust_estimate,
    make_adaptive_backstepping,
)
from coaxjax.controllers.base import (
    AxisMeasurement,
    AxisModel,
    AxisReference,
    Controller,
    abs_pow,
    saturate,
    sign,
    signed_pow,
)
from coaxjax.controllers.differentiators import (
    Levant1State,
    Levant2State,
    levant1_init,
    levant1_step,
    levant2_init,
    levant2_paper_step,
    levant2_step,
)
from coaxjax.controllers.gains import gains_dir, gains_table, load_gains_file
from coaxjax.controllers.hosm import HOSMGains, HOSMState, make_hosm
from coaxjax.controllers.nested_saturation import (
    NestedSaturationGains,
    NestedSaturationState,
    make_nested_saturation,
    outer_level,
)
from coaxjax.controllers.pd import PDGains, PDState, make_pd
from coaxjax.controllers.pid import PIDGains, PIDState, make_pid
from coaxjax.controllers.smc import SMCGains, SMCState, make_smc, sliding_variable
from coaxjax.controllers.smc2 import SMC2Gains, SMC2State, make_smc2
from coaxjax.laws import LAWS, REGISTRY, LawSpec, Reference
from coaxjax.validation import ConfigError
from coaxjax.vehicle import VehicleParams

CONTROLLERS: dict[str, Callable[..., Controller]] = {s.name: s.factory for s in LAWS}
GAINS: dict[str, type] = {s.name: s.gains for s in LAWS}


def _check_name(name: str) -> None:
    if name not in CONTROLLERS:
        raise ConfigError(
            "controllers", name, f"unknown controller (allowed: {', '.join(CONTROLLERS)})"
        )


def law_spec(name: str) -> LawSpec:
    """The registry entry of controller `name` (ConfigError naming the allowed names)."""
    _check_name(name)
    return REGISTRY[name]


def default_form(name: str) -> str | None:
    """The factory's default `form` setting of controller `name` (None: the law has no forms)."""
    _check_name(name)
    p = inspect.signature(CONTROLLERS[name]).parameters.get("form")
    return None if p is None else p.default


def default_gains(name: str, form: str | None = None) -> NamedTuple:
    """The default gains of controller `name` for `form` (None: the factory's default form),
    leaves (2,) float32: configs/gains/<name>.toml for the default form, else
    configs/gains/<name>_<form>.toml (each form's gains follow its own design rule)."""
    _check_name(name)
    if form is None or form == default_form(name):
        path = gains_dir() / f"{name}.toml"
    else:
        check_settings(name, {"form": form}, "form")
        path = gains_dir() / f"{name}_{form}.toml"
    return load_gains_file(path, GAINS, [name])[name]


def load_gains(path: str | Path, controllers: Iterable[str] | None = None) -> dict[str, NamedTuple]:
    """{controller: Gains} from a gains TOML: [<controller>.roll]/[<controller>.pitch] tables,
    or a per-controller file <controller>.toml with [roll]/[pitch]. controllers: the names to
    return (each must be in the file); None: all in the file. Raises ConfigError."""
    return load_gains_file(path, GAINS, controllers)


def gains_to_dict(name: str, gains: NamedTuple) -> dict[str, dict[str, dict[str, float]]]:
    """{name: {roll: {...}, pitch: {...}}}: write with coaxjax.results.write_toml; several
    controllers merge with `{**gains_to_dict(a, ga), **gains_to_dict(b, gb)}`."""
    _check_name(name)
    if not isinstance(gains, GAINS[name]):
        raise TypeError(f"gains for {name!r} must be {GAINS[name].__name__}, got {type(gains)}")
    return {name: gains_table(gains)}


def make_axis_model(vehicle: VehicleParams) -> AxisModel:
    """Design-model constants of (14)-(17) for (roll, pitch), leaves of shape (2,)."""
    return AxisModel(
        inertia=jnp.stack([jnp.asarray(vehicle.Ixx), jnp.asarray(vehicle.Iyy)]),
        moment=jnp.stack([jnp.asarray(vehicle.L_bar), jnp.asarray(vehicle.M_bar)]),
        k_star=jnp.stack([jnp.asarray(vehicle.k_star), jnp.asarray(vehicle.k_star)]),
        torque_limit=jnp.stack(
            [jnp.asarray(vehicle.tau_phi_max), jnp.asarray(vehicle.tau_theta_max)]
        ),
    )


def check_settings(name: str, settings: Mapping[str, Any], source: Any = "controllers") -> None:
    """Validate law settings (e.g. a scenario's [controllers.<name>] table) for `name`:
    ConfigError naming `controllers.<name>.<key>` for an unknown key or a bad value."""
    _check_name(name)
    factory = CONTROLLERS[name]
    allowed = [p for p in inspect.signature(factory).parameters if p not in ("model", "eps")]
    for key, value in settings.items():
        where = f"controllers.{name}.{key}"
        if key not in allowed:
            msg = f"unknown setting (allowed: {', '.join(allowed) or 'none'})"
            raise ConfigError(source, where, msg)
        try:
            factory(make_axis_model(VehicleParams.default()), **{key: value})
        except (TypeError, ValueError) as err:
            raise ConfigError(source, where, str(err)) from None


def make_controller(
    name: str, vehicle: VehicleParams, *, eps: float = 0.0, **settings: Any
) -> Controller:
    """CONTROLLERS[name](make_axis_model(vehicle), eps=eps, **settings)."""
    _check_name(name)
    return CONTROLLERS[name](make_axis_model(vehicle), eps=eps, **settings)


__all__ = [
    "CONTROLLERS",
    "GAINS",
    "LAWS",
    "REGISTRY",
    "LawSpec",
    "Reference",
    "AdaptiveBacksteppingGains",
    "AdaptiveBacksteppingState",
    "AxisMeasurement",
    "AxisModel",
    "AxisReference",
    "Controller",
    "HOSMGains",
    "HOSMState",
    "Levant1State",
    "Levant2State",
    "NestedSaturationGains",
    "NestedSaturationState",
    "PDGains",
    "PDState",
    "PIDGains",
    "PIDState",
    "SMC2Gains",
    "SMC2State",
    "SMCGains",
    "SMCState",
    "abs_pow",
    "check_settings",
    "default_form",
    "default_gains",
    "gains_to_dict",
    "gust_estimate",
    "levant1_init",
    "levant1_step",
    "law_spec",
    "levant2_init",
    "levant2_paper_step",
    "levant2_step",
    "load_gains",
    "make_adaptive_backstepping",
    "make_axis_model",
    "make_controller",
    "make_hosm",
    "make_nested_saturation",
    "make_pd",
    "make_pid",
    "make_smc",
    "make_smc2",
    "outer_level",
    "saturate",
    "sign",
    "signed_pow",
    "sliding_variable",
]
