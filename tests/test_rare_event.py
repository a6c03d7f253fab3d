"""Rare-event estimators (coaxjax/rare_event.py) against answers nobody here wrote: normal tails of
a linear limit state (the probability is Phi(-beta) exactly), a nonlinear limit state whose
probability is a 1-d quadrature (scipy) and OpenTURNS' own subset sampling on it."""

import math

import numpy as np
import pytest
from scipy import integrate, stats

from coaxjax.rare_event import (
    chain_correlation_factor,
    cross_entropy,
    lognormal_ci,
    subset_simulation,
)


def make_draw(seed, dim):
    """Prior draws as a pure function of (seed, start, m): a fresh independent block per call."""

    def draw(start, m):
        rng = np.random.default_rng((seed, start, m))
        return rng.standard_normal((m, dim)).astype(np.float32), np.zeros((m, 1), np.uint32)

    return draw


def linear(a):
    return lambda u, aux: u.astype(np.float64) @ a  # Y = a.u ~ N(0, 1) for |a| = 1


def unit_vector(dim, seed=0):
    a = np.random.default_rng(seed).standard_normal(dim)
    return a / np.linalg.norm(a)


def test_gamma_of_independent_and_frozen_chains():
    rng = np.random.default_rng(0)
    iid = rng.random((2000, 10)) < 0.1
    assert abs(chain_correlation_factor(iid)) < 0.1  # sampling noise ~ 10 / sqrt(2e4 p q)
    frozen = np.repeat(rng.random((200, 1)) < 0.3, 10, axis=1)  # every chain constant
    assert chain_correlation_factor(frozen) == pytest.approx(9.0)  # Ns - 1 (rho(k) = 1)


def test_lognormal_ci_contains_the_estimate():
    lo, hi = lognormal_ci(1e-6, 0.3)
    assert lo < 1e-6 < hi and lo > 0
    assert math.log(hi / 1e-6) == pytest.approx(1.96 * math.sqrt(math.log(1.09)), rel=1e-3)


def replicate(estimator, runs, dim, beta, **kw):
    a = unit_vector(dim)
    return [estimator(linear(a), make_draw(r, dim), beta, **kw) for r in range(runs)]


def test_subset_simulation_is_unbiased_on_a_normal_tail():
    """P(a.u > beta) = Phi(-beta) = 1e-4 in 50 dimensions: over 30 independent runs, the mean
    estimate is within 3 standard errors of the truth, the reported CoV matches the spread of
    the estimates (within a factor 2: it is itself estimated from ~50 seeds per level), and the
    95 % CIs cover the truth in most runs (binomial: >= 24 of 30 fails with prob < 1e-3 at 95 %
    coverage; the chain-correlation estimate makes coverage approximate)."""
    p_true = 1e-4
    beta = -stats.norm.ppf(p_true)
    est = replicate(subset_simulation, 30, 50, beta, n=500)
    p = np.array([e.probability for e in est])
    se = p.std(ddof=1) / math.sqrt(len(p))
    assert abs(p.mean() - p_true) < 3 * se, (p.mean(), se)
    assert all(e.converged and e.method == "subset" for e in est)
    emp_cov = p.std(ddof=1) / p_true
    rep_cov = np.mean([e.cov for e in est])
    assert 0.5 < rep_cov / emp_cov < 2.0, (rep_cov, emp_cov)
    cover = sum(e.ci[0] <= p_true <= e.ci[1] for e in est)
    assert cover >= 24, cover
    # 4 levels of 500 (450 new samples each after the first): 500 + 3 * 450
    assert est[0].simulations == 500 + 450 * (len(est[0].levels) - 1)
    assert np.all(est[0].event_y > beta) and len(est[0].event_y) > 0


