"""Vectorisable float32 sin, cos and atan for the closed loop's hot path.

XLA's CPU backend lowers `jnp.sin`, `jnp.cos` and `jnp.arctan` on float32 to scalar libm calls
(`sincosf`, `cosf`, `atanf`) that it cannot vectorise or fuse: profiled on the PD rollout they
took 37 % of the time (docs/performance.md). The functions here are the same algorithms as
Cephes' `sinf.c` / `atanf.c` (S. L. Moshier, Cephes Math Library 2.8, 2000): Cody-Waite range
reduction and short minimax polynomials, written with jnp arithmetic and selects only, so XLA
fuses them into the surrounding elementwise kernel and vectorises them (8 float32 lanes on AVX2).

Accuracy (tests/test_fastmath.py, against numpy float64): sin, cos within 2 ulps of the
result for |x| <= 10 rad (numpy's own float32 sin: 1.4 ulps), 4 ulps for |x| <= 100 rad, and
within ulp(1) = 1.2e-7 absolute for |x| <= 1e4 rad; atan within 3 ulps for all finite x.
Non-finite inputs give NaN (sin, cos) or the limit +-pi/2 (atan of +-inf), as libm does.
`materialize` keeps XLA from re-evaluating the polynomials in every kernel that reads them.

Any other dtype (float64 under `jax_enable_x64`, the reference tests) goes to jnp's exact
functions unchanged. Derivatives are defined analytically (custom_jvp), so forward-mode tuning
sees d sin = cos dx from the same polynomial values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# pi/2 split into three float32 parts (Cody-Waite): the first two have 8 and 14 significant
# bits, so k * part is exact for |k| < 2^10 (|x| < 1600 rad) and x - k pi/2 carries only the
# rounding of the third product; beyond that the absolute error stays below ulp(1).
_PIO2_1 = float(np.float32(1.5703125))
_PIO2_2 = float(np.float32(4.837512969970703125e-4))
_PIO2_3 = float(np.float32(np.pi / 2 - 1.5703125 - 4.837512969970703125e-4))
_TWO_OVER_PI = float(np.float32(2.0 / np.pi))
# Cephes sinf.c minimax coefficients on [-pi/4, pi/4]
_SIN = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_COS = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)
# Cephes atanf.c: reduction thresholds tan(3 pi/8), tan(pi/8) and coefficients on [0, tan(pi/8)]
_TAN_3PI_8 = 2.414213562373095
_TAN_PI_8 = 0.4142135623730950
_ATAN = (8.05374449538e-2, -1.38776856032e-1, 1.99777106478e-1, -3.33329491539e-1)


def materialize(x: jnp.ndarray) -> jnp.ndarray:
    """x, unchanged in value, computed once into its own buffer by XLA.

    XLA's fusion pass copies cheap elementwise producers (multiplies, adds, selects) into every
    consumer kernel, but not "expensive" ones such as a floating-point divide. A polynomial
    read by six kernels is therefore evaluated six times; ending it with a divide by a runtime
    1.0 (1 + 0 x, which the algebraic simplifier cannot fold for floats) makes XLA evaluate it
    once and share the result. Exact for finite x (x / 1 = x); NaN where x is not finite.
    Measured on the rollout: +33 % (docs/performance.md). A scheduling hint only: should XLA
    ever fold it, the values stay the same and only the speed changes.
    """
    return x / (1.0 + 0.0 * x)


def _is_f32(x: jnp.ndarray) -> bool:
    return jnp.result_type(x) == jnp.float32


def _poly(z: jnp.ndarray, coeffs: tuple[float, ...]) -> jnp.ndarray:
    """Horner's scheme, highest coefficient first."""
    acc = jnp.full_like(z, coeffs[0])
    for c in coeffs[1:]:
        acc = acc * z + c
    return acc


def sincos32_inline(x: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(sin x, cos x) of float32 x by the polynomials of `sincos`, the same bits, without its
    `materialize`: for a caller whose kernel consumes both once and ends in a materialize of its
    own (the sensor noise's Box-Muller, coaxjax.gusts.noise), where the two extra divides per
    element only cost time (docs/performance.md, "The simple loop's cost"). No custom JVP:
    not for values that gradients flow through."""
    k = jnp.round(x * _TWO_OVER_PI)  # quadrant: x = k pi/2 + r, |r| <= pi/4
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    s = r + r * z * _poly(z, _SIN)
    c = 1.0 - 0.5 * z + z * z * _poly(z, _COS)
    q = k - 4.0 * jnp.floor(0.25 * k)  # k mod 4 in {0, 1, 2, 3} (float, exact)
    swap = (q == 1.0) | (q == 3.0)
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(q >= 2.0, -sin, sin)
    cos = jnp.where((q == 1.0) | (q == 2.0), -cos, cos)
    return sin, cos


def _sincos32(x: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    sin, cos = sincos32_inline(x)
    return materialize(sin), materialize(cos)


@jax.custom_jvp
def sincos(x: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(sin x, cos x), same shape and dtype as x [rad]."""
    x = jnp.asarray(x)
    if _is_f32(x):
        return _sincos32(x)
    return jnp.sin(x), jnp.cos(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def sin(x: jnp.ndarray) -> jnp.ndarray:
    """sin x (see sincos)."""
    return sincos(x)[0]


def cos(x: jnp.ndarray) -> jnp.ndarray:
    """cos x (see sincos)."""
    return sincos(x)[1]


def _atan32(x: jnp.ndarray) -> jnp.ndarray:
    a = jnp.abs(x)
    big = a > _TAN_3PI_8
    mid = a > _TAN_PI_8
    # atan a = y0 + atan(t): t = -1/a (big), (a - 1)/(a + 1) (mid), a; one division
    num = jnp.where(big, -1.0, jnp.where(mid, a - 1.0, a))
    den = jnp.where(big, a, jnp.where(mid, a + 1.0, 1.0))
    t = num / den
    y0 = jnp.where(big, np.float32(np.pi / 2), jnp.where(mid, np.float32(np.pi / 4), 0.0))
    z = t * t
    y = y0 + (t + t * z * _poly(z, _ATAN))
    return jnp.where(x < 0, -y, y)


@jax.custom_jvp
def atan(x: jnp.ndarray) -> jnp.ndarray:
    """arctan x [rad], same shape and dtype as x."""
    x = jnp.asarray(x)
    if _is_f32(x):
        return _atan32(x)
    return jnp.arctan(x)


@atan.defjvp
def _atan_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return atan(x), dx / (1.0 + x * x)
