"""`coaxjax gust`: generate one gust record, its Welch PSD and the analytic PSD.

Writes OUT/gust.npz (t [s], u, v, w [m/s]), OUT/gust.png and OUT/summary.json. Every input is
validated before anything is written (ConfigError naming the flag).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import jax
import numpy as np
import scipy.signal

from coaxjax.gusts import (
    GUSTS,
    TURBULENCE,
    GustModel,
    analytic_psd,
    check_taylor,
    gust_parameters,
    make_gust,
    resolve_intensity,
    turbulence_report,
)
from coaxjax.gusts.presets import PRESETS
from coaxjax.validation import ConfigError, as_float, as_seed

MIN_SAMPLES = 16  # a record shorter than this has no meaningful PSD
MAX_SAMPLES = 20_000_000  # ~240 MB of float32 (t, u, v, w): beyond this, use a sweep


def gust_record(gust: GustModel, key: jax.Array, intensity: Any, n_steps: int) -> jax.Array:
    """(n_steps, 3) wind [m/s] of one realisation, w_k at t = k dt (jax.lax.scan; vmappable
    over key and intensity; n_steps static)."""
    state = gust.init(key, intensity)

    def body(s, _):
        wind, s = gust.step(s)
        return s, wind

    return jax.lax.scan(body, state, None, length=n_steps)[1]


def welch_psd(wind: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch PSD [(m/s)^2/Hz] of (3, N) records: Hann window, 50 % overlap, no
    detrending, segments of the largest power of two <= N/4 (at least 16 samples, at most N)."""
    n = wind.shape[-1]
    nperseg = min(n, max(16, 2 ** int(math.floor(math.log2(max(n / 4, 1))))))
    return scipy.signal.welch(
        wind, fs=1.0 / dt, window="hann", nperseg=nperseg, detrend=False, axis=-1
    )


def _flag_error(err: ConfigError) -> ConfigError:
    """A factory error (source 'gust', key dt/airspeed/altitude) as an error on its CLI flag."""
    flag = {"dt": "--dt", "airspeed": "--airspeed", "altitude": "--altitude"}.get(err.key)
    if flag is None:
        return ConfigError("--model", err.key, err.message)
    return ConfigError(flag, "", err.message)


