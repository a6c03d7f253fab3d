"""The white noise of gust step k: `jax.random.normal(jax.random.fold_in(key, k), (n,))`, bit for
bit, with the threefry hash unrolled.

JAX lowers its threefry2x32 hash on CPU as a rolled loop of 5 iterations (to keep compile time
down), which XLA runs as a while loop of small kernels; per realisation the fold_in and the
normal bits then cost 120 ns on this machine, 40 % more than the whole control step they feed
(docs/performance.md). The same hash written out (20 rounds of add, rotate, xor: Salmon et al.,
"Parallel random numbers: as easy as 1, 2, 3", SC 2011, Threefry-2x32-20, as in
`jax._src.random.threefry2x32`) fuses into one vectorised kernel and takes 56 ns. The bits, and
so every gust realisation, are unchanged (tests/test_gusts.py compares them bitwise with
jax.random); the uniform-to-normal step is jax.random.normal's own (mantissa bits to [-1, 1),
sqrt(2) erf^-1).

Only float32 noise from the default threefry keys takes this path; any other key
implementation or dtype calls jax.random directly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from coaxjax import fastmath

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))  # Threefry-2x32 rotation constants
_PARITY = np.uint32(0x1BD11BDA)  # key-schedule parity constant (Threefish)
_LO = np.nextafter(np.float32(-1.0), np.float32(0.0))  # jax.random.normal's open lower bound


def _rotl(x: jnp.ndarray, d: int) -> jnp.ndarray:
    return lax.shift_left(x, np.uint32(d)) | lax.shift_right_logical(x, np.uint32(32 - d))


def threefry2x32(k1, k2, x1, x2) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Threefry-2x32 with 20 rounds on uint32 arrays (broadcast), unrolled."""
    ks = (k1, k2, k1 ^ k2 ^ _PARITY)
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):  # 5 groups of 4 rounds, each followed by a key injection
        for r in _ROTATIONS[i % 2]:
            x1 = x1 + x2
            x2 = _rotl(x2, r) ^ x1
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x1, x2


def normal_at(key: jax.Array, k: jnp.ndarray, n: int, dtype) -> jnp.ndarray:
    """(n, *lanes) standard normals of step k: `jax.random.normal(jax.random.fold_in(key, k),
    (n,), dtype)`, the same bits, for each of the keys.

    key: typed PRNG key(s), shape lanes = () for one realisation or (N,); k: integer step
    index, () or lanes. The component axis comes first (lane-minor, as the rollout's state).
    """
    key = jnp.asarray(key)
    if dtype != jnp.float32 or jax.random.key_impl(key) != jax.random.key_impl(jax.random.key(0)):
        one = lambda kk, i: jax.random.normal(jax.random.fold_in(kk, i), (n,), dtype)  # noqa: E731
        if key.ndim == 0:
            return one(key, k)
        k = jnp.broadcast_to(k, key.shape)
        return jax.vmap(one, out_axes=-1)(key.reshape(-1), k.reshape(-1)).reshape(n, *key.shape)
    kd = jax.random.key_data(key)  # (*lanes, 2) uint32
    return normal_at_words(kd[..., 0], kd[..., 1], k, n)


def key_words(key: jax.Array) -> jnp.ndarray:
    """(2, *lanes) uint32: the two words of default threefry keys, component-major (lane-minor),
    for `normal_at_words`."""
    return jnp.moveaxis(jax.random.key_data(key), -1, 0)


def normal_at_words(k1: jnp.ndarray, k2: jnp.ndarray, k: jnp.ndarray, n: int) -> jnp.ndarray:
    """`normal_at` (float32) from the key's two uint32 words k1, k2 (shape lanes) rather than
    the typed key: the same bits. A carry that stores the words as contiguous (2, N) rows
    (`key_words`) keeps the hash in unit-stride vector code; the typed key's (N, 2) data is
    read with stride 2 at every step."""
    zero = jnp.zeros(jnp.shape(k1), jnp.uint32)
    # fold_in(key, k) = threefry(key, (0, k)) (the uint32 k as a 64-bit seed: high word 0)
    f1, f2 = threefry2x32(k1, k2, zero, jnp.asarray(k).astype(jnp.uint32))
    # random bits of shape (n,): threefry(folded key, (0, i)), the two words xor-ed
    i = jnp.arange(n, dtype=jnp.uint32).reshape((n,) + (1,) * jnp.ndim(k1))
    b1, b2 = threefry2x32(f1, f2, jnp.zeros_like(i), i)
    bits = b1 ^ b2
    # uniform on [lo, 1): 23 mantissa bits under the exponent of 1.0, as jax.random.uniform
    mant = lax.shift_right_logical(bits, np.uint32(9)) | np.float32(1.0).view(np.uint32)
    u = lax.bitcast_convert_type(mant, jnp.float32) - np.float32(1.0)
    u = lax.max(_LO, u * (np.float32(1.0) - _LO) + _LO)
    return np.float32(np.sqrt(2.0)) * lax.erf_inv(u)


