"""Continuous turbulence: Dryden (MIL-F-8785C and MIL-HDBK-1797 forms) and von Karman
(MIL-HDBK-1797 rational filters), as `GustModel(init, step)` pairs.

Intensity = sigma_w [m/s], the vertical turbulence intensity; sigma_u = r_u sigma_w and
sigma_v = r_v sigma_w with the ratios of the chosen scales (MIL-F-8785C altitude formulas, or the
Beard & McLain small-UAV ratios 1.06/0.7). The filters are built for unit sigma once, at factory
time; `init` stores sigma = intensity * ratios in the state, so intensity may be traced and
vmapped, and intensity 0 gives exactly zero turbulence.

Per step: wind_k = mean_wind + sigma * (C x_k), x_{k+1} = A_d x_k + L_q n_k, n_k ~ N(0, I) drawn
with `jax.random.normal(jax.random.fold_in(key, k))`: a small matrix-vector update plus one normal
draw. The state is whitened (stationary covariance I) and x_0 ~ N(0, I), so records are
stationary from t = 0. Noise key choice: the base key stays fixed in the state and the step
index k selects the noise (fold_in), so the noise of step k is a pure function of (key, k): one
threefry hash for fold_in plus one for the normal bits per step (the same as `split`), with no
key chain to carry, and a record can be regenerated or continued from any k.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coaxjax.gusts import _options as opt
from coaxjax.gusts import filters, mil
from coaxjax.gusts.base import GustModel
from coaxjax.gusts.noise import normal_at
from coaxjax.validation import ConfigError

DEFAULT_ALTITUDE = 10.0  # m: a hovering MAV at low altitude (32.8 ft)
DT_FRACTION = 5.0  # dt must be <= (fastest shaping-filter time constant) / DT_FRACTION
NOISE_INTENSITY = math.pi  # white-noise intensity of the MIL shaping filters

# name -> (spectrum family, form in which lengths are reported)
MODELS = {
    "dryden": ("dryden", "MIL-F-8785C"),
    "dryden_1797": ("dryden", "MIL-HDBK-1797"),
    "von_karman": ("von_karman", "MIL-HDBK-1797"),
}

OPTIONS = {
    "scales": opt.choice("mil", "uav"),
    "mean_wind": opt.vector3(),
    "axis_azimuth": opt.number(low=-360.0, high=360.0),
    "taylor_check": opt.boolean(),
    "stationary_start": opt.boolean(),
}


class TurbulenceState(NamedTuple):
    """State of one turbulence realisation.

    key: PRNG key of this realisation (fixed); step: () int32 step index k;
    x: (n,) whitened filter state (n = 5 Dryden, 8 von Karman); sigma: (3,) [m/s].
    """

    key: jax.Array
    step: jax.Array
    x: jax.Array
    sigma: jax.Array


class TurbulenceSettings(NamedTuple):
    """Resolved fixed settings of a turbulence model (what `gust_parameters` reports)."""

    name: str
    family: str
    form: str
    airspeed: float  # m/s, mean air-relative speed the filters use (Taylor), no floor
    altitude: float  # m
    scales: str  # "mil" or "uav"
    lengths: tuple[float, float, float]  # m, MIL-F-8785C convention
    ratios: tuple[float, float, float]  # sigma_i / sigma_w
    mean_wind: tuple[float, float, float]  # m/s
    axis_azimuth: float  # deg, azimuth of the longitudinal (u) axis from +x towards +y
    taylor_check: bool  # refuse V < TAYLOR_MIN_RATIO sigma_u (check_taylor)
    stationary_start: bool  # x_0 ~ N(0, I) (stationary); False: x_0 = 0 (start-up test)


def air_relative_speed(
    airspeed: float | None, mean_wind: tuple[float, float, float], source: Any = "gust"
) -> float:
    """Speed V at which the frozen field is swept past the vehicle (Taylor's hypothesis).

    airspeed given: V = airspeed (already relative to the mean air). airspeed None (hover,
    position held): V = |mean_wind|. No floor: V = 0 raises ConfigError (the time-domain forms
    do not exist without a mean flow; docs/gusts.md).
    """
    V = math.hypot(*mean_wind) if airspeed is None else airspeed
    if V <= 0.0:
        raise ConfigError(
            source,
            "airspeed",
            "mean air-relative speed is 0 m/s: turbulence and 1-cosine gusts are frozen spatial "
            "fields swept past at that speed (Taylor) and need a mean wind or airspeed (a "
            "scenario's [wind] table, --mean-wind, or airspeed); no floor is applied",
        )
    return V


def settings(
    name: str,
    airspeed: float | None = None,
    altitude: float | None = None,
    *,
    scales: str = "mil",
    mean_wind: Any = (0.0, 0.0, 0.0),
    axis_azimuth: float | None = None,
    taylor_check: bool = True,
    stationary_start: bool = True,
) -> TurbulenceSettings:
    """Validate and resolve the fixed settings (ConfigError with source 'gust').

    axis_azimuth None: the u axis points along the horizontal mean wind (x if there is none).
    """
    src = "gust"
    family, form = MODELS[name]
    if airspeed is not None:
        airspeed = opt.number(nonnegative=True)(airspeed, src, "airspeed")
    altitude = DEFAULT_ALTITUDE if altitude is None else altitude
    altitude = opt.number(positive=True)(altitude, src, "altitude")
    o = opt.validate(
        OPTIONS,
        {
            "scales": scales,
            "mean_wind": mean_wind,
            "taylor_check": taylor_check,
            "stationary_start": stationary_start,
        },
        src,
    )
    if axis_azimuth is None:
        mx, my = o["mean_wind"][0], o["mean_wind"][1]
        axis_azimuth = math.degrees(math.atan2(my, mx)) if (mx or my) else 0.0
    axis_azimuth = opt.number(low=-360.0, high=360.0)(axis_azimuth, src, "axis_azimuth")
    limit = mil.LOW_ALTITUDE_FT * mil.FT
    if name == "dryden" and o["scales"] == "mil" and altitude >= limit:
        raise ConfigError(
            src,
            "altitude",
            f"{altitude:g} m is outside the MIL-F-8785C low-altitude model (< {limit:g} m); "
            "use dryden_1797 or von_karman",
        )
    sc = mil.mil_scales(altitude, family) if o["scales"] == "mil" else mil.uav_scales()
    V = air_relative_speed(airspeed, o["mean_wind"], src)
    return TurbulenceSettings(
        name, family, form, V, altitude, o["scales"], sc.lengths, sc.ratios, o["mean_wind"],
        axis_azimuth, o["taylor_check"], o["stationary_start"],
    )  # fmt: skip


def taylor_holds(s: TurbulenceSettings, intensity: float) -> bool:
    """V >= TAYLOR_MIN_RATIO sigma_u at `intensity` (or the model is not checked): Taylor's
    frozen-turbulence hypothesis holds (docs/gusts.md, "Taylor's hypothesis")."""
    return not s.taylor_check or s.airspeed >= mil.TAYLOR_MIN_RATIO * s.ratios[0] * float(intensity)


def check_taylor(s: TurbulenceSettings, intensity: float, source: Any, key: str) -> None:
    """Refuse V < TAYLOR_MIN_RATIO sigma_u: Taylor's frozen-turbulence hypothesis fails there.

    The factor (3) and its reasons are in docs/gusts.md ("Taylor's hypothesis"); a model with
    `taylor_check = false` (kept only to reproduce the 2019 hover set-up) is not checked.
    """
    need = mil.TAYLOR_MIN_RATIO * s.ratios[0] * float(intensity)
    if not taylor_holds(s, intensity):
        raise ConfigError(
            source,
            key,
            f"mean air-relative speed {s.airspeed:.3g} m/s is below {mil.TAYLOR_MIN_RATIO:g} "
            f"sigma_u = {need:.3g} m/s ({s.name}, sigma_w = {float(intensity):.3g} m/s at "
            f"{s.altitude:.3g} m): Taylor's frozen-turbulence hypothesis does not hold "
            "(docs/gusts.md); raise the mean wind or lower the intensity",
        )


def axis_rotation(s: TurbulenceSettings) -> np.ndarray:
    """(3, 3) rotation of the (u, v, w) turbulence axes onto the inertial (x, y, z) axes.

    u is along the mean flow, v lateral, w vertical (MIL-F-8785C); azimuth about z.
    """
    a = math.radians(s.axis_azimuth)
    c, si = math.cos(a), math.sin(a)
    return np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])


def _check_dt(s: TurbulenceSettings, dt: Any, A: np.ndarray) -> float:
    dt = opt.number(positive=True)(dt, "gust", "dt")
    tau = filters.fastest_time_constant(A)
    if dt > tau / DT_FRACTION:
        raise ConfigError(
            "gust",
            "dt",
            f"{dt:g} s is too large for {s.name} at airspeed {s.airspeed:g} m/s: the fastest "
            f"shaping-filter time constant is {tau:.4g} s and dt must be <= tau/"
            f"{DT_FRACTION:g} = {tau / DT_FRACTION:.4g} s",
        )
    return dt


class _Filter(NamedTuple):
    """The discretised unit-sigma shaping filter of one model (built once, at factory time)."""

    settings: TurbulenceSettings
    Ad: jax.Array  # (n, n) state transition over one gust step
    Lq: jax.Array  # (n, n) noise input: x_{k+1} = Ad x_k + Lq n_k, n_k ~ N(0, I)
    C: jax.Array  # (3, n) output (axis rotation folded in)
    ratios: jax.Array  # (3,) sigma_i / sigma_w
    mean: jax.Array  # (3,) mean wind [m/s]
    has_mean: bool
    dtype: Any


def _filter(name: str, dt: Any, airspeed: Any, altitude: Any, *, numpy: bool = False,
            **options: Any) -> _Filter:  # fmt: skip
    """The discretised filter of these settings; numpy=True keeps its matrices as NumPy arrays
    already rounded to JAX's float (the values `jnp.asarray` would give), for stacking."""
    s = settings(name, airspeed, altitude, **options)
    system = mil.unit_system(s.family, s.lengths, s.airspeed)
    dt = _check_dt(s, dt, system.A)
    dtype = jax.dtypes.canonicalize_dtype(np.float64)
    nf = filters.noise_filter(system, dt, NOISE_INTENSITY, dtype)
    Ad, Lq, C = nf
    # u, v axes along / across the mean flow: wind = R (sigma * C x) = sigma * (R C x), since
    # sigma_u = sigma_v for every scale set (MIL-F-8785C, Beard & McLain), so R is folded into C
    assert s.ratios[0] == s.ratios[1], "axis rotation needs sigma_u = sigma_v"
    as_array = (lambda M: np.asarray(M, dtype=dtype)) if numpy else (  # noqa: E731
        lambda M: jnp.asarray(M, dtype=dtype))  # fmt: skip
    Ad, Lq, C = (as_array(M) for M in (Ad, Lq, axis_rotation(s) @ C))
    ratios = as_array(s.ratios)
    mean = as_array(s.mean_wind)
    has_mean = any(v != 0.0 for v in s.mean_wind)  # fixed setting, not per realisation
    return _Filter(s, Ad, Lq, C, ratios, mean, has_mean, dtype)


@functools.lru_cache(maxsize=8192)
def _cached_filter(name: str, dt: Any, options: tuple, precision: str) -> _Filter:
    """`_filter` of hashable settings at `precision` (JAX's default float), kept: an envelope
    search builds thousands of winds' filters once for every controller."""
    return _filter(name, dt, numpy=True, **dict(options))


def _start(f: _Filter, x0: jax.Array, intensity: Any) -> tuple[jax.Array, jax.Array]:
    """(x_0, sigma): the drawn whitened start (or 0 at rest) and sigma = intensity * ratios."""
    if not f.settings.stationary_start:  # filters at rest: the start-up test of docs/closed_loop.md
        x0 = jnp.zeros_like(x0)
    sigma = jnp.asarray(intensity, f.dtype) * f.ratios  # MIL-F-8785C sigma_u, sigma_v, sigma_w
    return x0, sigma


def _advance(f: _Filter, x: jax.Array, sigma: jax.Array, noise: jax.Array):
    """(wind, x_next) of one gust step from x (n,) or (n, N) and its white noise (same shape)."""
    wind = sigma * (f.C @ x)  # unit-sigma filter output scaled per axis
    if f.has_mean:
        wind = wind + f.mean.reshape((3,) + (1,) * (x.ndim - 1))
    return wind, f.Ad @ x + f.Lq @ noise  # exact discretisation (Van Loan), docs/gusts.md


def _build(name: str, dt: Any, airspeed: Any, altitude: Any, **options: Any) -> GustModel:
    f = _filter(name, dt, airspeed, altitude, **options)
    n, dtype = f.Ad.shape[0], f.dtype

    def init(key: jax.Array, intensity: Any) -> TurbulenceState:
        k0, kn = jax.random.split(key)
        x0 = jax.random.normal(k0, (n,), dtype)  # stationary start: whitened covariance I
        x0, sigma = _start(f, x0, intensity)
        return TurbulenceState(kn, jnp.zeros((), jnp.int32), x0, sigma)

    def step(state: TurbulenceState) -> tuple[jax.Array, TurbulenceState]:
        # one realisation (x (n,)) or N lanes (x (n, N), sigma (3, N), key and step (N,))
        # = jax.random.normal(jax.random.fold_in(key, step), (n,)), bit for bit (noise.py)
        noise = normal_at(state.key, state.step, n, dtype)
        wind, x = _advance(f, state.x, state.sigma, noise)
        return wind, TurbulenceState(state.key, state.step + 1, x, state.sigma)

    return GustModel(init, step, lane_minor=True)


# --- one model for K winds: the filters of each lane's own airspeed -----------------------


# cells up to which `tabulated` steps every cell's filter and selects (K small products per
# sample: cheaper than gathering each lane's matrices, measured 0.3x the gather's step time at
# K = 10, docs/performance.md); beyond, it gathers
SELECT_MAX_CELLS = 16


class TabulatedState(NamedTuple):
    """State of `tabulated`: a TurbulenceState (DrivenTurbulenceState when driven) plus the
    lane's cell index () int32 (with a trailing lane axis N in the lane-minor loop)."""

    turbulence: TurbulenceState
    index: jax.Array


def tabulated(name: str, dt: Any, cells: Any, *, driven: bool = False) -> GustModel:
    """Turbulence model `name` at K settings (`cells`: K option dicts for `_filter`, e.g. the
    airspeed and axis of K mean winds), the lane's chosen by an index:
    init(key, (intensity, index)) with index () int in [0, K); step -> ((3,) wind, state).
    driven: init(xi, (intensity, index)) reads its normals from xi (n_steps + 1, n) as
    `noise_driven` does (searches in the noise space at the wind of each intensity).

    Up to SELECT_MAX_CELLS cells, each step applies every cell's filter to all lanes with the
    one-wind model's own shared products (`_advance`) and keeps the lane's (jnp.where): K small
    matrix products per sample, no gather. Beyond (an envelope search's grid), each step
    gathers the lane's matrices from a (n, n, K) table (lanes last) and applies them by
    per-lane products (einsum over the lane axis), which XLA computes with the shared
    product's arithmetic. Either way a lane's winds are those of the model built at its cell's
    settings alone, bit for bit (tests/test_wind.py), from one noise draw per sample; the state
    carries only the index.
    """
    precision = str(jax.dtypes.canonicalize_dtype(np.float64))  # float32, or float64 under x64
    fs = [_cached_filter(name, dt, tuple(sorted(c.items())), precision) for c in cells]
    n, dtype = fs[0].Ad.shape[0], fs[0].dtype
    if any(f.settings.stationary_start != fs[0].settings.stationary_start for f in fs):
        raise ValueError("the K cells must share stationary_start")
    # (..., K): the cell axis last, so that a gather by lane index gives (..., N) lane-minor
    keys = ("Ad", "Lq", "C", "ratios", "mean")
    table = {k: jnp.asarray(np.stack([getattr(f, k) for f in fs], axis=-1)) for k in keys}
    if len(fs) <= SELECT_MAX_CELLS:  # each cell's own filter as the one-wind model holds it
        fs = [f._replace(**{k: jnp.asarray(getattr(f, k)) for k in keys}) for f in fs]
    has_mean = any(f.has_mean for f in fs)
    first = fs[0]

    def advance(index: jax.Array, x: jax.Array, sigma: jax.Array, noise: jax.Array):
        if len(fs) <= SELECT_MAX_CELLS:  # every cell's `_advance` (shared products), kept per lane
            wind, x_next = _advance(fs[0], x, sigma, noise)
            for k in range(1, len(fs)):
                w_k, x_k = _advance(fs[k], x, sigma, noise)
                wind = jnp.where(index == k, w_k, wind)
                x_next = jnp.where(index == k, x_k, x_next)
            return wind, x_next
        # the lane's own matrices gathered, applied by per-lane products (einsum)
        lanes = "" if x.ndim == 1 else "N"  # one realisation, or N lanes (lane-minor)
        Ad, Lq, C = (jnp.take(table[k], index, axis=-1) for k in ("Ad", "Lq", "C"))
        mv = lambda M, v: jnp.einsum(f"ij{lanes},j{lanes}->i{lanes}", M, v)  # noqa: E731
        wind = sigma * mv(C, x)  # as `_advance`, with the lane's own matrices
        if has_mean:
            wind = wind + jnp.take(table["mean"], index, axis=-1)
        return wind, mv(Ad, x) + mv(Lq, noise)

    def start(x0: jax.Array, lane: Any) -> tuple[jax.Array, jax.Array, jax.Array]:
        intensity, index = lane
        index = jnp.asarray(index, jnp.int32)
        x0, sigma = _start(first._replace(ratios=table["ratios"][..., index]), x0, intensity)
        return x0, sigma, index

    def init(key: jax.Array, lane: Any) -> TabulatedState:
        k0, kn = jax.random.split(key)
        x0, sigma, index = start(jax.random.normal(k0, (n,), dtype), lane)
        return TabulatedState(TurbulenceState(kn, jnp.zeros((), jnp.int32), x0, sigma), index)

    def step(state: TabulatedState) -> tuple[jax.Array, TabulatedState]:
        t = state.turbulence
        wind, x = advance(state.index, t.x, t.sigma, normal_at(t.key, t.step, n, dtype))
        return wind, state._replace(turbulence=TurbulenceState(t.key, t.step + 1, x, t.sigma))

    def init_driven(xi: jax.Array, lane: Any) -> TabulatedState:
        xi = jnp.asarray(xi, dtype)
        if xi.ndim != 2 or xi.shape[1] != n:
            raise ValueError(f"xi must have shape (n_steps + 1, {n}) for {name}, got {xi.shape}")
        x0, sigma, index = start(xi[0], lane)
        return TabulatedState(DrivenTurbulenceState(xi, jnp.zeros((), jnp.int32), x0, sigma), index)

    def step_driven(state: TabulatedState) -> tuple[jax.Array, TabulatedState]:
        t = state.turbulence
        wind, x = advance(state.index, t.x, t.sigma, _driven_noise(t))
        return wind, state._replace(turbulence=t._replace(step=t.step + 1, x=x))

    if driven:
        return GustModel(init_driven, step_driven, lane_minor=True)
    return GustModel(init, step, lane_minor=True)


# --- noise-driven form: the same filters fed an explicit standard-normal array -------------


class DrivenTurbulenceState(NamedTuple):
    """State of one noise-driven turbulence realisation.

    xi: (n_steps + 1, n) its standard normals (row 0: x_0's, row k + 1: step k's), or
    (n_steps + 1, n, N) for N lanes; step: () int32 step index k (or (N,)); x: (n,) whitened
    filter state; sigma: (3,) [m/s].
    """

    xi: jax.Array
    step: jax.Array
    x: jax.Array
    sigma: jax.Array


def noise_size(name: str) -> int:
    """n: the number of standard normals per gust step (and in x_0) of model `name` (the filter
    order: 5 for Dryden, 8 for von Karman)."""
    family = MODELS[name][0]
    return 5 if family == "dryden" else 8


def noise_driven(name: str, *, dt: float, airspeed: Any = None, altitude: Any = None, **options):
    """Turbulence model `name` driven by an explicit standard-normal array (searches in the
    noise space: rare events, worst cases).

    init(xi, intensity) with xi (n_steps + 1, n) float: row 0 is x_0's normals (ignored when
    stationary_start is false), row k + 1 the white noise n_k of step k, n = `noise_size(name)`;
    step(state) -> (wind (3,), state) reads row step + 1 (rows past the end are clamped, so
    give at least as many rows as steps + 1). Given the normals the key-driven model draws
    (`key_normals`), the winds are the key-driven model's bit for bit: the same filter
    matrices and the same arithmetic (`_advance`). Arguments otherwise as `dryden`.
    """
    f = _filter(name, dt, airspeed, altitude, **options)
    n = f.Ad.shape[0]

    def init(xi: jax.Array, intensity: Any) -> DrivenTurbulenceState:
        xi = jnp.asarray(xi, f.dtype)
        if xi.ndim != 2 or xi.shape[1] != n:
            raise ValueError(f"xi must have shape (n_steps + 1, {n}) for {name}, got {xi.shape}")
        x0, sigma = _start(f, xi[0], intensity)
        return DrivenTurbulenceState(xi, jnp.zeros((), jnp.int32), x0, sigma)

    def step(state: DrivenTurbulenceState) -> tuple[jax.Array, DrivenTurbulenceState]:
        wind, x = _advance(f, state.x, state.sigma, _driven_noise(state))
        return wind, DrivenTurbulenceState(state.xi, state.step + 1, x, state.sigma)

    return GustModel(init, step, lane_minor=True)


def _driven_noise(state: DrivenTurbulenceState) -> jax.Array:
    """Row step + 1 of xi: (n,) of one realisation's (S, n), or (n, N) of N lanes' (S, n, N)
    (rows past the end clamped)."""
    if state.x.ndim == 1:
        return jax.lax.dynamic_index_in_dim(state.xi, state.step + 1, 0, keepdims=False)
    idx = (state.step + 1)[None, None, :]
    return jnp.take_along_axis(state.xi, idx, axis=0, mode="clip")[0]


def key_normals(key: jax.Array, n_steps: int, n: int, dtype: Any = None) -> jax.Array:
    """(n_steps + 1, n) the standard normals the key-driven model draws from `key` over n_steps
    gust steps: row 0 = x_0 = normal(split(key)[0], (n,)), row k + 1 = normal_at(split(key)[1],
    k) (`init` and `step` above). One key; vmap for many.
    """
    dtype = jax.dtypes.canonicalize_dtype(np.float64) if dtype is None else dtype
    k0, kn = jax.random.split(key)
    x0 = jax.random.normal(k0, (n,), dtype)
    steps = jax.vmap(lambda k: normal_at(kn, k, n, dtype))(jnp.arange(n_steps, dtype=jnp.int32))
    return jnp.concatenate([x0[None], steps.reshape(n_steps, n)], axis=0)


def dryden(
    *,
    dt: float,
    airspeed: float | None = None,
    altitude: float | None = None,
    scales: str = "mil",
    mean_wind: Any = (0.0, 0.0, 0.0),
    axis_azimuth: float | None = None,
    taylor_check: bool = True,
    stationary_start: bool = True,
) -> GustModel:
    """Dryden turbulence, MIL-F-8785C low-altitude form (altitude < 304.8 m with scales='mil').

    dt: step [s] (<= fastest filter time constant / 5); airspeed: mean air-relative speed [m/s]
    (None: hover, |mean_wind|; 0 raises, no floor); altitude [m] (default 10);
    scales: 'mil' (MIL-F-8785C altitude formulas) or 'uav' (Beard & McLain L_u = L_v = 200 m,
    L_w = 50 m); mean_wind: (3,) steady wind [m/s] added to the output (not scaled by intensity);
    axis_azimuth [deg]: direction of the u axis (None: along the mean wind); taylor_check:
    whether `check_taylor` refuses V < 3 sigma_u (set false only to reproduce set-ups that
    violate it);
    stationary_start: x_0 drawn from the stationary distribution (default) or at rest (False).
    init(key, intensity = sigma_w [m/s]) -> TurbulenceState; step -> ((3,) wind [m/s], state).
    """
    return _build(
        "dryden",
        dt,
        airspeed,
        altitude,
        scales=scales,
        mean_wind=mean_wind,
        axis_azimuth=axis_azimuth,
        taylor_check=taylor_check,
        stationary_start=stationary_start,
    )


def dryden_1797(
    *,
    dt: float,
    airspeed: float | None = None,
    altitude: float | None = None,
    scales: str = "mil",
    mean_wind: Any = (0.0, 0.0, 0.0),
    axis_azimuth: float | None = None,
    taylor_check: bool = True,
    stationary_start: bool = True,
) -> GustModel:
    """Dryden turbulence, MIL-HDBK-1797 form: half lateral and vertical lengths (2 L_v = L_u,
    2 L_w = h at low altitude; the same spectra as MIL-F-8785C below 1000 ft), valid at all
    altitudes (L_u = 2 L_v = 2 L_w = 1750 ft above 2000 ft, linear in between). Arguments as
    `dryden`."""
    return _build(
        "dryden_1797",
        dt,
        airspeed,
        altitude,
        scales=scales,
        mean_wind=mean_wind,
        axis_azimuth=axis_azimuth,
        taylor_check=taylor_check,
        stationary_start=stationary_start,
    )


def von_karman(
    *,
    dt: float,
    airspeed: float | None = None,
    altitude: float | None = None,
    scales: str = "mil",
    mean_wind: Any = (0.0, 0.0, 0.0),
    axis_azimuth: float | None = None,
    taylor_check: bool = True,
    stationary_start: bool = True,
) -> GustModel:
    """von Karman turbulence through the MIL-HDBK-1797 rational shaping filters (orders 2, 3, 3;
    2500 ft lengths above 2000 ft). Arguments as `dryden`."""
    return _build(
        "von_karman",
        dt,
        airspeed,
        altitude,
        scales=scales,
        mean_wind=mean_wind,
        axis_azimuth=axis_azimuth,
        taylor_check=taylor_check,
        stationary_start=stationary_start,
    )


def parameters(
    name: str, intensity: float, airspeed: float | None, altitude: float | None, **options: Any
) -> dict[str, Any]:
    """Resolved parameters (see `coaxjax.gusts.gust_parameters`)."""
    s = settings(name, airspeed, altitude, **options)
    system = mil.unit_system(s.family, s.lengths, s.airspeed)
    P = filters.stationary_covariance(system.A, system.B, NOISE_INTENSITY)
    unit_var = np.diag(system.C @ P @ system.C.T)
    sigma = np.asarray(s.ratios) * intensity
    tau = filters.fastest_time_constant(system.A)
    return {
        "model": name,
        "form": s.form,
        "scales": s.scales,
        "intensity": float(intensity),
        "sigma": [float(v) for v in sigma],
        "sigma_model": [float(v) for v in sigma * np.sqrt(unit_var)],
        "length_scale": [float(v) for v in mil.lengths_in_form(s.lengths, s.form)],
        "time_constant": [float(L / s.airspeed) for L in s.lengths],
        "airspeed": s.airspeed,
        "altitude": s.altitude,
        "mean_wind": list(s.mean_wind),
        "axis_azimuth": s.axis_azimuth,
        # Taylor: V / sigma_u (must be >= TAYLOR_MIN_RATIO where taylor_check is on)
        "taylor_ratio": float(s.airspeed / sigma[0]) if sigma[0] > 0 else math.inf,
        "taylor_min_ratio": mil.TAYLOR_MIN_RATIO if s.taylor_check else 0.0,
        "min_time_constant": tau,
        "max_dt": tau / DT_FRACTION,
    }


def psd(
    name: str,
    freqs_hz: Any,
    intensity: float,
    airspeed: float | None,
    altitude: float | None,
    exact: bool = False,
    **options: Any,
) -> np.ndarray:
    """(3, F) one-sided PSD [(m/s)^2/Hz] per axis (see `coaxjax.gusts.analytic_psd`)."""
    s = settings(name, airspeed, altitude, **options)
    sigma = np.asarray(s.ratios) * intensity
    f = np.atleast_1d(np.asarray(freqs_hz, float))
    return np.stack(
        [
            sigma[i] ** 2 * mil.unit_psd(s.family, i, s.lengths[i], s.airspeed, f, exact=exact)
            for i in range(3)
        ]
    )
