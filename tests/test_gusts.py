"""Gust models against references nobody here wrote: MIL-F-8785C / MIL-HDBK-1797 spectra and
constants, Beard & McLain's table, scipy's discretisation and Lyapunov solvers, Welch's and
Bartlett's sampling theory for the tolerances.

Statistical tolerances are 4-5 standard deviations of the estimator (derived in each test from
the analytic spectrum and the record length), so a correct implementation fails with
probability < 1e-3 over all comparisons for any seed, while errors of a few percent (a wrong
noise intensity, a length scale off by 2, Euler instead of exact discretisation) fail.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

from coaxjax.config import ConfigError
from coaxjax.gusts import (
    GUSTS,
    analytic_psd,
    gust_from_dict,
    gust_parameters,
    load_gust,
    make_gust,
    mil,
    resolve_intensity,
)
from coaxjax.gusts import filters as F
from coaxjax.gusts.discrete import one_minus_cosine_profile, peak_factor, peak_shape
from coaxjax.gusts.noise import normal_at
from coaxjax.gusts.record import gust_record

CONFIGS = Path(__file__).resolve().parent.parent / "configs" / "gusts"
KT = 1852.0 / 3600.0  # m/s per knot (definition of the nautical mile)
FT = 0.3048  # m per ft (international foot)

# --------------------------------------------------------------------------- long records
# Records for the PSD, variance and independence tests: 128 keys x 2^14 steps at dt = 0.05 s
# (fs = 20 Hz, Nyquist 10 Hz > the 0.05-5 Hz band). The exact discretisation makes the sampled
# sequence the sampled continuous process for any dt, so its PSD is the analytic PSD folded at
# fs (aliasing); the reference below folds it, which an Euler or ZOH-of-noise discretisation
# would not match (the fold adds ~20 % at 5 Hz here).
REC_DT = 0.05
REC_KEYS = 128
REC_STEPS = 2**14  # 819.2 s per key, 1.05e5 s per case
NPERSEG = 2**12  # 204.8 s Welch segments: df = 4.9 mHz
BAND_EDGES = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)  # Hz
INTENSITY = 1.3  # sigma_w [m/s]; any value: the filters are linear in it
# "hover" cases: the filter mathematics at a low air-relative speed (long time constants), given
# explicitly (there is no floor any more); not a physical set-up (the Taylor check is elsewhere)
LOW_SPEED = {"airspeed": 2.0}
CASES = {
    "dryden_hover": ("dryden", LOW_SPEED),
    "von_karman_hover": ("von_karman", LOW_SPEED),
    "dryden_1797_cruise": ("dryden_1797", {"airspeed": 15.0, "altitude": 50.0}),
}


# Compiles dominate the run time: gusts and their jitted batch recorders are cached so that
# tests sharing a model and length share one compilation.
def _frozen(v):
    return tuple(v) if isinstance(v, list) else v


@cache
def _gust_cached(name, dt, items):
    opts = dict(items)
    if name not in ("none", "constant", "sinusoid", "step") and not {"airspeed", "mean_wind"} & set(
        opts
    ):
        opts.update(LOW_SPEED)  # the filter / profile mathematics, given an explicit speed
    return make_gust(name, dt=dt, **opts)


def _gust(name, dt, **options):
    return _gust_cached(name, dt, tuple(sorted((k, _frozen(v)) for k, v in options.items())))


@cache
def _recorder(gust, n):
    return jax.jit(jax.vmap(lambda k, i: gust_record(gust, k, i, n), in_axes=(0, None)))


def _batch(gust, keys, intensity, n):
    """(B, n, 3) float64 records of `gust` for keys (B,) at one intensity."""
    return np.asarray(_recorder(gust, n)(keys, intensity), dtype=np.float64)


@cache
def records(case: str) -> np.ndarray:
    name, opts = CASES[case]
    gust = _gust(name, REC_DT, **opts)
    keys = jax.random.split(jax.random.key(20240611), REC_KEYS)
    return _batch(gust, keys, INTENSITY, REC_STEPS)


def folded_psd(case: str, f: np.ndarray, folds: int = 200) -> np.ndarray:
    """(3, F) one-sided PSD of the sampled process: sum_k S(|f - k fs|), |k| <= folds."""
    name, opts = CASES[case]
    fs = 1.0 / REC_DT
    k = np.arange(-folds, folds + 1)
    ff = np.abs(f[None, :] - k[:, None] * fs).ravel()
    s = analytic_psd(name, ff, intensity=INTENSITY, **opts)
    return s.reshape(3, len(k), len(f)).sum(axis=1)


def _log_grid(fmax: float, n: int = 20001) -> np.ndarray:
    return np.concatenate([[0.0], np.logspace(-7, math.log10(fmax), n)])


@pytest.mark.parametrize("case", list(CASES))
def test_welch_psd_matches_analytic(case):
    """Welch PSD, averaged over 128 keys, within a chi-square tolerance of the analytic PSD in
    log bands over 0.05-5 Hz."""
    name, opts = CASES[case]
    x = records(case).transpose(0, 2, 1)  # (B, 3, n)
    f, p = scipy.signal.welch(
        x, fs=1 / REC_DT, window="hann", nperseg=NPERSEG, noverlap=NPERSEG // 2, detrend=False
    )
    p = p.mean(axis=0)
    segments = REC_KEYS * ((REC_STEPS - NPERSEG) // (NPERSEG // 2) + 1)
    ref = folded_psd(case, np.where(f > 0, f, 1.0))
    # Window bias of the Hann estimate: E[P] - S ~ S''(f) mu2 / 2 with mu2 = 1/(3 T^2) the
    # second moment of the Hann spectral window (T the segment length), from the continuous
    # spectrum's second derivative (central differences).
    seg_T = NPERSEG * REC_DT
    h = 1e-3
    s0, sp, sm = (
        analytic_psd(name, f * c, intensity=INTENSITY, **opts) for c in (1.0, 1 + h, 1 - h)
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        curv = (sp - 2 * s0 + sm) / (h * f) ** 2
        bias = np.abs(0.5 * curv / (3 * seg_T**2) / s0)
    for lo, hi in zip(BAND_EDGES[:-1], BAND_EDGES[1:], strict=True):
        band = (f >= lo) & (f < hi)
        n = int(band.sum())
        # Welch (1967): Var[P]/S^2 = (1 + 2 c^2)/K for K Hann segments at 50 % overlap
        # (c = 0.167); adjacent Hann bins correlate with |rho_1|^2 = 4/9, |rho_2|^2 = 1/36.
        bins = (n + 2 * (n - 1) * 4 / 9 + 2 * max(n - 2, 0) / 36) / n**2
        sd = math.sqrt((1 + 2 * 0.167**2) / segments * bins)
        for axis in range(3):
            ratio = float(np.mean(p[axis, band] / ref[axis, band]))
            tol = 4 * sd + float(bias[axis, band].max())
            assert abs(ratio - 1) <= tol, (case, axis, lo, hi, ratio, tol)
            assert tol < 0.1  # the test resolves 10 % errors in every band


@pytest.mark.parametrize("case", list(CASES))
def test_sample_variance(case):
    """Mean square over all keys and time equals the model variance within 4 sd of the
    estimator, Var[mean x^2] = (1/T) int_0^{fs/2} S_folded(f)^2 df (Gaussian process)."""
    name, opts = CASES[case]
    x = records(case)
    grid = _log_grid(0.5 / REC_DT)
    s = folded_psd(case, grid, folds=50)
    T = REC_KEYS * REC_STEPS * REC_DT
    params = gust_parameters(name, INTENSITY, **opts)
    if name.startswith("dryden"):
        var = np.asarray(params["sigma"]) ** 2  # MIL-F-8785C: the Dryden filters realise sigma
    else:
        var = scipy.integrate.trapezoid(s, grid)  # folded: int_0^{fs/2} = int_0^inf
        np.testing.assert_allclose(var, np.asarray(params["sigma_model"]) ** 2, rtol=2e-3)
    sd = np.sqrt(scipy.integrate.trapezoid(s**2, grid) / T)
    got = np.mean(x**2, axis=(0, 1))
    assert np.all(np.abs(got - var) <= 4 * sd), (got, var, sd)
    assert np.all(4 * sd / var < 0.11)


@pytest.mark.parametrize("case", ["dryden_hover", "von_karman_hover"])
def test_records_independent_across_keys_and_axes(case):
    """Zero-lag correlations between records of different keys, and between axes of one
    record, have the spread of independent processes: Var[r] = (1/T) int R_x R_y / (s_x s_y)^2,
    the mean of r^2 over disjoint pairs is that variance within 4 sd (sd of a mean of
    chi-square(1)/n), and no single |r| exceeds 5 sd."""
    x = records(case)  # (B, n, 3)
    grid = _log_grid(0.5 / REC_DT)
    s = folded_psd(case, grid, folds=50)
    var = scipy.integrate.trapezoid(s, grid)
    T = REC_STEPS * REC_DT

    def r_sd(i, j):  # (1/T) int R_i R_j dtau = (1/(2T)) int_0 S_i S_j df
        return math.sqrt(scipy.integrate.trapezoid(s[i] * s[j], grid) / (2 * T) / (var[i] * var[j]))

    pairs = x.shape[0] // 2
    for axis in range(3):
        r = np.mean(x[0::2, :, axis] * x[1::2, :, axis], axis=1) / var[axis]
        sd = r_sd(axis, axis)
        assert abs(np.mean(r**2) / sd**2 - 1) < 4 * math.sqrt(2 / pairs), (axis, r, sd)
        assert np.max(np.abs(r)) < 5 * sd
    for i, j in [(0, 1), (0, 2), (1, 2)]:
        r = np.mean(x[:, :, i] * x[:, :, j], axis=1) / math.sqrt(var[i] * var[j])
        sd = r_sd(i, j)
        assert abs(np.mean(r**2) / sd**2 - 1) < 4 * math.sqrt(2 / x.shape[0]), (i, j)
        assert np.max(np.abs(r)) < 5 * sd


def test_same_key_same_record_bitwise_and_linear_in_intensity():
    gust = _gust("von_karman", 0.01)
    keys = jax.random.split(jax.random.key(7), 4)
    a = _batch(gust, keys, 1.0, 3000)
    assert np.array_equal(a, _batch(gust, keys, 1.0, 3000))
    # a record depends on its key only, not on its lane or its neighbours
    assert np.array_equal(a[::-1], _batch(gust, keys[::-1], 1.0, 3000))
    assert not np.array_equal(a[0], a[1])
    # Linear filters: intensity only scales sigma; same key -> scaled copy (float32 rounding
    # of the extra product: rtol 1e-6).
    np.testing.assert_allclose(_batch(gust, keys, 2.5, 3000), 2.5 * a, rtol=1e-6, atol=1e-7)


def test_vmap_over_keys_and_intensities():
    gust = _gust("dryden", 0.01)
    keys = jax.random.split(jax.random.key(3), 3)
    intens = jnp.array([0.0, 1.0, 2.0])
    states, (winds, _) = jax.jit(
        jax.vmap(lambda k, i: (gust.init(k, i), gust.step(gust.init(k, i))))
    )(keys, intens)
    ratio = gust_parameters("dryden", 1.0, **LOW_SPEED)["sigma"]
    np.testing.assert_allclose(np.asarray(states.sigma), np.outer(intens, ratio), rtol=1e-6)
    assert winds.shape == (3, 3) and np.all(np.asarray(winds[0]) == 0.0)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_unrolled_noise_is_jax_random_bit_for_bit(n):
    """gusts/noise.normal_at (the unrolled threefry) against jax.random itself: the same bits
    for one key and for a lane-minor batch, so no gust realisation depends on the choice."""
    keys = jax.random.split(jax.random.key(123), 256)
    for k in (0, 7, 2**31 - 1):
        ref = jax.vmap(lambda kk, k=k: jax.random.normal(jax.random.fold_in(kk, k), (n,)))(keys)
        lanes = jax.jit(lambda ks, k=k: normal_at(ks, jnp.int32(k), n, jnp.float32))(keys)
        assert lanes.shape == (n, 256)
        assert np.array_equal(np.asarray(lanes).view(np.uint32), np.asarray(ref).T.view(np.uint32))
        one = normal_at(keys[9], jnp.int32(k), n, jnp.float32)
        assert np.array_equal(np.asarray(one).view(np.uint32), np.asarray(ref[9]).view(np.uint32))
    # other key implementations fall back to jax.random (the same definition)
    rbg = jax.random.split(jax.random.key(5, impl="rbg"), 4)
    want = jax.vmap(lambda kk: jax.random.normal(jax.random.fold_in(kk, 3), (n,)))(rbg)
    np.testing.assert_array_equal(normal_at(rbg, jnp.int32(3), n, jnp.float32), np.asarray(want).T)


def test_lane_minor_step_equals_the_mapped_step():
    gust = _gust("dryden", 0.01)
    keys = jax.random.split(jax.random.key(11), 64)
    states = jax.vmap(gust.init, in_axes=(0, None), out_axes=-1)(keys, 1.5)
    assert gust.lane_minor
    lanes = jax.jit(gust.step)(states)
    mapped = jax.jit(jax.vmap(gust.step, in_axes=-1, out_axes=-1))(states)
    as_data = lambda t: jax.tree.map(  # noqa: E731
        lambda a: jax.random.key_data(a) if jnp.issubdtype(a.dtype, jax.dtypes.prng_key) else a, t
    )
    for a, b in zip(jax.tree.leaves(as_data(lanes)), jax.tree.leaves(as_data(mapped)), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype.kind == "f":  # the same noise; products may round differently: 1e-6
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
        else:
            np.testing.assert_array_equal(a, b)


def test_stationary_from_first_step_at_1khz():
    """At the closed-loop rate (dt = 1 ms, float32) the cross-key variance equals sigma^2 at
    the first and the last step: the record starts stationary and the float32 rounding of the
    pole exp(-dt/T) does not bias it. 2048 independent keys: sd of a sample variance
    sqrt(2/2048) = 3.1 %, 4 sd = 12.5 %."""
    gust = _gust("dryden", 1e-3)
    keys = jax.random.split(jax.random.key(11), 2048)
    x = _batch(gust, keys, 1.0, 256)
    var = np.asarray(gust_parameters("dryden", 1.0, **LOW_SPEED)["sigma"]) ** 2
    for k in (0, -1):
        got = np.mean(x[:, k, :] ** 2, axis=0)
        assert np.all(np.abs(got / var - 1) < 4 * math.sqrt(2 / 2048)), (k, got, var)


@pytest.mark.parametrize("name", list(GUSTS))
def test_intensity_zero_gives_zero_gust(name):
    keys = jax.random.split(jax.random.key(0), 2)
    assert np.all(_batch(_gust(name, 0.01), keys, 0.0, 3000) == 0.0)


# --------------------------------------------------------------------------- filters
def _dryden_v():
    return mil.unit_system("dryden", (60.0, 60.0, 10.0), 2.0)


def _von_karman_w():
    return F.tf_to_ss(*mil.unit_filter("von_karman", 2, 10.0, 2.0))


def test_state_space_realisation_matches_scipy():
    for axis in range(3):
        for family in ("dryden", "von_karman"):
            num, den = mil.unit_filter(family, axis, 30.0, 4.0)
            for ours, ref in zip(F.tf_to_ss(num, den), scipy.signal.tf2ss(num, den), strict=True):
                np.testing.assert_allclose(ours, ref, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("make", [_dryden_v, _von_karman_w])
def test_zoh_matches_scipy(make):
    """discretize_zoh equals scipy.signal.cont2discrete; the scanned response to a held
    deterministic input equals scipy.signal.lsim(interp=False) (float64: 1e-9 of the peak;
    an Euler or Tustin discretisation differs by ~dt/T = 1e-2 or (dt/T)^2 = 1e-4)."""
    ss = make()
    dt = 0.05
    Ad, Bd = F.discretize_zoh(ss.A, ss.B, dt)
    Ad_s, Bd_s, *_ = scipy.signal.cont2discrete((ss.A, ss.B, ss.C, ss.D), dt, method="zoh")
    np.testing.assert_allclose(Ad, Ad_s, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, Bd_s, rtol=1e-12, atol=1e-14)
    t = np.arange(2000) * dt
    m = ss.B.shape[1]
    u = np.stack(
        [np.sin(2 * np.pi * 0.05 * (i + 1) * t) + np.sign(np.sin(0.3 * t + i)) for i in range(m)],
        axis=1,
    )
    _, y_ref, _ = scipy.signal.lsim(
        (ss.A, ss.B, ss.C, ss.D), u if m > 1 else u[:, 0], t, interp=False
    )
    with jax.enable_x64(True):
        y = np.asarray(F.zoh_response(Ad, Bd, ss.C, ss.D, jnp.asarray(u)))
    y_ref = y_ref.reshape(y.shape)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-9 * np.abs(y_ref).max())


@pytest.mark.parametrize("make", [_dryden_v, _von_karman_w])
def test_noise_discretisation_exact(make):
    """Q_d (Van Loan) equals the integral q int_0^dt e^{As} B B^T e^{A^T s} ds (quad_vec) and
    P - A_d P A_d^T (stationarity with scipy's continuous Lyapunov solution)."""
    ss = make()
    dt, q = 0.2, math.pi
    Ad, Qd = F.discretize_noise(ss.A, ss.B, dt, q)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(ss.A * dt), rtol=1e-12, atol=1e-14)

    def integrand(s):
        E = scipy.linalg.expm(ss.A * s)
        return q * E @ ss.B @ ss.B.T @ E.T

    Q_quad, _ = scipy.integrate.quad_vec(integrand, 0.0, dt, epsabs=1e-14, epsrel=1e-11)
    np.testing.assert_allclose(Qd, Q_quad, rtol=1e-8, atol=1e-12 * np.abs(Q_quad).max())
    P = scipy.linalg.solve_continuous_lyapunov(ss.A, -q * ss.B @ ss.B.T)
    np.testing.assert_allclose(Qd, P - Ad @ P @ Ad.T, atol=1e-10 * np.abs(P).max())


