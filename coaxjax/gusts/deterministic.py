"""Deterministic gusts: none, constant mean wind, sinusoid, step (for reproducing figures).

All are `GustModel(init, step)` with intensity = amplitude [m/s] of the wind vector along a unit
direction d (normalised at factory time); the key is accepted and unused. Time is the step index
k times dt; onsets are rounded up to a whole step at factory time, k_0 = ceil(onset/dt), so the
switch-on sample does not depend on float rounding of k dt.
  none:      w = 0
  constant:  w = A d
  sinusoid:  w = A d sin(2 pi f (k - k_0) dt + phase) for k >= k_0, else 0
  step:      w = A d for k >= k_0, else 0
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.gusts import _options as opt
from coaxjax.gusts.base import GustModel
from coaxjax.validation import ConfigError

SAMPLES_PER_PERIOD = 10  # sinusoid: dt must be <= 1 / (10 f)

OPTIONS = {
    "none": {},
    "constant": {"direction": opt.vector3(nonzero=True)},
    "sinusoid": {
        "frequency": opt.number(positive=True),
        "phase": opt.number(),
        "onset": opt.number(nonnegative=True),
        "direction": opt.vector3(nonzero=True),
    },
    "step": {"onset": opt.number(nonnegative=True), "direction": opt.vector3(nonzero=True)},
}
DEFAULTS = {
    "constant": {"direction": (1.0, 0.0, 0.0)},
    "sinusoid": {"frequency": 0.5, "phase": 0.0, "onset": 0.0, "direction": (1.0, 1.0, 0.0)},
    "step": {"onset": 1.0, "direction": (1.0, 1.0, 0.0)},
}


class DeterministicState(NamedTuple):
    """step: () int32 index k; amplitude: () A [m/s]."""

    step: jax.Array
    amplitude: jax.Array


def settings(name: str, **options: Any) -> dict[str, Any]:
    """Validated options with defaults."""
    o = dict(DEFAULTS.get(name, {}))
    o.update(opt.validate(OPTIONS[name], options, "gust"))
    return o


def _common(dt: Any, airspeed: Any, altitude: Any) -> float:
    # airspeed and altitude are accepted for a uniform interface, validated, and unused
    if airspeed is not None:
        opt.number(nonnegative=True)(airspeed, "gust", "airspeed")
    if altitude is not None:
        opt.number(positive=True)(altitude, "gust", "altitude")
    return opt.number(positive=True)(dt, "gust", "dt")


def _model(profile: Any, direction: Any) -> GustModel:
    """GustModel with wind = amplitude * direction * profile(k); profile: int32 k -> ()."""
    dtype = jax.dtypes.canonicalize_dtype(np.float64)
    d = np.asarray(direction, float)
    unit = jnp.asarray(d / np.linalg.norm(d), dtype)

    def init(key: jax.Array, intensity: Any) -> DeterministicState:
        del key
        return DeterministicState(jnp.zeros((), jnp.int32), jnp.asarray(intensity, dtype))

    def step(state: DeterministicState) -> tuple[jax.Array, DeterministicState]:
        wind = state.amplitude * profile(state.step) * unit
        return wind, state._replace(step=state.step + 1)

    return GustModel(init, step)


def _onset_step(onset: float, dt: float) -> int:
    return max(0, math.ceil(onset / dt - 1e-9))  # tolerance: onset an exact multiple of dt


def none(*, dt: float, airspeed: float | None = None, altitude: float | None = None) -> GustModel:
    """No gust: wind = 0 whatever the intensity."""
    _common(dt, airspeed, altitude)
    return _model(lambda k: jnp.zeros(()), (1.0, 0.0, 0.0))


def constant(
    *,
    dt: float,
    airspeed: float | None = None,
    altitude: float | None = None,
    direction: Any = DEFAULTS["constant"]["direction"],
) -> GustModel:
    """Constant mean wind: wind = intensity * unit(direction) [m/s]."""
    _common(dt, airspeed, altitude)
    o = settings("constant", direction=direction)
    return _model(lambda k: jnp.ones(()), o["direction"])


def sinusoid(
    *,
    dt: float,
    airspeed: float | None = None,
    altitude: float | None = None,
    frequency: float = DEFAULTS["sinusoid"]["frequency"],
    phase: float = DEFAULTS["sinusoid"]["phase"],
    onset: float = DEFAULTS["sinusoid"]["onset"],
    direction: Any = DEFAULTS["sinusoid"]["direction"],
) -> GustModel:
    """Sinusoidal gust: intensity * unit(direction) * sin(2 pi frequency t + phase) from onset.

    frequency [Hz] (dt must be <= 1/(10 frequency)), phase [rad], onset [s]."""
    dt = _common(dt, airspeed, altitude)
    o = settings("sinusoid", frequency=frequency, phase=phase, onset=onset, direction=direction)
    f = o["frequency"]
    if dt > 1.0 / (SAMPLES_PER_PERIOD * f):
        raise ConfigError(
            "gust",
            "dt",
            f"{dt:g} s is too large for a {f:g} Hz sinusoid: dt must be <= 1/({SAMPLES_PER_PERIOD}"
            f" f) = {1.0 / (SAMPLES_PER_PERIOD * f):.4g} s",
        )
    k0 = _onset_step(o["onset"], dt)
    w = 2.0 * math.pi * f * dt  # rad per step
    ph = o["phase"]

    def profile(k: jax.Array) -> jax.Array:
        return jnp.where(k >= k0, jnp.sin(w * (k - k0).astype(float) + ph), 0.0)

    return _model(profile, o["direction"])


def step(
    *,
    dt: float,
    airspeed: float | None = None,
    altitude: float | None = None,
    onset: float = DEFAULTS["step"]["onset"],
    direction: Any = DEFAULTS["step"]["direction"],
) -> GustModel:
    """Step gust: wind = intensity * unit(direction) for t >= onset [s], else 0."""
    dt = _common(dt, airspeed, altitude)
    o = settings("step", onset=onset, direction=direction)
    k0 = _onset_step(o["onset"], dt)
    return _model(lambda k: jnp.where(k >= k0, 1.0, 0.0), o["direction"])


def parameters(name: str, intensity: float, **options: Any) -> dict[str, Any]:
    """Resolved settings (see `coaxjax.gusts.gust_parameters`)."""
    o = settings(name, **options)
    zero_or_nan = 0.0 if name in ("none", "constant") else math.nan  # no fluctuation if 0
    out = {
        "model": name,
        "intensity": 0.0 if name == "none" else float(intensity),
        "sigma": [zero_or_nan] * 3,
        "length_scale": [math.nan] * 3,
    }
    out.update({k: list(v) if isinstance(v, tuple) else v for k, v in o.items()})
    return out
