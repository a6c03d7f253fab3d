"""MIL-F-8785C / MIL-HDBK-1797 turbulence scales, shaping filters and spectra (NumPy, factory time).

Conventions (docs/gusts.md):
- Lengths are stored in the MIL-F-8785C convention (L_u, L_v, L_w) in metres, in which
  Phi_v(Omega) = sigma_v^2 (L_v/pi) (1 + 3 (L_v Omega)^2) / (1 + (L_v Omega)^2)^2. MIL-HDBK-1797
  writes the same spectra with half lateral/vertical lengths (2 L_v = L_u, 2 L_w = h at low
  altitude); `lengths_in_form` converts for reporting.
- Shaping filters have unit sigma; they are driven by white noise of intensity pi (E[n n] =
  pi delta), i.e. one-sided input PSD 1 per rad/s, so |H(j w)|^2 is the one-sided temporal PSD
  Phi(w) [(m/s)^2 / (rad/s)] with int_0^inf Phi(w) dw = sigma^2.
- Temporal spectra follow from the spatial ones with Taylor's frozen-turbulence hypothesis:
  w = V Omega, Phi(w) = Phi(Omega) / V (MIL-F-8785C 3.7.2).
- PSDs returned here are one-sided in (m/s)^2/Hz: S(f) = 2 pi Phi(w = 2 pi f).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from coaxjax.gusts import filters

FT = 0.3048  # m per international foot (exact)
KNOT = 1852.0 / 3600.0  # m/s per knot (exact)
H_FLOOR_FT = 10.0  # MIL-HDBK-1797 low-altitude model is defined for h >= 10 ft
LOW_ALTITUDE_FT = 1000.0  # MIL-F-8785C 3.7.2.3: low-altitude formulas for h < 1000 ft
HIGH_ALTITUDE_FT = 2000.0  # MIL-HDBK-1797: medium/high altitude from 2000 ft
# MIL-F-8785C 3.7.2.1 / MIL-HDBK-1797: medium/high-altitude scale length [ft]
HIGH_ALTITUDE_LENGTH_FT = {"dryden": 1750.0, "von_karman": 2500.0}
# MIL-F-8785C 3.7.2.3: wind speed at 20 ft, sigma_w = 0.1 W20 [kt]
W20_KNOTS = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
# Beard & McLain, Small Unmanned Aircraft (2012), Table 4.1, low altitude (50 m)
UAV_LENGTHS_M = (200.0, 200.0, 50.0)
UAV_SIGMAS = {"uav_light": (1.06, 1.06, 0.7), "uav_moderate": (2.12, 2.12, 1.4)}
UAV_RATIO = 1.06 / 0.7  # sigma_u / sigma_w = sigma_v / sigma_w (same for both presets)

# MIL-F-8785C 3.7.2.3 (wind shear): W(h) = W20 ln(h/z0) / ln(20/z0), h and z0 in ft, with
# z0 = 0.15 ft for Category C (terminal) flight phases and 2.0 ft for all others
W20_REFERENCE_FT = 20.0
Z0_FT = {"C": 0.15, "other": 2.0}
# Taylor's frozen-turbulence hypothesis needs the mean air-relative speed V large against the
# turbulence: V >= TAYLOR_MIN_RATIO sigma_u (docs/gusts.md, "Taylor's hypothesis": with V = 3
# sigma_u the advection speed V + u' reverses with probability Phi(-3) = 0.13 %, and Lumley's
# (1965) correction to the converted spectrum, of order (sigma_u/V)^2, is at most 11 %)
TAYLOR_MIN_RATIO = 3.0

VON_KARMAN_A = 1.339  # von Karman spectrum constant (MIL-F-8785C 3.7.2.1)


class TurbulenceScales(NamedTuple):
    """Length scales (L_u, L_v, L_w) [m] (MIL-F-8785C convention) and sigma ratios.

    ratios: (sigma_u/sigma_w, sigma_v/sigma_w, 1).
    """

    lengths: tuple[float, float, float]
    ratios: tuple[float, float, float]


def altitude_ft(altitude_m: float) -> float:
    """Altitude in ft with the 10 ft floor of the low-altitude model."""
    return max(altitude_m / FT, H_FLOOR_FT)


def mean_wind_profile(w20: float, altitude_m: float, flight_phase: str = "other") -> float:
    """Mean wind speed [m/s] at `altitude_m` from the speed at 20 ft, W20 [m/s].

    MIL-F-8785C 3.7.2.3 logarithmic profile W(h) = W20 ln(h/z0) / ln(20/z0), h in ft after the
    10 ft floor of the low-altitude model (`altitude_ft`), z0 from `Z0_FT[flight_phase]`.
    """
    z0 = Z0_FT[flight_phase]
    return w20 * math.log(altitude_ft(altitude_m) / z0) / math.log(W20_REFERENCE_FT / z0)


def _low_altitude(h_ft: float) -> tuple[np.ndarray, np.ndarray]:
    # MIL-F-8785C 3.7.2.3 (h in ft): L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2,
    # sigma_u / sigma_w = sigma_v / sigma_w = 1 / (0.177 + 0.000823 h)^0.4
    d = 0.177 + 0.000823 * h_ft
    L = h_ft / d**1.2
    ratio = 1.0 / d**0.4
    return np.array([L, L, h_ft]) * FT, np.array([ratio, ratio, 1.0])


def mil_scales(altitude_m: float, family: str) -> TurbulenceScales:
    """MIL-HDBK-1797 scales at any altitude (family 'dryden' or 'von_karman').

    h < 1000 ft: MIL-F-8785C low-altitude formulas (identical in MIL-HDBK-1797).
    h >= 2000 ft: L_u = L_v = L_w = 1750 ft (Dryden) / 2500 ft (von Karman), sigma_u = sigma_v
    = sigma_w. In between: linear in h between the values at 1000 ft and 2000 ft (MIL-HDBK-1797).
    """
    h = altitude_ft(altitude_m)
    L_hi = np.full(3, HIGH_ALTITUDE_LENGTH_FT[family] * FT)
    r_hi = np.ones(3)
    if h < LOW_ALTITUDE_FT:
        L, r = _low_altitude(h)
    elif h >= HIGH_ALTITUDE_FT:
        L, r = L_hi, r_hi
    else:
        L_lo, r_lo = _low_altitude(LOW_ALTITUDE_FT)
        a = (h - LOW_ALTITUDE_FT) / (HIGH_ALTITUDE_FT - LOW_ALTITUDE_FT)
        L, r = L_lo + a * (L_hi - L_lo), r_lo + a * (r_hi - r_lo)
    return TurbulenceScales(tuple(float(x) for x in L), tuple(float(x) for x in r))


def uav_scales() -> TurbulenceScales:
    """Beard & McLain small-UAV scales: L_u = L_v = 200 m, L_w = 50 m, sigma_u/sigma_w = 1.514."""
    return TurbulenceScales(UAV_LENGTHS_M, (UAV_RATIO, UAV_RATIO, 1.0))


def lengths_in_form(lengths: tuple[float, float, float], form: str) -> tuple[float, ...]:
    """Report lengths in the model's own convention: MIL-HDBK-1797 halves L_v and L_w."""
    if form == "MIL-HDBK-1797":
        return (lengths[0], 0.5 * lengths[1], 0.5 * lengths[2])
    return tuple(lengths)