@pytest.mark.parametrize("dt", [1e-3, 0.05])
def test_whitened_filter_is_stationary_in_float32(dt):
    """With A_d rounded to float32, A_d A_d^T + L_q L_q^T = I (float64 algebra), so the
    float32 recursion keeps unit state covariance; the output variance of the unit-sigma
    Dryden filters is 1 (MIL-F-8785C normalisation with noise intensity pi)."""
    nf = F.noise_filter(mil.unit_system("dryden", (67.0, 67.0, 10.0), 2.0), dt, math.pi, np.float32)
    assert np.array_equal(nf.Ad, nf.Ad.astype(np.float32).astype(np.float64))
    n = nf.Ad.shape[0]
    # up to the clipped negative eigenvalues of I - A_r A_r^T: rounding A_d to float32 moves
    # its smallest eigenvalue, ~(dt/T)^3, to about -1e-11; atol 1e-10
    np.testing.assert_allclose(nf.Ad @ nf.Ad.T + nf.Lq @ nf.Lq.T, np.eye(n), atol=1e-10)
    np.testing.assert_allclose(np.diag(nf.C @ nf.C.T), np.ones(3), rtol=1e-10)


# --------------------------------------------------------------------------- spectra, scales
@pytest.mark.parametrize("name", ["dryden", "von_karman"])
def test_spectra_integrate_to_sigma_squared(name):
    """MIL-F-8785C normalisation: int_0^inf S(f) df = sigma^2 for the Dryden and the exact von
    Karman forms (quad; rtol 3e-5: MIL-F-8785C rounds the von Karman constant
    a = sqrt(pi) Gamma(5/6) / Gamma(1/3) = 1.33904 to 1.339, which leaves 1.1e-5)."""
    for axis in range(3):
        var, _ = scipy.integrate.quad(
            lambda f, i=axis: mil.unit_psd(name, i, 30.0, 3.0, np.array([f]), exact=True)[0],
            0,
            np.inf,
            limit=400,
        )
        assert var == pytest.approx(1.0, rel=3e-5 if name == "von_karman" else 1e-8)


