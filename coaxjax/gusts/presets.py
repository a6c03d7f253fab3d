"""Intensity presets: one number per model (docs/gusts.md, "Intensity").

Turbulence (dryden, dryden_1797, von_karman): intensity = sigma_w [m/s].
  light / moderate / severe: sigma_w = 0.1 W20 with W20 = 15 / 30 / 45 kt (MIL-F-8785C 3.7.2.3)
  uav_light / uav_moderate: sigma_w = 0.7 / 1.4 m/s (Beard & McLain, Table 4.1; use
  scales = "uav" to get their sigma_u = sigma_v = 1.06 / 2.12 m/s and lengths as well)
Amplitude models (one_minus_cosine: V_m; constant, sinusoid, step: amplitude): 3 sigma_w of the
  turbulence preset of the same name (a 3-sigma vertical excursion of that severity).
calm = 0 for every model.
"""

from __future__ import annotations

from coaxjax.gusts import mil

TURBULENCE_PRESETS: dict[str, float] = {
    "calm": 0.0,
    **{name: 0.1 * w20 * mil.KNOT for name, w20 in mil.W20_KNOTS.items()},
    **{name: sig[2] for name, sig in mil.UAV_SIGMAS.items()},
}
AMPLITUDE_PRESETS: dict[str, float] = {k: 3.0 * v for k, v in TURBULENCE_PRESETS.items()}

PRESETS: dict[str, dict[str, float]] = {
    "none": {k: 0.0 for k in TURBULENCE_PRESETS},
    "constant": AMPLITUDE_PRESETS,
    "sinusoid": AMPLITUDE_PRESETS,
    "step": AMPLITUDE_PRESETS,
    "one_minus_cosine": AMPLITUDE_PRESETS,
    "dryden": TURBULENCE_PRESETS,
    "dryden_1797": TURBULENCE_PRESETS,
    "von_karman": TURBULENCE_PRESETS,
}
