"""Linear shaping filters: continuous state space, exact discretisation, whitening.

All matrices here are NumPy float64 and computed once, at factory time; the gust step only sees
the final (whitened, discretised) matrices as JAX constants.

Discretisation of a filter x' = A x + B n, y = C x driven by continuous white noise n with
E[n(t) n(s)] = q delta(t - s) (q = pi for the MIL shaping filters, see docs/gusts.md):
  x_{k+1} = A_d x_k + e_k,  A_d = exp(A dt),  e_k ~ N(0, Q_d),
  Q_d = q int_0^dt exp(A s) B B^T exp(A^T s) ds        (Van Loan 1978, eq. 3.1 / Thm 1)
is exact: the sampled sequence has the autocovariance of the continuous process at the sample
instants for any dt (no Euler error, no dt-dependent variance). The zero-order-hold pair
(A_d, B_d = int_0^dt exp(A s) ds B) is the exact discretisation for piecewise-constant inputs;
it shares A_d and is used for deterministic inputs only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg


class StateSpace(NamedTuple):
    """Continuous LTI system x' = A x + B u, y = C x + D u (NumPy float64).

    A: (n, n); B: (n, m); C: (p, n); D: (p, m).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


class NoiseFilter(NamedTuple):
    """Exactly discretised, whitened noise filter x_{k+1} = Ad x_k + Lq n_k, y_k = C x_k.

    Ad: (n, n) state transition; Lq: (n, n) with Lq Lq^T = Q_d; n_k ~ N(0, I_n);
    C: (p, n) output map. The state is whitened: its stationary covariance is I_n, so
    x_0 ~ N(0, I_n) starts the record in the stationary distribution.
    """

    Ad: np.ndarray
    Lq: np.ndarray
    C: np.ndarray


def tf_to_ss(num: Sequence[float], den: Sequence[float]) -> StateSpace:
    """Proper SISO transfer function num(s)/den(s) (descending powers) in controller canonical
    form, the realisation of scipy.signal.tf2ss (not imported: it costs seconds at import):
    A = [[-a_1 ... -a_n], [I 0]], B = e_1, C = b_1..n - b_0 a_1..n, D = b_0 (den monic)."""
    den = np.asarray(den, float)
    a = den[1:] / den[0]
    n = a.size
    b = np.zeros(n + 1)
    num = np.asarray(num, float) / den[0]
    if num.size > n + 1:
        raise ValueError("improper transfer function")
    b[n + 1 - num.size :] = num
    A = np.zeros((n, n))
    A[0] = -a
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = (b[1:] - b[0] * a)[None, :]
    return StateSpace(A, B, C, np.array([[b[0]]]))


def block_diag(systems: Sequence[StateSpace]) -> StateSpace:
    """Stack SISO systems into one block-diagonal MIMO system (input i drives output i)."""
    return StateSpace(*(scipy.linalg.block_diag(*(s[i] for s in systems)) for i in range(4)))


def discretize_zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold pair (A_d, B_d): expm([[A, B], [0, 0]] dt) = [[A_d, B_d], [0, I]]."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def discretize_noise(
    A: np.ndarray, B: np.ndarray, dt: float, intensity: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact (A_d, Q_d) for white-noise input of spectral intensity `intensity` (Van Loan 1978).

    expm([[-A, q B B^T], [0, A^T]] dt) = [[., F12], [0, F22]], A_d = F22^T, Q_d = A_d F12.
    """
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = intensity * B @ B.T
    M[n:, n:] = A.T
    E = scipy.linalg.expm(M * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


def stationary_covariance(A: np.ndarray, B: np.ndarray, intensity: float) -> np.ndarray:
    """P with A P + P A^T + q B B^T = 0: the stationary state covariance (A Hurwitz)."""
    P = scipy.linalg.solve_continuous_lyapunov(A, -intensity * B @ B.T)
    return 0.5 * (P + P.T)


def _sym_sqrt(Q: np.ndarray) -> np.ndarray:
    """Symmetric square root S S^T = Q of a PSD matrix (round-off negatives clipped to 0).

    Cholesky would fail: for dt << filter time constants Q_d has eigenvalues down to
    (dt/T)^(2n-1), below float64 round-off for the third-order von Karman filters.
    """
    w, V = np.linalg.eigh(0.5 * (Q + Q.T))
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def noise_filter(
    ss: StateSpace, dt: float, intensity: float, dtype: np.dtype | None = None
) -> NoiseFilter:
    """Whiten and exactly discretise `ss` driven by white noise of intensity `intensity`.

    Whitening: with P = chol(P) chol(P)^T the stationary covariance, x~ = chol(P)^{-1} x has
    covariance I. `dtype` (default: JAX's default float) is the precision the step will run in:
    Q_d is corrected for the rounding of A_d to that dtype, Q_d' = Q_d + A_d A_d^T - A_r A_r^T,
    so that A_r A_r^T + Q_d' = I and the stationary variance stays exact in float32 (without
    it, the rounding of a pole at exp(-dt/T) biases the variance by up to eps32 T/dt, 0.2 % for
    T = 33 s at dt = 1 ms).
    """
    if dtype is None:
        dtype = jax.dtypes.canonicalize_dtype(np.float64)
    P = stationary_covariance(ss.A, ss.B, intensity)
    Lp = np.linalg.cholesky(P)
    A = np.linalg.solve(Lp, ss.A @ Lp)
    B = np.linalg.solve(Lp, ss.B)
    C = ss.C @ Lp
    Ad, Qd = discretize_noise(A, B, dt, intensity)
    Ar = Ad.astype(dtype).astype(np.float64)
    Qd = Qd + Ad @ Ad.T - Ar @ Ar.T
    return NoiseFilter(Ar, _sym_sqrt(Qd), C)


def fastest_time_constant(A: np.ndarray) -> float:
    """1 / max |eig(A)| [s]: the shortest time constant of a (stable) filter."""
    return float(1.0 / np.max(np.abs(np.linalg.eigvals(A))))


def tf_gain2(num: Sequence[float], den: Sequence[float], omega: np.ndarray) -> np.ndarray:
    """|num(j w) / den(j w)|^2 at angular frequencies `omega` [rad/s]."""
    s = 1j * np.asarray(omega, float)
    return np.abs(np.polyval(num, s) / np.polyval(den, s)) ** 2


def zoh_response(
    Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, D: np.ndarray, u: jnp.ndarray
) -> jnp.ndarray:
    """Response of the ZOH-discretised system to a held input sequence, from x_0 = 0.

    u: (N, m) input held over each step; returns y: (N, p), y_k = C x_k + D u_k,
    x_{k+1} = Ad x_k + Bd u_k (jax.lax.scan, jittable, default float dtype).
    """
    Ad, Bd, C, D = (jnp.asarray(M, dtype=float) for M in (Ad, Bd, C, D))
    u = jnp.asarray(u, dtype=float)

    def body(x, uk):
        return Ad @ x + Bd @ uk, C @ x + D @ uk

    _, y = jax.lax.scan(body, jnp.zeros(Ad.shape[0], dtype=Ad.dtype), u)
    return y