def test_dryden_filter_realises_dryden_formula():
    """2 pi |H(j 2 pi f)|^2 of the Table I filters equals the PSD formula (rtol 1e-12)."""
    f = np.logspace(-4, 2, 300)
    for axis in range(3):
        h2 = F.tf_gain2(*mil.unit_filter("dryden", axis, 40.0, 5.0), 2 * np.pi * f)
        np.testing.assert_allclose(
            2 * np.pi * h2, mil.unit_psd("dryden", axis, 40.0, 5.0, f), rtol=1e-12
        )


def test_von_karman_rational_filter_accuracy():
    """The MIL-HDBK-1797 rational filters follow the exact von Karman PSD within 5 % for
    L Omega in [0.1, 10] (a misprinted coefficient moves it by more), and roll off as f^-2
    instead of f^-5/3 (u) / f^-5/3 (v, w) far above it (docs/gusts.md)."""
    L, V = 50.0, 5.0
    f = np.logspace(-1, 1, 200) * V / (2 * np.pi * L)
    hi = np.array([2.0, 4.0]) * 100 * V / (2 * np.pi * L)
    for axis in range(3):
        model = mil.unit_psd("von_karman", axis, L, V, f)
        exact = mil.unit_psd("von_karman", axis, L, V, f, exact=True)
        assert np.max(np.abs(model / exact - 1)) < 0.05
        s_m = mil.unit_psd("von_karman", axis, L, V, hi)
        s_e = mil.unit_psd("von_karman", axis, L, V, hi, exact=True)
        assert math.log(s_m[1] / s_m[0]) / math.log(2) == pytest.approx(-2.0, abs=0.02)
        assert math.log(s_e[1] / s_e[0]) / math.log(2) == pytest.approx(-5 / 3, abs=0.02)


