"""Discrete "1-cosine" gust (MIL-F-8785C 3.7.3.2), random per realisation, as a `GustModel`.

Profile in the distance x = V (t - t_0) travelled into the gust (V: mean air-relative speed, as
for the turbulence models; no floor):
  V_g(x) = (V_m/2) (1 - cos(pi x / d_m))                    0 <= x <= d_m        (rise)
         = V_m                                               d_m <= x <= d_m + h  (steady)
         = (V_m/2) (1 - cos(pi (2 d_m + h - x) / d_m))       d_m + h <= x <= 2 d_m + h (mirror)
         = 0                                                 otherwise
written branch-free as (V_m/2)(1 - cos(pi min(clip(x/d_m), clip((2 d_m + h - x)/d_m)))).
Per realisation, `init` draws uniformly from the factory's ranges: onset t_0 [s], gust length
d_m [m], steady length h [m], amplitude fraction a (V_m = a * intensity) and a direction.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.gusts import _options as opt
from coaxjax.gusts.base import GustModel
from coaxjax.gusts.turbulence import DEFAULT_ALTITUDE, DT_FRACTION, air_relative_speed
from coaxjax.validation import ConfigError

DEFAULTS = {
    "onset": (1.0, 20.0),  # s
    "length": (2.0, 20.0),  # m, d_m
    "hold": (0.0, 10.0),  # m
    "amplitude": (0.5, 1.0),  # fraction of intensity V_m
    "direction": "sphere",
}

OPTIONS = {
    "onset": opt.interval(nonnegative=True),
    "length": opt.interval(positive=True),
    "hold": opt.interval(nonnegative=True),
    "amplitude": opt.interval(nonnegative=True, high=1.0),
    "direction": opt.direction_or_choice("sphere", "horizontal", "vertical"),
}


class OneMinusCosineState(NamedTuple):
    """One 1-cosine realisation. step: () int32 index k; peak: (3,) V_m times the unit direction
    [m/s]; onset: () t_0 [s]; length: () d_m [m]; hold: () h [m]."""

    step: jax.Array
    peak: jax.Array
    onset: jax.Array
    length: jax.Array
    hold: jax.Array


def one_minus_cosine_profile(x: Any, length: Any, hold: Any) -> Any:
    """Normalised 1-cosine profile in [0, 1] at distance x [m] into the gust (jnp, broadcasts)."""
    rise = jnp.clip(x / length, 0.0, 1.0)
    fall = jnp.clip((2.0 * length + hold - x) / length, 0.0, 1.0)
    return 0.5 * (1.0 - jnp.cos(jnp.pi * jnp.minimum(rise, fall)))  # MIL-F-8785C 3.7.3.2


def settings(airspeed: Any = None, altitude: Any = None, **options: Any) -> dict[str, Any]:
    """Validated options with defaults and the air-relative speed used (key 'airspeed')."""
    o = dict(DEFAULTS)
    o.update(opt.validate(OPTIONS, options, "gust"))
    if airspeed is not None:
        airspeed = opt.number(nonnegative=True)(airspeed, "gust", "airspeed")
    if altitude is not None:  # accepted for a uniform interface; unused
        opt.number(positive=True)(altitude, "gust", "altitude")
    # the gust is a frozen spatial profile swept past at the mean air-relative speed: no floor
    o["airspeed"] = air_relative_speed(airspeed, (0.0, 0.0, 0.0))
    return o


def one_minus_cosine(
    *,
    dt: float,
    airspeed: float | None = None,
    altitude: float | None = None,
    onset: Any = DEFAULTS["onset"],
    length: Any = DEFAULTS["length"],
    hold: Any = DEFAULTS["hold"],
    amplitude: Any = DEFAULTS["amplitude"],
    direction: Any = DEFAULTS["direction"],
) -> GustModel:
    """Random 1-cosine gust: intensity = V_m,max [m/s].

    dt: step [s] (<= shortest rise time d_m,min / V / 5); airspeed [m/s] converts distance to
    time (required, > 0: the mean wind at hover); altitude is accepted for a uniform interface
    and unused; onset [s], length d_m [m], hold [m], amplitude (fraction of intensity):
    [low, high] ranges drawn uniformly per realisation; direction: 'sphere' (uniform on the
    unit sphere), 'horizontal' (uniform azimuth, z = 0), 'vertical' (+z or -z) or a fixed
    [x, y, z].
    init(key, intensity) -> OneMinusCosineState; step -> ((3,) wind [m/s], state).
    """
    o = settings(
        airspeed,
        altitude,
        onset=onset,
        length=length,
        hold=hold,
        amplitude=amplitude,
        direction=direction,
    )
    V = o["airspeed"]
    dt = opt.number(positive=True)(dt, "gust", "dt")
    rise = o["length"][0] / V
    if dt > rise / DT_FRACTION:
        raise ConfigError(
            "gust",
            "dt",
            f"{dt:g} s is too large for one_minus_cosine: the shortest rise time d_m/V = "
            f"{o['length'][0]:g} m / {V:g} m/s = {rise:.4g} s and dt must be <= rise/"
            f"{DT_FRACTION:g} = {rise / DT_FRACTION:.4g} s",
        )
    dtype = jax.dtypes.canonicalize_dtype(np.float64)
    d = o["direction"]
    fixed = None if isinstance(d, str) else jnp.asarray(np.asarray(d) / np.linalg.norm(d), dtype)

    def unit_direction(key: jax.Array) -> jax.Array:
        if fixed is not None:
            return fixed
        if d == "sphere":  # normalised isotropic Gaussian: uniform on the sphere
            g = jax.random.normal(key, (3,), dtype)
            return g / jnp.linalg.norm(g)
        if d == "horizontal":
            a = jax.random.uniform(key, (), dtype, 0.0, 2.0 * math.pi)
            return jnp.stack([jnp.cos(a), jnp.sin(a), jnp.zeros((), dtype)])
        s = jnp.where(jax.random.bernoulli(key), 1.0, -1.0).astype(dtype)  # vertical
        return jnp.stack([jnp.zeros((), dtype), jnp.zeros((), dtype), s])

    def uniform(key: jax.Array, bounds: tuple[float, float]) -> jax.Array:
        return jax.random.uniform(key, (), dtype, bounds[0], bounds[1])

    def init(key: jax.Array, intensity: Any) -> OneMinusCosineState:
        k = jax.random.split(key, 5)
        vm = jnp.asarray(intensity, dtype) * uniform(k[0], o["amplitude"])
        return OneMinusCosineState(
            step=jnp.zeros((), jnp.int32),
            peak=vm * unit_direction(k[1]),
            onset=uniform(k[2], o["onset"]),
            length=uniform(k[3], o["length"]),
            hold=uniform(k[4], o["hold"]),
        )

    return GustModel(init, _make_step(V, dt, dtype))


def _make_step(V: float, dt: float, dtype: Any):
    """step(state) -> ((3,) wind [m/s], state) of both 1-cosine models: the profile at the
    continuous distance V (k dt - t_0) into the gust, so the wind is differentiable (almost
    everywhere) in onset, length, hold and peak."""

    def step(state: OneMinusCosineState) -> tuple[jax.Array, OneMinusCosineState]:
        x = V * (state.step.astype(dtype) * dt - state.onset)  # distance into the gust [m]
        wind = state.peak * one_minus_cosine_profile(x, state.length, state.hold)
        return wind, state._replace(step=state.step + 1)

    return step


class OneMinusCosineParams(NamedTuple):
    """The continuous parameters of one 1-cosine gust (one lane; leading axis N for a batch).

    amplitude: () fraction a of the intensity (V_m = a * intensity); length: () d_m [m];
    hold: () h [m]; onset: () t_0 [s]; direction: (3,) direction of the gust (normalised by
    `init`, so any non-zero vector)."""

    amplitude: Any
    length: Any
    hold: Any
    onset: Any
    direction: Any


def explicit_one_minus_cosine(
    *, dt: float, airspeed: float | None = None, altitude: float | None = None
) -> GustModel:
    """The 1-cosine gust of `one_minus_cosine` with its parameters given, not drawn.

    init(params: OneMinusCosineParams, intensity) -> OneMinusCosineState, differentiable in
    every field of params (the onset enters the continuous profile at t - t_0, not as an
    integer step); step is the random model's, so the wind equals the random model's for the
    same parameters (tests/test_worst_case.py). No bounds are applied here: the worst-case
    search maps its variables into the bounds (coaxjax.worst_case). dt, airspeed: as for
    `one_minus_cosine` (airspeed > 0 required); altitude unused.
    """
    o = settings(airspeed, altitude)
    dt = opt.number(positive=True)(dt, "gust", "dt")
    dtype = jax.dtypes.canonicalize_dtype(np.float64)

    def init(params: OneMinusCosineParams, intensity: Any) -> OneMinusCosineState:
        d = jnp.asarray(params.direction, dtype)
        vm = jnp.asarray(intensity, dtype) * jnp.asarray(params.amplitude, dtype)
        return OneMinusCosineState(
            step=jnp.zeros((), jnp.int32),
            peak=vm * (d / jnp.linalg.norm(d)),
            onset=jnp.asarray(params.onset, dtype),
            length=jnp.asarray(params.length, dtype),
            hold=jnp.asarray(params.hold, dtype),
        )

    return GustModel(init, _make_step(o["airspeed"], dt, dtype))


def parameters(intensity: float, airspeed: Any, altitude: Any, **options: Any) -> dict[str, Any]:
    """Resolved settings of the 1-cosine model (see `coaxjax.gusts.gust_parameters`)."""
    o = settings(airspeed, altitude, **options)
    nan3 = [math.nan] * 3
    return {
        "model": "one_minus_cosine",
        "intensity": float(intensity),
        "sigma": nan3,
        "length_scale": nan3,
        "airspeed": o["airspeed"],
        "altitude": DEFAULT_ALTITUDE if altitude is None else float(altitude),
        "peak_max": float(intensity),
        "onset": list(o["onset"]),
        "gust_length": list(o["length"]),
        "hold_length": list(o["hold"]),
        "amplitude_fraction": list(o["amplitude"]),
        "direction": o["direction"] if isinstance(o["direction"], str) else list(o["direction"]),
        "max_dt": o["length"][0] / o["airspeed"] / DT_FRACTION,
    }