def test_subset_simulation_with_a_quantised_response():
    """Y = floor(2 a.u) / 2 (steps of 0.5, as a bisected tolerance or a chain's repeated
    states make ties): P(Y > 2.9) = P(a.u >= 3) = Phi(-3). Ties at a level's quantile go above
    the intermediate threshold, so no level's conditional probability collapses to 0; over 20
    runs the mean estimate is within 3 standard errors of the truth."""
    p_true = stats.norm.sf(3.0)
    a = unit_vector(20)
    step = lambda u: np.floor(2.0 * (np.asarray(u) @ a)) / 2.0  # noqa: E731
    est = [subset_simulation(lambda u, aux: step(u), make_draw(s, 20), 2.9, n=500)
           for s in range(20)]  # fmt: skip
    p = np.array([e.probability for e in est])
    assert all(e.converged for e in est)
    assert all(lv["conditional_probability"] >= 0.1 for e in est for lv in e.levels[:-1])
    se = p.std(ddof=1) / math.sqrt(len(p))
    assert abs(p.mean() - p_true) < 3 * se, (p.mean(), se, p_true)


def test_subset_budget_stops_with_an_upper_estimate():
    beta = -stats.norm.ppf(1e-6)
    e = subset_simulation(linear(unit_vector(10)), make_draw(0, 10), beta, n=500, budget=1500)
    assert not e.converged and e.simulations <= 1500
    assert e.probability == pytest.approx(0.1**3)  # P(Y > b_3) >= P(Y > beta)
    # no sample reached the event: its CI starts at 0 and ends at the upper estimate's bound
    assert e.ci[0] == 0.0 and e.ci[1] > e.probability
    # an impossible event (a bound no response can reach) is never given a CI above 0
    never = subset_simulation(linear(unit_vector(10)), make_draw(1, 10), 1e30, n=500, budget=1500)
    assert not never.converged and never.ci[0] == 0.0


def test_a_saturated_response_stops_with_an_upper_estimate():
    """Y = min(a.u, 1) never exceeds 2: once the levels reach the cap every sample is tied at
    1.0 and no level can rise. The run stops there with the product of the levels before,
    P(Y > b_prev) >= P(Y > 2) = 0, and a CI from 0, never the estimate 0 with CI [0, 0]."""
    a = unit_vector(10)
    e = subset_simulation(lambda u, aux: np.minimum(u.astype(np.float64) @ a, 1.0),
                          make_draw(2, 10), 2.0, n=500, budget=20_000)  # fmt: skip
    assert e.extra["stalled"] and not e.converged
    assert e.levels[-1]["conditional_probability"] == 0.0
    assert e.levels[-1]["threshold"] == 1.0  # the cap, where every sample is tied
    # the first level already puts every sample at the cap above it (the tie rule), so the
    # upper estimate is crude Monte Carlo's P(a.u >= 1) = 0.1587 from 500 samples: within 4
    # binomial standard deviations (0.0163)
    assert abs(e.probability - stats.norm.sf(1.0)) < 4 * 0.0163
    assert e.ci[0] == 0.0 and e.ci[1] >= e.probability
    assert e.simulations < 20_000  # stopped at the stall, not at the budget
    free = subset_simulation(linear(a), make_draw(2, 10), 2.0, n=500)
    assert not free.extra["stalled"] and free.converged


def test_cross_entropy_is_unbiased_on_a_normal_tail():
    """P = 1e-5 in 20 dimensions: the mean of 20 runs within 3 standard errors; the optimal
    shift is beta a (the design point), which the adapted mean approaches."""
    p_true = 1e-5
    beta = -stats.norm.ppf(p_true)
    est = replicate(cross_entropy, 20, 20, beta, n=1000)
    p = np.array([e.probability for e in est])
    se = p.std(ddof=1) / math.sqrt(len(p))
    assert abs(p.mean() - p_true) < 3 * se, (p.mean(), se)
    assert all(e.converged for e in est)
    assert np.median([e.cov for e in est]) < 0.2
    # |mu| = |beta a + noise of the elite mean|: the noise adds ~ sqrt(dim / n_elite) = 0.45
    assert np.median([e.extra["shift_norm"] for e in est]) == pytest.approx(beta, abs=1.0)


