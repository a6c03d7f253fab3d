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
