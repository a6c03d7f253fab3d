"""Log-ratio parameterisation of the gains, with the built-in gain relations.

Part of the `coaxjax.tune` package (its docstring and docs/tuning.md describe the method).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from coaxjax.config import (
    ConfigError,
    Scenario,
)


def relations(controller: str, form: str | None = None) -> tuple:
    """The gain relations of `controller` in `form` (None: the factory's default form), in
    evaluation order, from the law registry (LawSpec.relations / form_relations):
      (field, "margin", (lower,)):   field = lower + (start_field - start_lower) exp(theta)
      (field, "ratio", (f1, ...)):   field = (f1 + ...) (start_field / (start_f1 + ...)) exp(theta)
    """
    from coaxjax import controllers as ctl

    form = ctl.default_form(controller) if form is None else form
    return ctl.law_spec(controller).form_relations_of(form)


# --------------------------------------------------------------------------------------------
# Parameterisation
# --------------------------------------------------------------------------------------------


class Parameterisation(NamedTuple):
    """Unconstrained parameters theta (dict name -> (2,) array) <-> the law's gain pytree.

    init(gains) -> theta; gains(theta) -> gains; project(theta) -> theta on the box.
    """

    init: Callable[[Any], dict[str, jnp.ndarray]]
    gains: Callable[[dict[str, jnp.ndarray]], Any]
    project: Callable[[dict[str, jnp.ndarray]], dict[str, jnp.ndarray]]
    names: tuple[str, ...]


def make_parameterisation(
    controller: str,
    start: Any,
    max_log_ratio: float | None = None,
    source: str = "gains",
    form: str | None = None,
) -> Parameterisation:
    """Log parameterisation relative to the start gains, with the law's gain relations
    (`relations`) built in.

    A free gain is start_f exp(theta_f); a "margin" gain is lower + (start - start_lower)
    exp(theta_f_margin), so it always exceeds `lower`; a "ratio" gain is (sum of its reference
    gains) times its start ratio times exp(theta_f_ratio), so it scales with them. theta = 0
    at the start gains. Start gains that are not positive or violate a margin raise ConfigError.
    form: the law's form (None: its default), which selects the relations (`relations`).
    """
    cls = type(start)
    base = {f: np.asarray(getattr(start, f), np.float64) for f in cls._fields}
    rel = {f: (kind, refs) for f, kind, refs in relations(controller, form)}
    for f, b in base.items():
        if not np.all(b > 0):
            raise ConfigError(source, f"{controller}.{f}", f"must be > 0 for tuning, got {b}")
    for f, (kind, refs) in rel.items():
        if kind == "margin" and not np.all(base[f] > base[refs[0]]):
            raise ConfigError(
                source,
                f"{controller}.{f}",
                f"must exceed {refs[0]} for tuning "
                f"({base[f]} <= {base[refs[0]]}): reaching condition",
            )
    free = [f for f in cls._fields if f not in rel]
    names = tuple(f if f not in rel else f"{f}_{rel[f][0]}" for f in cls._fields)
    key = dict(zip(cls._fields, names, strict=True))

    def reference(kind: str, refs: tuple[str, ...], vals: Mapping[str, Any]) -> Any:
        return vals[refs[0]] if kind == "margin" else sum(vals[r] for r in refs)

    def excess(kind: str, value: Any, ref: Any) -> Any:
        return value - ref if kind == "margin" else value / ref

    # start-gain constants of the relations: the margin, or the ratio to the reference sum
    const = {
        f: excess(kind, base[f], reference(kind, refs, base)) for f, (kind, refs) in rel.items()
    }

    def init(gains: Any) -> dict[str, jnp.ndarray]:
        vals = {f: jnp.asarray(getattr(gains, f)) for f in cls._fields}
        theta = {key[f]: jnp.log(vals[f] / base[f]) for f in free}
        for f, (kind, refs) in rel.items():
            theta[key[f]] = jnp.log(excess(kind, vals[f], reference(kind, refs, vals)) / const[f])
        return {k: theta[k] for k in names}

    def gains(theta: dict[str, jnp.ndarray]) -> Any:
        dtype = jnp.result_type(*theta.values())
        vals = {f: jnp.asarray(base[f], dtype) * jnp.exp(theta[key[f]]) for f in free}
        for f, (kind, refs) in rel.items():  # in relation order: the references are known
            x = jnp.asarray(const[f], dtype) * jnp.exp(theta[key[f]])
            ref = reference(kind, refs, vals)
            vals[f] = ref + x if kind == "margin" else ref * x
        return cls(**{f: vals[f] for f in cls._fields})

    def project(theta: dict[str, jnp.ndarray]) -> dict[str, jnp.ndarray]:
        if max_log_ratio is None:
            return theta
        return {k: jnp.clip(v, -max_log_ratio, max_log_ratio) for k, v in theta.items()}

    return Parameterisation(init, gains, project, names)


def uses_eps(scenario: Scenario, controller: str) -> bool:
    """Whether the law's step depends on the boundary layer eps (compares the traced steps)."""
    from coaxjax import controllers as ctl
    from coaxjax.controllers.base import AxisMeasurement, AxisReference

    gains = ctl.default_gains(controller, scenario.settings_for(controller).get("form"))
    z = jnp.zeros(2, jnp.float32)
    meas, ref = AxisMeasurement(z, z), AxisReference(z, z, z)

    def jaxpr(eps: float) -> str:
        law = ctl.make_controller(
            controller, scenario.vehicle, eps=eps, **scenario.settings_for(controller)
        )
        step = lambda g: law.step(g, law.init(g), meas, ref, scenario.control_dt)
        return str(jax.make_jaxpr(step)(gains))

    return jaxpr(0.0) != jaxpr(1.0)