def parabolic(u, aux=None):
    """Y = (u1 + u2)/sqrt(2) - 0.1 (u1 - u2)^2: in rotated coordinates s - 0.2 t^2."""
    u = np.asarray(u, np.float64)
    return (u[:, 0] + u[:, 1]) / math.sqrt(2.0) - 0.1 * (u[:, 0] - u[:, 1]) ** 2


B_PARABOLIC = 3.5


@pytest.fixture(scope="module")
def parabolic_reference():
    # P(s > b + 0.2 t^2) = int phi(t) Phi(-(b + 0.2 t^2)) dt (s, t independent N(0, 1))
    f = lambda t: stats.norm.pdf(t) * stats.norm.sf(B_PARABOLIC + 0.2 * t * t)  # noqa: E731
    return integrate.quad(f, -12, 12, epsabs=1e-14)[0]


def test_subset_simulation_agrees_with_openturns(parabolic_reference):
    """Ours and OpenTURNS' SubsetSampling (a test-only reference) on the same nonlinear limit
    state: both within 3 of their own standard deviations of the quadrature, and within 3
    combined standard deviations of each other (fixed seeds: not flaky)."""
    ot = pytest.importorskip("openturns")
    p_ref = parabolic_reference
    ours = subset_simulation(parabolic, make_draw(7, 2), B_PARABOLIC, n=2000)
    ot.RandomGenerator.SetSeed(7)
    g = ot.SymbolicFunction(["u1", "u2"], ["(u1+u2)/sqrt(2) - 0.1*(u1-u2)^2"])
    event = ot.ThresholdEvent(
        ot.CompositeRandomVector(g, ot.RandomVector(ot.Normal(2))), ot.Greater(), B_PARABOLIC
    )
    algo = ot.SubsetSampling(event)
    algo.setMaximumOuterSampling(2000)
    algo.setConditionalProbability(0.1)
    algo.run()
    res = algo.getResult()
    p_ot, cov_ot = res.getProbabilityEstimate(), res.getCoefficientOfVariation()
    sd_ours, sd_ot = ours.probability * ours.cov, p_ot * cov_ot
    assert abs(ours.probability - p_ref) < 3 * sd_ours, (ours.probability, p_ref, sd_ours)
    assert abs(p_ot - p_ref) < 3 * sd_ot, (p_ot, p_ref)
    assert abs(ours.probability - p_ot) < 3 * math.hypot(sd_ours, sd_ot)
    # both report a CoV of the same size (same n and p0; their gamma is Au & Beck's too)
    assert 0.5 < ours.cov / cov_ot < 2.0, (ours.cov, cov_ot)


def test_subset_with_the_auxiliary_noise_redrawn_at_every_proposal():
    """The realistic loop's sensor noise is redrawn from its prior at each proposal (an
    independence proposal, docs/rare_events.md). Here it carries half the variance:
    Y = (a.u + e) / sqrt(2), e ~ N(0, 1) drawn with the sample (aux), so P(Y > beta) =
    Phi(-beta) = 1e-3 still; 40 runs' mean within 3 standard errors, and chains still move."""
    p_true, dim = 1e-3, 20
    beta = -stats.norm.ppf(p_true)
    a = unit_vector(dim)

    def draw_with_noise(seed):
        def draw(start, m):
            rng = np.random.default_rng((seed, start, m))
            return (rng.standard_normal((m, dim)).astype(np.float32),
                    rng.standard_normal((m, 1)))  # fmt: skip

        return draw

    perf = lambda u, e: (u.astype(np.float64) @ a + e[:, 0]) / math.sqrt(2.0)  # noqa: E731
    est = [subset_simulation(perf, draw_with_noise(r), beta, n=500) for r in range(40)]
    p = np.array([e.probability for e in est])
    se = p.std(ddof=1) / math.sqrt(len(p))
    assert abs(p.mean() - p_true) < 3 * se, (p.mean(), se)
    acc = [lv["acceptance"] for e in est for lv in e.levels if "acceptance" in lv]
    assert np.mean(acc) > 0.1, np.mean(acc)  # lower than without e (the price), not stuck