def run_gust(
    model: str,
    intensity: str | float,
    airspeed: float | None,
    altitude: float | None,
    duration: float,
    dt: float,
    seed: int,
    out: str | Path,
    mean_wind: float | None = None,
) -> dict[str, Any]:
    """Generate `duration` s of gust `model` at step `dt` [s] from PRNG seed `seed`.

    intensity: number [m/s] or preset name; airspeed [m/s] (None: hover, the mean wind) and
    altitude [m] (None: 10 m); mean_wind [m/s] along +x at the flight altitude (turbulence:
    added to the output; 1-cosine: the air-relative speed when airspeed is None). Writes
    OUT/gust.npz, OUT/gust.png, OUT/summary.json and returns the summary:
    model, intensity, intensity_preset, sigma (3) [m/s], length_scale (3) [m], airspeed [m/s],
    altitude [m], dt, duration, n_samples, seed, sample_mean, sample_std (3) and parameters.
    """
    # --- validate everything first: nothing is written on bad input
    if not isinstance(model, str) or model not in GUSTS:
        raise ConfigError(
            "--model", "", f"unknown gust model {model!r} (allowed: {', '.join(GUSTS)})"
        )
    value = resolve_intensity(model, intensity, "--intensity")
    preset = intensity.strip() if isinstance(intensity, str) else None
    preset = preset if preset in PRESETS[model] else None
    duration = as_float(duration, "--duration", "", positive=True)
    dt = as_float(dt, "--dt", "", positive=True)
    seed = as_seed(seed, "--seed", "")
    options: dict[str, Any] = {}
    if mean_wind is not None:
        mean_wind = as_float(mean_wind, "--mean-wind", "", nonnegative=True)
        if model in TURBULENCE:
            options["mean_wind"] = (mean_wind, 0.0, 0.0)
        elif airspeed is None and model == "one_minus_cosine":
            airspeed = mean_wind
    try:
        gust = make_gust(model, dt=dt, airspeed=airspeed, altitude=altitude, **options)
        params = gust_parameters(model, value, airspeed, altitude, **options)
    except ConfigError as err:
        if err.key == "airspeed" and mean_wind is None:  # no mean flow: name the flag to add
            raise ConfigError("--mean-wind", "", err.message) from None
        raise _flag_error(err) from None
    taylor_flag = "--airspeed" if airspeed is not None else "--mean-wind"
    check_taylor(model, value, taylor_flag, "", airspeed, altitude, **options)
    turb = turbulence_report(
        model, value, {"airspeed": airspeed, "altitude": altitude, **options}, 0.0
    )
    steps = duration / dt  # a float: 1e12 / 1e-300 is inf, not an int with 300 digits
    if steps > MAX_SAMPLES:
        raise ConfigError(
            "--duration",
            "",
            f"{steps:.3g} steps of dt = {dt:g} s is more than the {MAX_SAMPLES} allowed",
        )
    n = int(round(steps))
    if n < MIN_SAMPLES:
        raise ConfigError(
            "--duration",
            "",
            f"{duration:g} s is only {n} steps of dt = {dt:g} s; need at least {MIN_SAMPLES} "
            f"(duration >= {MIN_SAMPLES * dt:g} s)",
        )
    from coaxjax.rundir import make_out

    out = make_out(out)

    # --- simulate
    key = jax.random.key(seed)
    wind = np.asarray(jax.jit(gust_record, static_argnums=(0, 3))(gust, key, value, n)).T
    wind = wind.astype(np.float64)
    t = np.arange(n) * dt
    freqs, psd = welch_psd(wind, dt)
    analytic = reference = None
    if model in TURBULENCE:
        fpos = np.where(freqs > 0, freqs, freqs[1] if len(freqs) > 1 else 1.0)
        analytic = analytic_psd(
            model, fpos, intensity=value, airspeed=airspeed, altitude=altitude, **options
        )
        if model == "von_karman":
            reference = analytic_psd(
                model,
                fpos,
                intensity=value,
                airspeed=airspeed,
                altitude=altitude,
                exact=True,
                **options,
            )

    # --- write (atomic files)
    from coaxjax.plots.gusts import save_gust_figure
    from coaxjax.results import write_npz, write_summary

    write_npz(out / "gust.npz", t=t, u=wind[0], v=wind[1], w=wind[2])
    label = f"{model}, intensity {value:.4g} m/s" + (f" ({preset})" if preset else "")
    save_gust_figure(
        out / "gust.png",
        t,
        wind,
        freqs,
        psd,
        analytic=analytic,
        analytic_label="analytic (MIL-HDBK-1797 filter)" if model == "von_karman" else "analytic",
        reference=reference,
        reference_label="exact von Karman",
        title=f"{label}, V = {params['airspeed']:.3g} m/s, h = {params['altitude']:.3g} m, "
        f"dt = {dt:g} s, seed {seed}",
    )
    summary = {
        "model": model,
        "intensity": value,
        "intensity_preset": preset,
        "sigma": params["sigma"],
        "length_scale": params["length_scale"],
        "airspeed": params["airspeed"],
        "altitude": params["altitude"],
        "dt": dt,
        "duration": duration,
        "n_samples": n,
        "seed": seed,
        "sample_mean": [float(x) for x in wind.mean(axis=1)],
        "sample_std": [float(x) for x in wind.std(axis=1)],
        "parameters": params,
        "turbulence": turb,
        "files": ["gust.npz", "gust.png", "summary.json"],
        "message": f"coaxjax gust: {label}: wrote {out}/gust.npz, gust.png, summary.json",
    }
    write_summary(out, summary)
    return summary