def unit_filter(family: str, axis: int, length: float, airspeed: float) -> tuple[list, list]:
    """Unit-sigma shaping filter (num, den), descending powers of s.

    family 'dryden' (MIL-F-8785C 3.7.2.1, Table I, L = MIL-F-8785C length, T = L/V):
      u: sqrt(2 L/(pi V)) / (1 + T s)
      v, w: sqrt(L/(pi V)) (1 + sqrt(3) T s) / (1 + T s)^2
    family 'von_karman' (MIL-HDBK-1797 rational approximation; with the MIL-HDBK-1797 half
    length L' = L/2 its 2 L'/V is T = L/V, and sqrt(2 L'/(pi V)) = sqrt(L/(pi V))):
      u: sqrt(2 L/(pi V)) (1 + 0.25 T s) / (1 + 1.357 T s + 0.1987 T^2 s^2)
      v, w: sqrt(L/(pi V)) (1 + 2.7478 T s + 0.3398 T^2 s^2)
            / (1 + 2.9958 T s + 1.9754 T^2 s^2 + 0.1539 T^3 s^3)
    """
    T = length / airspeed
    if family == "dryden":
        if axis == 0:
            return [math.sqrt(2 * length / (math.pi * airspeed))], [T, 1.0]
        k = math.sqrt(length / (math.pi * airspeed))
        return [k * math.sqrt(3.0) * T, k], [T * T, 2 * T, 1.0]
    if family == "von_karman":
        if axis == 0:
            k = math.sqrt(2 * length / (math.pi * airspeed))
            return [k * 0.25 * T, k], [0.1987 * T**2, 1.357 * T, 1.0]
        k = math.sqrt(length / (math.pi * airspeed))
        num = [k * 0.3398 * T**2, k * 2.7478 * T, k]
        return num, [0.1539 * T**3, 1.9754 * T**2, 2.9958 * T, 1.0]
    raise ValueError(f"unknown turbulence family {family!r}")