def test_mil_scales_published_values():
    """MIL-F-8785C: at 1000 ft the low-altitude formulas give L_u = L_v = L_w = 1000 ft and
    sigma_u = sigma_w; MIL-HDBK-1797 reports 2 L_v = L_u, 2 L_w = h; above 2000 ft L_u = 1750 ft
    (Dryden) and 2500 ft (von Karman); the 10 ft floor."""
    p = gust_parameters("dryden", 1.0, altitude=999.999 * FT, **LOW_SPEED)
    np.testing.assert_allclose(p["length_scale"], [1000 * FT] * 3, rtol=1e-5)
    np.testing.assert_allclose(p["sigma"], [1.0] * 3, rtol=1e-5)
    p = gust_parameters("dryden_1797", 1.0, altitude=999.999 * FT, **LOW_SPEED)
    np.testing.assert_allclose(p["length_scale"], np.array([1000, 500, 500]) * FT, rtol=1e-5)
    p = gust_parameters("dryden_1797", 1.0, altitude=3000 * FT, **LOW_SPEED)
    np.testing.assert_allclose(p["length_scale"], np.array([1750, 875, 875]) * FT, rtol=1e-12)
    p = gust_parameters("von_karman", 1.0, altitude=2000 * FT, **LOW_SPEED)
    np.testing.assert_allclose(p["length_scale"], np.array([2500, 1250, 1250]) * FT, rtol=1e-12)
    low = gust_parameters("dryden", 1.0, altitude=1.0, **LOW_SPEED)
    floor = gust_parameters("dryden", 1.0, altitude=10 * FT, **LOW_SPEED)
    assert low["length_scale"] == pytest.approx(floor["length_scale"], rel=1e-12)
    assert floor["length_scale"][2] == pytest.approx(10 * FT, rel=1e-12)  # L_w = h


