"""Discrete "1-cosine" gust (MIL-F-8785C 3.7.3.2), random per realisation, as a `GustModel`.

Profile in the distance x = V (t - t_0) travelled into the gust (V: mean air-relative speed, as
for the turbulence models; no floor):
  V_g(x) = (V_m/2) (1 - cos(pi x / d_m))                    0 <= x <= d_m        (rise)
         = V_m                                               d_m <= x <= d_m + h  (steady)
         = (V_m/2) (1 - cos(pi (2 d_m + h - x) / d_m))       d_m + h <= x <= 2 d_m + h (mirror)
         = 0                                                 otherwise
written branch-free as (V_m/2)(1 - cos(pi min(clip(x/d_m), clip((2 d_m + h - x)/d_m)))).
Per realisation, `init` draws uniformly from the factory's ranges: onset t_0 [s], gust length
d_m [m], steady length h [m], amplitude fraction a and a unit direction n; the amplitude is
V_m = a * intensity * peak_factor(d_m, n), the `scaling` of the amplitude with the length and
the direction (docs/gusts.md, "1-cosine amplitude scaling"):
  dryden_increment (default): peak_factor^2 = sum_i n_i^2 (sigma_i/sigma_w)^2 (1 - rho_i(d_m)),
      n_i the direction's components on the MIL-F-8785C (u, v, w) axes (u along the mean wind),
      rho_u(r) = exp(-r/L_u), rho_v,w(r) = (1 - r/(2 L)) exp(-r/L): the Dryden correlations of
      MIL-F-8785C 3.7.2's spectra at the gust's altitude, so V_m is intensity / (sqrt(2) sigma_w)
      times the RMS velocity increment of the Dryden field along n over the rise length d_m
      (the same in probability for every length and direction; -> a * intensity for a long
      vertical gust);
  cs25: peak_factor = (d_m / 350 ft)^(1/6) sqrt(sum_i n_i^2 (sigma_i/sigma_w)^2): the design gust
      U_ds = U_ref (H / 350 ft)^(1/6) of CS-25.341(a)(5) / 14 CFR 25.341(a) with H = d_m and
      U_ref = intensity (vertical), sigma_u/sigma_w times it horizontally;
  box: peak_factor = 1 (amplitude independent of length and direction).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.gusts import _options as opt
from coaxjax.gusts import mil
from coaxjax.gusts.base import GustModel
from coaxjax.gusts.turbulence import DEFAULT_ALTITUDE, DT_FRACTION, air_relative_speed
from coaxjax.validation import ConfigError

DEFAULTS = {
    "onset": (1.0, 20.0),  # s
    "length": (2.0, 20.0),  # m, d_m
    "hold": (0.0, 10.0),  # m
    "amplitude": (0.5, 1.0),  # fraction of intensity V_m
    "direction": "sphere",
    "scaling": "dryden_increment",
}
SCALINGS = ("dryden_increment", "cs25", "box")
CS25_REFERENCE_LENGTH = 350.0 * mil.FT  # m: H of the reference gust, CS-25.341(a)(5)

OPTIONS = {
    "onset": opt.interval(nonnegative=True),
    "length": opt.interval(positive=True),
    "hold": opt.interval(nonnegative=True),
    "amplitude": opt.interval(nonnegative=True, high=1.0),
    "direction": opt.direction_or_choice("sphere", "horizontal", "vertical"),
    "scaling": opt.choice(*SCALINGS),
    "axis_azimuth": opt.number(low=-360.0, high=360.0),
}


class PeakShape(NamedTuple):
    """How the 1-cosine amplitude bound scales with the gust length and direction (fixed
    settings). scaling: one of SCALINGS; lengths: (L_u, L_v, L_w) [m] (MIL-F-8785C convention)
    and ratios: (sigma_u/sigma_w, sigma_v/sigma_w, 1) at the gust's altitude (`mil.mil_scales`,
    Dryden); axis_azimuth [deg]: azimuth of the u axis (the mean wind) from +x towards +y."""

    scaling: str
    lengths: tuple[float, float, float]
    ratios: tuple[float, float, float]
    axis_azimuth: float


def peak_shape(altitude: float | None, scaling: str, axis_azimuth: float) -> PeakShape:
    """The PeakShape at `altitude` [m] (None: the turbulence models' default altitude)."""
    sc = mil.mil_scales(DEFAULT_ALTITUDE if altitude is None else altitude, "dryden")
    return PeakShape(scaling, sc.lengths, sc.ratios, float(axis_azimuth))


def peak_factor(shape: PeakShape, length: Any, unit: Any) -> Any:
    """V_m,max / intensity of a gust of rise length `length` d_m [m] (...,) along the unit
    vector `unit` (..., 3) (jnp; differentiable in both; formulas in the module docstring)."""
    if shape.scaling == "box":
        return jnp.ones_like(length)
    a = math.radians(shape.axis_azimuth)
    c, s = math.cos(a), math.sin(a)
    n_u = c * unit[..., 0] + s * unit[..., 1]  # components on the (u, v, w) axes
    n_v = -s * unit[..., 0] + c * unit[..., 1]
    n_w = unit[..., 2]
    r_u, r_v, _ = shape.ratios
    if shape.scaling == "cs25":  # CS-25.341(a)(5): U_ds = U_ref (H / 350 ft)^(1/6)
        size = (length / CS25_REFERENCE_LENGTH) ** (1.0 / 6.0)
        return size * jnp.sqrt((r_u * n_u) ** 2 + (r_v * n_v) ** 2 + n_w**2)
    L_u, L_v, L_w = shape.lengths
    # Dryden correlations of MIL-F-8785C 3.7.2's spectra: longitudinal exp(-r/L),
    # transverse (1 - r/(2L)) exp(-r/L); 1 - rho(d) = half the increment variance / sigma^2
    one_u = 1.0 - jnp.exp(-length / L_u)
    one_v = 1.0 - (1.0 - 0.5 * length / L_v) * jnp.exp(-length / L_v)
    one_w = 1.0 - (1.0 - 0.5 * length / L_w) * jnp.exp(-length / L_w)
    return jnp.sqrt((r_u * n_u) ** 2 * one_u + (r_v * n_v) ** 2 * one_v + n_w**2 * one_w)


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
    """Validated options with defaults, the air-relative speed used (key 'airspeed') and the
    amplitude bound's PeakShape at the altitude (key 'shape')."""
    o = dict(DEFAULTS)
    o.update(opt.validate(OPTIONS, options, "gust"))
    if airspeed is not None:
        airspeed = opt.number(nonnegative=True)(airspeed, "gust", "airspeed")
    if altitude is not None:  # the MIL-F-8785C scales of the amplitude bound
        altitude = opt.number(positive=True)(altitude, "gust", "altitude")
    # the gust is a frozen spatial profile swept past at the mean air-relative speed: no floor
    o["airspeed"] = air_relative_speed(airspeed, (0.0, 0.0, 0.0))
    o["shape"] = peak_shape(altitude, o["scaling"], o.get("axis_azimuth", 0.0))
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
    scaling: str = DEFAULTS["scaling"],
    axis_azimuth: float = 0.0,
) -> GustModel:
    """Random 1-cosine gust: intensity = the reference amplitude [m/s] (V_m = a * intensity *
    peak_factor(d_m, n); `box`: V_m,max).

    dt: step [s] (<= shortest rise time d_m,min / V / 5); airspeed [m/s] converts distance to
    time (required, > 0: the mean wind at hover); altitude [m]: the MIL-F-8785C scales of the
    amplitude bound (default 10 m); onset [s], length d_m [m], hold [m], amplitude (fraction
    a): [low, high] ranges drawn uniformly per realisation; direction: 'sphere' (uniform on the
    unit sphere), 'horizontal' (uniform azimuth, z = 0), 'vertical' (+z or -z) or a fixed
    [x, y, z]; scaling: 'dryden_increment' | 'cs25' | 'box' (module docstring); axis_azimuth
    [deg]: the u axis (a scenario sets it to its [wind] direction).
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
        scaling=scaling,
        axis_azimuth=axis_azimuth,
    )
    V = o["airspeed"]
    shape = o["shape"]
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
        n = unit_direction(k[1])
        d_m = uniform(k[3], o["length"])
        vm = jnp.asarray(intensity, dtype) * uniform(k[0], o["amplitude"])
        return OneMinusCosineState(
            step=jnp.zeros((), jnp.int32),
            peak=vm * peak_factor(shape, d_m, n) * n,
            onset=uniform(k[2], o["onset"]),
            length=d_m,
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

    amplitude: () fraction a (V_m = a * intensity * peak_factor); length: () d_m [m];
    hold: () h [m]; onset: () t_0 [s]; direction: (3,) direction of the gust (normalised by
    `init`, so any non-zero vector)."""

    amplitude: Any
    length: Any
    hold: Any
    onset: Any
    direction: Any