def unit_system(family: str, lengths: tuple[float, float, float], airspeed: float):
    """Block-diagonal (u, v, w) unit-sigma shaping filter as a `filters.StateSpace`."""
    return filters.block_diag(
        [filters.tf_to_ss(*unit_filter(family, i, lengths[i], airspeed)) for i in range(3)]
    )


def unit_psd(
    family: str,
    axis: int,
    length: float,
    airspeed: float,
    freqs_hz: np.ndarray,
    *,
    exact: bool = False,
) -> np.ndarray:
    """One-sided unit-sigma PSD [(m/s)^2/Hz] at `freqs_hz`.

    Dryden (MIL-F-8785C 3.7.2.1), Omega = 2 pi f / V [rad/m]:
      Phi_u(Omega) = (2 L/pi) / (1 + (L Omega)^2)
      Phi_v,w(Omega) = (L/pi) (1 + 3 (L Omega)^2) / (1 + (L Omega)^2)^2
    von Karman, exact=True (MIL-F-8785C 3.7.2.1, a = 1.339):
      Phi_u(Omega) = (2 L/pi) / (1 + (a L Omega)^2)^(5/6)
      Phi_v,w(Omega) = (L/pi) (1 + (8/3) (a L Omega)^2) / (1 + (a L Omega)^2)^(11/6)
    von Karman, exact=False: 2 pi |H(j 2 pi f)|^2 of the MIL-HDBK-1797 rational filter, the
    spectrum the generator realises. S(f) = 2 pi Phi(Omega) / V.
    """
    f = np.asarray(freqs_hz, float)
    if family == "von_karman" and not exact:
        return (
            2
            * np.pi
            * filters.tf_gain2(*unit_filter(family, axis, length, airspeed), 2 * np.pi * f)
        )
    x = length * 2 * np.pi * f / airspeed  # L Omega
    if family == "dryden":
        if axis == 0:
            phi = (2 * length / np.pi) / (1 + x**2)
        else:
            phi = (length / np.pi) * (1 + 3 * x**2) / (1 + x**2) ** 2
    elif family == "von_karman":
        ax2 = (VON_KARMAN_A * x) ** 2
        if axis == 0:
            phi = (2 * length / np.pi) / (1 + ax2) ** (5 / 6)
        else:
            phi = (length / np.pi) * (1 + (8 / 3) * ax2) / (1 + ax2) ** (11 / 6)
    else:
        raise ValueError(f"unknown turbulence family {family!r}")
    return 2 * np.pi * phi / airspeed