def test_uav_scales_are_beard_mclain_table():
    for preset, sig in [("uav_light", (1.06, 1.06, 0.7)), ("uav_moderate", (2.12, 2.12, 1.4))]:
        p = gust_parameters(
            "dryden", resolve_intensity("dryden", preset), scales="uav", **LOW_SPEED
        )
        np.testing.assert_allclose(p["sigma"], sig, rtol=1e-12)
        np.testing.assert_allclose(p["length_scale"], (200.0, 200.0, 50.0), rtol=1e-12)


def test_dryden_forms_agree_below_1000_ft():
    """MIL-F-8785C and MIL-HDBK-1797 Dryden are the same spectra at low altitude, written with
    different lengths; same key -> same record up to float32 rounding of the filters."""
    f = np.logspace(-3, 1, 50)
    a = analytic_psd("dryden", f, intensity=1.0, airspeed=8.0, altitude=30.0)
    b = analytic_psd("dryden_1797", f, intensity=1.0, airspeed=8.0, altitude=30.0)
    np.testing.assert_allclose(a, b, rtol=1e-12)
    keys = jax.random.split(jax.random.key(5), 2)
    ra = _batch(_gust("dryden", 0.01), keys, 1.0, 3000)
    rb = _batch(_gust("dryden_1797", 0.01), keys, 1.0, 3000)
    np.testing.assert_allclose(ra, rb, rtol=1e-4, atol=1e-5)