def explicit_one_minus_cosine(
    *,
    dt: float,
    airspeed: float | None = None,
    altitude: float | None = None,
    scaling: str = DEFAULTS["scaling"],
    axis_azimuth: float = 0.0,
) -> GustModel:
    """The 1-cosine gust of `one_minus_cosine` with its parameters given, not drawn.

    init(params: OneMinusCosineParams, intensity) -> OneMinusCosineState, differentiable in
    every field of params (the onset enters the continuous profile at t - t_0, not as an
    integer step); step is the random model's, so the wind equals the random model's for the
    same parameters (tests/test_worst_case.py). No bounds are applied here: the worst-case
    search maps its variables into the bounds (coaxjax.worst_case). dt, airspeed, altitude,
    scaling, axis_azimuth: as for `one_minus_cosine` (airspeed > 0 required).
    """
    o = settings(airspeed, altitude, scaling=scaling, axis_azimuth=axis_azimuth)
    shape = o["shape"]
    dt = opt.number(positive=True)(dt, "gust", "dt")
    dtype = jax.dtypes.canonicalize_dtype(np.float64)

    def init(params: OneMinusCosineParams, intensity: Any) -> OneMinusCosineState:
        d = jnp.asarray(params.direction, dtype)
        n = d / jnp.linalg.norm(d)
        d_m = jnp.asarray(params.length, dtype)
        vm = jnp.asarray(intensity, dtype) * jnp.asarray(params.amplitude, dtype)
        return OneMinusCosineState(
            step=jnp.zeros((), jnp.int32),
            peak=vm * peak_factor(shape, d_m, n) * n,
            onset=jnp.asarray(params.onset, dtype),
            length=d_m,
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
        "reference_amplitude": float(intensity),  # V_m = a * it * peak_factor(d_m, n)
        "amplitude_scaling": o["scaling"],
        "axis_azimuth": o["shape"].axis_azimuth,
        "onset": list(o["onset"]),
        "gust_length": list(o["length"]),
        "hold_length": list(o["hold"]),
        "amplitude_fraction": list(o["amplitude"]),
        "direction": o["direction"] if isinstance(o["direction"], str) else list(o["direction"]),
        "max_dt": o["length"][0] / o["airspeed"] / DT_FRACTION,
    }