# ------------------------------------------------------------------ the sensors' white noise
# The gusts keep jax.random's bits (above). The IMU's white noise, drawn at every control step,
# need not: `box_muller_at_words` gives a pure function of (key, step) that costs one threefry
# block per normal instead of two (the fold_in and the bits), and a log, a sqrt and a sincos
# polynomial instead of an erf^-1 (docs/performance.md, "The simple loop's cost").

_TWO_PI = np.float32(2.0 * np.pi)
_2POW_M24 = np.float32(2.0**-24)


def _unit_open_low(bits: jnp.ndarray) -> jnp.ndarray:
    """float32 uniform on (0, 1] from the top 24 bits: 1 - m 2^-24, m in [0, 2^24) (exact)."""
    m = lax.shift_right_logical(bits, np.uint32(8)).astype(jnp.float32)  # < 2^24: exact
    return np.float32(1.0) - m * _2POW_M24


def _unit(bits: jnp.ndarray) -> jnp.ndarray:
    """float32 uniform on [0, 1) from the top 24 bits: m 2^-24 (exact)."""
    return lax.shift_right_logical(bits, np.uint32(8)).astype(jnp.float32) * _2POW_M24


def box_muller_at_words(k1: jnp.ndarray, k2: jnp.ndarray, k: jnp.ndarray, n: int) -> jnp.ndarray:
    """(n, *lanes) float32 standard normals of step k from the key's two uint32 words k1, k2
    (shape lanes, `key_words`); k: integer step, () or lanes. Row i is one of the Box-Muller
    pair of block i // 2.

    Counter-based (Salmon et al. 2011): block j of step k is threefry2x32(key, (k, j)), so the
    draws are a pure function of (key, k) for every chunk size and order, with no fold_in.
    Both 32-bit words of a block are used: u1 in (0, 1] and u2 in [0, 1) (24 bits each), and
    the Box-Muller transform (Box and Muller, Ann. Math. Statist. 29, 1958)
      r = sqrt(-2 ln u1),  (z_2j, z_2j+1) = (r cos 2 pi u2, r sin 2 pi u2)
    gives two independent N(0, 1) (tests/test_realism.py: KS against scipy, lag and cross
    correlations, PSD). |z| <= sqrt(48 ln 2) = 5.77 (u1 >= 2^-24): P(|N(0,1)| > 5.77) = 8e-9.

    Each row recomputes its block's hash (XLA's elementwise kernels have one output per
    element; a complex64 pair in one buffer measured 1.3x slower, its kernel does not
    vectorise): 2 hashes per 2 normals, against jax.random.normal's 2 (fold_in and bits)
    per normal, and one log, sqrt and sincos polynomial per normal instead of an erf^-1.
    """
    i = jnp.arange(n, dtype=jnp.uint32).reshape((n,) + (1,) * jnp.ndim(k1))
    step = jnp.asarray(k).astype(jnp.uint32)  # a negative step (burn-in) wraps: still unique
    b1, b2 = threefry2x32(
        k1, k2, jnp.broadcast_to(step, jnp.broadcast_shapes(i.shape, step.shape)), i >> np.uint32(1)
    )
    r = jnp.sqrt(np.float32(-2.0) * jnp.log(_unit_open_low(b1)))
    sin, cos = fastmath.sincos32_inline(_TWO_PI * _unit(b2))  # one kernel, one materialize
    return fastmath.materialize(r * jnp.where((i & np.uint32(1)) == 1, sin, cos))


def box_muller_at(key: jax.Array, k: jnp.ndarray, n: int, dtype) -> jnp.ndarray:
    """`box_muller_at_words` for typed keys (lanes (N,) or ()): (n, *lanes) in dtype. float32
    as the rollout computes it; float64 (x64 tests) from the same bits in float64 arithmetic.
    Other key implementations fall back to jax.random.normal(fold_in(key, k), (n,)) (the
    same distribution, other bits)."""
    key = jnp.asarray(key)
    if jax.random.key_impl(key) != jax.random.key_impl(jax.random.key(0)):
        one = lambda kk, i: jax.random.normal(jax.random.fold_in(kk, i), (n,), dtype)  # noqa: E731
        if key.ndim == 0:
            return one(key, k)
        kb = jnp.broadcast_to(k, key.shape)
        return jax.vmap(one, out_axes=-1)(key.reshape(-1), kb.reshape(-1)).reshape(n, *key.shape)
    kd = key_words(key)
    if dtype == jnp.float32:
        return box_muller_at_words(kd[0], kd[1], k, n)
    i = jnp.arange(n, dtype=jnp.uint32).reshape((n,) + (1,) * key.ndim)
    step = jnp.asarray(k).astype(jnp.uint32)
    b1, b2 = threefry2x32(
        kd[0],
        kd[1],
        jnp.broadcast_to(step, jnp.broadcast_shapes(i.shape, step.shape)),
        i >> np.uint32(1),
    )
    u1 = 1.0 - lax.shift_right_logical(b1, np.uint32(8)).astype(dtype) * 2.0**-24
    u2 = lax.shift_right_logical(b2, np.uint32(8)).astype(dtype) * 2.0**-24
    r = jnp.sqrt(-2.0 * jnp.log(u1))
    theta = 2.0 * np.pi * u2
    return r * jnp.where((i & 1) == 1, jnp.sin(theta), jnp.cos(theta))