def test_no_airspeed_floor_and_mean_wind():
    """V = airspeed, else |mean_wind|; never floored: V = 0 is refused for every swept model."""
    for name in ("dryden", "von_karman", "one_minus_cosine"):
        with pytest.raises(ConfigError, match="0 m/s"):
            gust_parameters(name, 1.0)
    assert gust_parameters("dryden", 1.0, airspeed=0.5)["airspeed"] == 0.5
    assert gust_parameters("dryden", 1.0, airspeed=7.0)["airspeed"] == 7.0
    assert gust_parameters("dryden", 1.0, mean_wind=[3.0, 4.0, 0.0])["airspeed"] == 5.0
    gust = make_gust("dryden", dt=0.01, mean_wind=[3.0, 4.0, 0.0])
    w = _batch(gust, jax.random.split(jax.random.key(0), 1), 0.0, 10)
    np.testing.assert_array_equal(w[0], np.tile([3.0, 4.0, 0.0], (10, 1)))


def test_dt_rule():
    """dt <= (fastest shaping-filter time constant)/5: for Dryden min(L)/V = L_w/V."""
    p = gust_parameters("dryden", 1.0, airspeed=10.0, altitude=10.0)
    assert p["min_time_constant"] == pytest.approx(10.0 / 10.0, rel=1e-9)
    make_gust("dryden", dt=p["max_dt"], airspeed=10.0)
    with pytest.raises(ConfigError, match="dt must be <="):
        make_gust("dryden", dt=1.01 * p["max_dt"], airspeed=10.0)
    with pytest.raises(ConfigError, match="dt"):
        make_gust("one_minus_cosine", dt=1.0, airspeed=2.0)
    with pytest.raises(ConfigError, match="dt"):
        make_gust("sinusoid", dt=0.5, frequency=1.0)


# --------------------------------------------------------------------------- discrete, det.
def test_one_minus_cosine_profile_matches_formula():
    """The MIL-F-8785C 1-cosine shape, rebuilt in float64 NumPy from the drawn parameters:
    float32 time k dt (rel. 6e-8) and cos give |error| < 2e-5 V_m; the drawn amplitude is a
    fraction in [0.5, 1] of intensity * peak_factor(d_m, n) (the default scaling)."""
    V, dt, n = 4.0, 0.01, 6000
    gust = _gust("one_minus_cosine", dt, airspeed=V, direction="sphere")
    keys = jax.random.split(jax.random.key(9), 16)
    states = jax.jit(jax.vmap(gust.init, in_axes=(0, None)))(keys, 3.0)
    w = _batch(gust, keys, 3.0, n)
    shape = peak_shape(None, "dryden_increment", 0.0)  # the factory's default altitude
    t = np.arange(n) * dt
    for i in range(len(keys)):
        peak, t0, d, h = (
            np.asarray(getattr(states, k)[i], np.float64)
            for k in ("peak", "onset", "length", "hold")
        )
        x = V * (t - t0)
        prof = np.select(
            [x < 0, x <= d, x <= d + h, x <= 2 * d + h],
            [
                0.0,
                0.5 * (1 - np.cos(np.pi * x / d)),
                1.0,
                0.5 * (1 - np.cos(np.pi * (2 * d + h - x) / d)),
            ],
            0.0,
        )
        vm = np.linalg.norm(peak)
        np.testing.assert_allclose(w[i], prof[:, None] * peak[None, :], rtol=0, atol=2e-5 * vm)
        assert 1.0 <= t0 <= 20.0 and 2.0 <= d <= 20.0 and 0.0 <= h <= 10.0
        bound = 3.0 * float(peak_factor(shape, jnp.asarray(d), jnp.asarray(peak / vm)))
        assert 0.5 * bound * (1 - 1e-6) <= vm <= bound * (1 + 1e-6)
    assert len({float(v) for v in np.asarray(states.onset)}) == len(keys)  # random per key


def test_one_minus_cosine_directions():
    for direction, check in [
        ("horizontal", lambda p: abs(p[2]) == 0.0),
        ("vertical", lambda p: p[0] == 0.0 and p[1] == 0.0),
        ([0.0, 2.0, 0.0], lambda p: p[0] == 0.0 and p[2] == 0.0 and p[1] > 0),
    ]:
        gust = _gust(
            "one_minus_cosine", 0.01, direction=direction, amplitude=[1.0, 1.0], scaling="box"
        )
        peaks = np.asarray(
            jax.vmap(gust.init, (0, None))(jax.random.split(jax.random.key(1), 8), 2.0).peak
        )
        np.testing.assert_allclose(np.linalg.norm(peaks, axis=1), 2.0, rtol=1e-6)
        assert all(check(p) for p in peaks)
    # profile reaches exactly 1 on the steady part, 0 before and after
    prof = np.asarray(one_minus_cosine_profile(jnp.array([-1.0, 5.0, 7.0, 12.0, 40.0]), 5.0, 3.0))
    np.testing.assert_allclose(
        prof, [0.0, 1.0, 1.0, 0.5 * (1 - np.cos(np.pi * 1 / 5)), 0.0], atol=1e-7
    )


