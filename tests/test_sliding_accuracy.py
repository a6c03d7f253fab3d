"""The defining property of each sliding-mode form: r-sliding accuracy under sampling.

Levant (1993, 2003; Shtessel et al. 2014, sec. 4 and 6.7): an r-sliding controller sampled
with step tau keeps, after a finite-time transient, |s| <= mu_0 tau^r, |s'| <= mu_1 tau^(r-1),
..., for any disturbance within its design bounds (also with Levant's differentiator in the
loop). A first-order sliding mode (the printed 2-SMC (30) included) gives |s| ~ tau and a
switching s'; a continuous law gives a residual that does not shrink with tau at all.

Plant: the decoupled roll axis (14)-(15) (coaxjax.dynamics.axis_derivative) in float64, RK4 at
the control step, the law sampled and held, a smooth two-tone gust w(t) evaluated at the RK4
stage times (so d = k_* w / I has bounded derivatives of every order, as the theory assumes).
s = e' + k1 e and s' = (tau + L_bar + k_* w) / I + k1 e' are computed from the true state; the
bands are the maxima over the second half of a 4 s run (the first half is the finite-time
transient from a 10 deg start). The exponents are least-squares slopes of log max|.| against
log tau over tau = 2, 1, 0.5, 0.25 ms.
Tolerance: |slope - expected| <= 0.35. The asymptotic exponents are integers; a fit over a
factor 8 in tau carries pre-asymptotic terms (measured: 1.91-2.73 where theory says 2-3), and
0.35 stays well below the gap of 1 between consecutive orders, so a law of another order fails.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coaxjax.controllers import (
    CONTROLLERS,
    AxisMeasurement,
    AxisModel,
    AxisReference,
    default_gains,
    make_axis_model,
)
from coaxjax.dynamics import axis_derivative
from coaxjax.vehicle import VehicleParams

TAUS = (2e-3, 1e-3, 5e-4, 2.5e-4)  # [s] sampling steps
T_END = 4.0  # [s]
TOL = 0.35  # see module docstring
X0 = (np.radians(10.0), 0.0)  # [rad, rad/s]


def _wind(t):
    """Two-tone gust [m/s]: smooth, |d'|, |d''| bounded (within every form's design C)."""
    return 2.0 * jnp.sin(2.0 * t) + 1.0 * jnp.sin(5.4 * t + 1.0)


def _axis_model(dtype):
    m = make_axis_model(VehicleParams.default())
    return AxisModel(*(jnp.asarray(np.asarray(a)[0], dtype) for a in m))  # roll, scalars


def _bands(name: str, form: str, tau: float) -> tuple[float, float]:
    """(max |s|, max |s'|) over the second half of the run at sampling step tau."""
    model = _axis_model(jnp.float64)
    ctrl = CONTROLLERS[name](model, form=form)
    gains = jax.tree.map(lambda a: jnp.asarray(np.asarray(a)[0], jnp.float64),
                         default_gains(name, form))  # fmt: skip
    n = int(round(T_END / tau))
    zero = jnp.zeros((), jnp.float64)
    ref = AxisReference(zero, zero, zero)

    def field(x, torque, t):
        wind = _wind(t)
        return axis_derivative(model.inertia, model.moment, model.k_star, x, torque, wind)

    def body(carry, k):
        x, st = carry
        t = k * tau
        torque, st = ctrl.step(gains, st, AxisMeasurement(x[0], x[1]), ref, tau)
        s = x[1] + gains.k1 * x[0]
        s_dot = (torque + model.moment + model.k_star * _wind(t)) / model.inertia + gains.k1 * x[1]
        k1 = field(x, torque, t)  # RK4 with the gust at the stage times
        k2 = field(x + 0.5 * tau * k1, torque, t + 0.5 * tau)
        k3 = field(x + 0.5 * tau * k2, torque, t + 0.5 * tau)
        k4 = field(x + tau * k3, torque, t + tau)
        x = x + tau / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return (x, st), (s, s_dot)

    run = jax.jit(lambda g: jax.lax.scan(body, (jnp.asarray(X0), ctrl.init(g)), jnp.arange(n))[1])
    s, s_dot = (np.asarray(a) for a in run(gains))
    tail = slice(n // 2, n)
    return float(np.abs(s[tail]).max()), float(np.abs(s_dot[tail]).max())


@pytest.fixture(scope="module")
def exponents():
    """(name, form) -> (slope of log max|s|, slope of log max|s'|) against log tau."""
    cache = {}

    def get(name, form):
        if (name, form) not in cache:
            with jax.enable_x64(True):
                bands = np.array([_bands(name, form, tau) for tau in TAUS])
            logt = np.log(TAUS)
            cache[name, form] = tuple(np.polyfit(logt, np.log(bands[:, j]), 1)[0] for j in (0, 1))
        return cache[name, form]

    return get


def is_r_sliding(slopes: tuple[float, float], r: int) -> bool:
    """|s| ~ tau^r and |s'| ~ tau^(r-1) within TOL (the r-sliding accuracy of Levant 1993)."""
    return abs(slopes[0] - r) <= TOL and abs(slopes[1] - (r - 1)) <= TOL


@pytest.mark.parametrize(("name", "form", "r"), [("smc2", "super_twisting", 2),
                                                 ("smc2", "twisting", 2),
                                                 ("hosm", "levant", 3)])  # fmt: skip
def test_genuine_forms_have_r_sliding_accuracy(exponents, name, form, r):
    slopes = exponents(name, form)
    assert is_r_sliding(slopes, r), slopes


def test_printed_2smc_is_first_order_sliding(exponents):
    """(30) as printed: |s| ~ tau (first-order sliding) and s' does not shrink with tau: not a
    2-sliding mode."""
    slopes = exponents("smc2", "paper")
    assert abs(slopes[0] - 1.0) <= TOL, slopes
    assert abs(slopes[1]) <= TOL, slopes
    assert not is_r_sliding(slopes, 2)


def test_integrated_printed_hosm_is_not_sliding(exponents):
    """(34) as printed, integrated (u'' = -alpha psi): its residual does not shrink with tau, so
    it fails the 3-sliding accuracy (and any sliding accuracy) where form "levant" passes."""
    slopes = exponents("hosm", "paper_continuous")
    assert not is_r_sliding(slopes, 3), slopes
    assert slopes[0] < 1.0 - TOL, slopes  # not even first-order sliding
    assert is_r_sliding(exponents("hosm", "levant"), 3)