@pytest.mark.parametrize("length", [2.0, 20.0])
def test_one_minus_cosine_scalings_match_their_formulas(length):
    """The amplitude bound at two lengths, along the u, v and w axes of a wind blowing towards
    30 deg, at 1 m (the 10 ft floor of the low-altitude model), against formulas written out
    here: MIL-F-8785C 3.7.2.3's scales (h = 10 ft: L_w = h, L_u = L_v = h / (0.177 + 0.000823
    h)^1.2, sigma_u / sigma_w = (0.177 + 0.000823 h)^-0.4); cs25 = (d / 350 ft)^(1/6) times the
    sigma ratio (CS-25.341(a)(5)); dryden_increment^2 = ratio^2 (1 - rho(d)) with 1 - rho(d)
    = int_0^inf Phi(Omega) (1 - cos(Omega d)) dOmega for the unit-sigma Dryden spectra of
    MIL-F-8785C 3.7.2.1 (scipy.integrate.quad with its cosine weight): the correlations the
    code writes in closed form are checked against the spectra they come from (quad's
    tolerance 1e-10; float32 arithmetic: rel. 1e-5)."""
    h = 10.0
    k = 0.177 + 0.000823 * h
    L_u, L_w, ratio = h / k**1.2 * 0.3048, h * 0.3048, k**-0.4
    a = math.radians(30.0)
    axes = {"u": (math.cos(a), math.sin(a), 0.0), "v": (-math.sin(a), math.cos(a), 0.0),
            "w": (0.0, 0.0, 1.0)}  # fmt: skip

    def one_minus_rho(L, transverse):
        def phi(om):  # MIL-F-8785C 3.7.2.1, unit sigma, one-sided in Omega [rad/m]
            if transverse:
                return (L / math.pi) * (1 + 3 * (L * om) ** 2) / (1 + (L * om) ** 2) ** 2
            return (2 * L / math.pi) / (1 + (L * om) ** 2)

        opts = {"epsabs": 1e-12, "epsrel": 1e-10, "limit": 400}
        total = scipy.integrate.quad(phi, 0.0, np.inf, **opts)[0]
        cos = scipy.integrate.quad(phi, 0.0, np.inf, weight="cos", wvar=length, **opts)[0]
        return total - cos

    cs25 = (length / (350 * 0.3048)) ** (1 / 6)
    expected = {
        "cs25": {"u": cs25 * ratio, "v": cs25 * ratio, "w": cs25},
        "dryden_increment": {
            "u": ratio * math.sqrt(one_minus_rho(L_u, False)),
            "v": ratio * math.sqrt(one_minus_rho(L_u, True)),
            "w": math.sqrt(one_minus_rho(L_w, True)),
        },
        "box": {"u": 1.0, "v": 1.0, "w": 1.0},
    }
    for scaling, values in expected.items():
        shape = peak_shape(1.0, scaling, 30.0)
        for axis, want in values.items():
            got = float(peak_factor(shape, jnp.asarray(length), jnp.asarray(axes[axis])))
            assert got == pytest.approx(want, rel=1e-5), (scaling, axis)
    # a long vertical gust reaches the reference amplitude (the intensity) in both rules that
    # have one there: dryden_increment as d >> L_w, cs25 at d = 350 ft
    shape = peak_shape(1.0, "dryden_increment", 0.0)
    w = jnp.asarray([0.0, 0.0, 1.0])
    assert float(peak_factor(shape, jnp.asarray(60.0), w)) == pytest.approx(1.0, abs=1e-6)
    shape = peak_shape(1.0, "cs25", 0.0)
    assert float(peak_factor(shape, jnp.asarray(350 * 0.3048), w)) == pytest.approx(1.0)


def test_deterministic_models_match_formulas():
    dt, n, A = 0.01, 1000, 1.7
    key = jax.random.split(jax.random.key(0), 1)
    k = np.arange(n)
    d = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    w = _batch(_gust("sinusoid", dt, frequency=0.8, phase=0.3, onset=2.0), key, A, n)[0]
    prof = np.where(k >= 200, np.sin(2 * np.pi * 0.8 * (k - 200) * dt + 0.3), 0.0)
    # float32 phase 2 pi f k dt <= 50 rad: rounding <= 50 * 6e-8 rad -> 2e-5 A
    np.testing.assert_allclose(w, A * prof[:, None] * d, atol=2e-5 * A)
    w = _batch(_gust("step", dt), key, A, 3000)[0]  # default onset 1 s
    np.testing.assert_array_equal(w[:100], 0.0)
    np.testing.assert_allclose(w[100:], np.tile(A * d, (len(w) - 100, 1)), rtol=1e-7)
    w = _batch(_gust("constant", dt, direction=[0, 0, -2]), key, A, 3000)[0]
    np.testing.assert_allclose(w, np.tile([0.0, 0.0, -A], (3000, 1)), rtol=1e-7)  # float32 A
    assert np.all(_batch(_gust("none", dt), key, A, 3000) == 0.0)


# --------------------------------------------------------------------------- presets, config
def test_presets():
    light = 0.1 * 15 * KT  # MIL-F-8785C sigma_w = 0.1 W20, W20 = 15 kt
    assert resolve_intensity("dryden", "light") == pytest.approx(light, rel=1e-12)
    assert resolve_intensity("von_karman", "moderate") == pytest.approx(0.1 * 30 * KT, rel=1e-12)
    assert resolve_intensity("dryden_1797", "severe") == pytest.approx(0.1 * 45 * KT, rel=1e-12)
    assert resolve_intensity("dryden", "uav_moderate") == 1.4
    assert resolve_intensity("one_minus_cosine", "light") == pytest.approx(3 * light, rel=1e-12)
    assert resolve_intensity("step", "calm") == 0.0
    assert resolve_intensity("dryden", " 1.25 ") == 1.25
    assert resolve_intensity("dryden", 2) == 2.0
    assert resolve_intensity("none", "severe") == 0.0


@pytest.mark.parametrize(
    "name, value, fragment",
    [
        ("dryden", "extreme", "unknown intensity preset"),
        ("dryden", "-1", "must be >= 0"),
        ("dryden", -0.1, "must be >= 0"),
        ("dryden", "nan", "must be finite"),
        ("dryden", True, "must be a number"),
        ("dryden", [1.0], "must be a number"),
        ("hurricane", 1.0, "unknown gust model"),
    ],
)
def test_bad_intensity(name, value, fragment):
    with pytest.raises(ConfigError) as info:
        resolve_intensity(name, value)
    msg = str(info.value)
    assert fragment in msg and "\n" not in msg and msg.startswith("--intensity")


def test_shipped_configs_load_and_run():
    files = sorted(CONFIGS.glob("*.toml"))
    assert {p.stem.split("_")[0] for p in files} >= {"dryden", "von", "one", "sinusoid", "step"}
    for path in files:
        name, intensity, options = load_gust(path)
        gust = make_gust(name, dt=1e-3, **options)
        # trace only (no compile): the model builds and its step has the contract's shapes
        wind, state = jax.eval_shape(
            lambda k, g=gust, i=intensity: g.step(g.init(k, i)), jax.random.key(0)
        )
        assert wind.shape == (3,) and jnp.issubdtype(wind.dtype, jnp.floating), path


@pytest.mark.parametrize(
    "table, key, fragment",
    [
        ({"intensity": 1.0}, "gust.model", "missing"),
        ({"model": "gale"}, "gust.model", "unknown gust model"),
        ({"model": "dryden", "intensty": 1.0}, "gust.intensty", "unknown key"),
        ({"model": "dryden", "frequency": 1.0}, "gust.frequency", "unknown key"),
        ({"model": "dryden", "intensity": "huge"}, "gust.intensity", "unknown intensity preset"),
        ({"model": "dryden", "intensity": -2.0}, "gust.intensity", "must be >= 0"),
        ({"model": "dryden", "scales": "big"}, "gust.scales", "unknown value"),
        ({"model": "dryden", "altitude": 500.0}, "gust.altitude", "low-altitude"),
        ({"model": "dryden", "altitude": 0.0}, "gust.altitude", "must be > 0"),
        ({"model": "dryden", "mean_wind": [1.0, 2.0]}, "gust.mean_wind", "3 numbers"),
        ({"model": "one_minus_cosine", "length": [5.0, 2.0]}, "gust.length", "low must be <="),
        ({"model": "one_minus_cosine", "amplitude": [0.5, 2.0]}, "gust.amplitude", "<= 1.0"),
        ({"model": "one_minus_cosine", "direction": "up"}, "gust.direction", "unknown value"),
        ({"model": "one_minus_cosine", "scaling": "far25"}, "gust.scaling", "unknown value"),
        ({"model": "one_minus_cosine", "axis_azimuth": 400.0}, "gust.axis_azimuth", "<= 360"),
        ({"model": "constant", "direction": [0, 0, 0]}, "gust.direction", "zero vector"),
        ({"model": "sinusoid", "frequency": 0.0}, "gust.frequency", "must be > 0"),
        ({"model": "step", "onset": "soon"}, "gust.onset", "must be a number"),
    ],
)
def test_bad_gust_tables(table, key, fragment):
    with pytest.raises(ConfigError) as info:
        gust_from_dict(table, "x.toml", "gust.")
    err = info.value
    assert err.source == "x.toml" and err.key == key and fragment in str(err)
    assert "\n" not in str(err)


def test_make_gust_rejects_unknown_names_and_options():
    with pytest.raises(ConfigError, match="allowed: none, constant"):
        make_gust("gale", dt=0.01)
    with pytest.raises(ConfigError, match="unknown option"):
        make_gust("dryden", dt=0.01, frequency=2.0)
    with pytest.raises(ConfigError, match="analytic_psd"):
        analytic_psd("step", [1.0], intensity=1.0)


@pytest.mark.parametrize("own", [False, True])
def test_a_scenario_altitude_error_names_the_key_that_set_it(own):
    """The turbulence takes its altitude from [path] unless [gust] sets one: the message names
    whichever the file wrote."""
    from coaxjax.config import scenario_from_dict
    from coaxjax.resources import resolve_path
    from coaxjax.validation import load_toml

    data = load_toml(resolve_path("paper", "scenarios"))
    data["path"]["altitude"] = 500.0  # above the MIL-F-8785C low-altitude model
    if own:
        data["gust"]["altitude"] = 400.0
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data, "x.toml")
    assert info.value.key == ("gust.altitude" if own else "path.altitude"), str(info.value)
    assert "low-altitude" in str(info.value)
