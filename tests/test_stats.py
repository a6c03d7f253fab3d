"""coaxjax.stats against scipy, published reference values and hand-computable cases."""

import itertools

import numpy as np
import pytest
from scipy import stats as sps

from coaxjax import stats

# Floating-point agreement of two implementations of the same closed-form formula.
EXACT = 1e-10


# --------------------------------------------------------------------------- intervals


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 20), (10, 10), (17, 40), (1, 1000)])
def test_wilson_interval_matches_scipy(k, n):
    ref = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert stats.wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=EXACT)
    r = stats.failure_rate(np.arange(n) < k)
    assert (r["k"], r["n"], r["rate"]) == (k, n, k / n)
    assert (r["ci_low"], r["ci_high"]) == pytest.approx((ref.low, ref.high), abs=EXACT)


@pytest.mark.parametrize(("k", "n"), [(0, 8), (8, 8), (3, 20), (12, 50)])
def test_clopper_pearson_against_beta_quantiles(k, n):
    # Clopper and Pearson (1934): the limits are Beta quantiles; for k = 0 the upper limit
    # is 1 - (alpha/2)^(1/n) in closed form.
    r = stats.failure_rate(np.arange(n) < k, level=0.95, method="clopper-pearson")
    lo = 0.0 if k == 0 else sps.beta.ppf(0.025, k, n - k + 1)
    hi = 1.0 if k == n else sps.beta.ppf(0.975, k + 1, n - k)
    # binomtest finds the limits by root finding: agreement to ~1e-8 is its tolerance.
    assert (r["ci_low"], r["ci_high"]) == pytest.approx((lo, hi), abs=1e-7)
    if k == 0:
        assert r["ci_high"] == pytest.approx(1 - 0.025 ** (1 / n), abs=1e-7)


def test_failure_rate_rejects_unknown_method_and_handles_empty():
    with pytest.raises(ValueError, match="method"):
        stats.failure_rate([True], method="wald")
    r = stats.failure_rate(np.zeros(0, bool))
    assert r["n"] == 0 and np.isnan(r["rate"]) and np.isnan(r["ci_low"])


def test_mcnemar_exact_hand_cases():
    fa = np.array([1, 1, 1, 1, 1, 0, 0, 1], bool)
    fb = np.array([0, 0, 0, 0, 0, 0, 0, 1], bool)
    r = stats.mcnemar_exact(fa, fb)
    # 5 discordant pairs, all one way: two-sided exact p = 2 * 0.5**5.
    assert (r["a_only"], r["b_only"], r["both"]) == (5, 0, 1)
    assert r["pvalue"] == pytest.approx(2 * 0.5**5, abs=EXACT)
    assert stats.mcnemar_exact(fb, fb)["pvalue"] == 1.0
    sym = stats.mcnemar_exact([1, 0, 1, 0], [0, 1, 0, 1])
    assert sym["pvalue"] == pytest.approx(1.0, abs=EXACT)


def test_bootstrap_ci_large_sample_matches_normal_theory():
    # For n = 400 normal values the percentile and BCa intervals of the mean approach
    # mean +- z s / sqrt(n). Bootstrap Monte Carlo error of a 2.5% quantile with 4000
    # resamples is ~3% of the half-width, the n^-1/2 bias a few percent more: allow 10%.
    x = np.random.default_rng(1).normal(3.0, 2.0, 400)
    half = sps.norm.ppf(0.975) * x.std(ddof=1) / np.sqrt(x.size)
    for method in ("percentile", "bca"):
        lo, hi = stats.bootstrap_ci(x, n_boot=4000, seed=3, method=method)
        assert lo == pytest.approx(x.mean() - half, abs=0.1 * half)
        assert hi == pytest.approx(x.mean() + half, abs=0.1 * half)
    assert stats.bootstrap_ci(x, seed=5) == stats.bootstrap_ci(x, seed=5)


def test_bootstrap_ci_degenerate_inputs():
    assert np.isnan(stats.bootstrap_ci([1.0])[0])
    assert stats.bootstrap_ci([2.0, 2.0, 2.0], method="bca") == (2.0, 2.0)
    with pytest.raises(ValueError, match="method"):
        stats.bootstrap_ci([1.0, 2.0], method="basic")


def test_summarize_excludes_failed_and_nan():
    v = np.array([1.0, 2.0, np.nan, 4.0, 100.0])
    f = np.array([0, 0, 0, 0, 1], bool)
    s = stats.summarize(v, f)
    assert (s["n"], s["n_failed"], s["failure_rate"]) == (5, 2, 0.4)
    assert s["mean"] == pytest.approx(7.0 / 3.0, abs=EXACT)
    assert s["median"] == 2.0


# ---------------------------------------------------------------------- paired tests


def test_rank_biserial_hand_case_and_scipy_rank_sum():
    # d = [1, 2, 3, -4]: ranks 1..4, R+ = 6, R- = 4, r = (6 - 4) / 10 (Kerby 2014).
    a = np.array([2.0, 4.0, 6.0, 1.0])
    b = np.array([1.0, 2.0, 3.0, 5.0])
    assert stats.rank_biserial(a, b) == pytest.approx(0.2, abs=EXACT)
    # With ties and zeros: r = 2 R+ / S - 1, R+ = scipy's one-sided statistic and S =
    # n'(n'+1)/2 over the n' non-zero differences.
    rng = np.random.default_rng(2)
    a = rng.integers(0, 6, 40).astype(float)
    b = rng.integers(0, 6, 40).astype(float)
    d = a - b
    n_nz = int(np.sum(d != 0))
    r_plus = sps.wilcoxon(d, zero_method="wilcox", alternative="greater").statistic
    ref = 2 * r_plus / (n_nz * (n_nz + 1) / 2) - 1
    assert stats.rank_biserial(a, b) == pytest.approx(ref, abs=EXACT)
    assert stats.rank_biserial(a, a) == 0.0


def test_wilcoxon_drops_failed_pairs_and_matches_scipy():
    rng = np.random.default_rng(3)
    a = rng.normal(1.0, 1.0, 30)
    b = a + rng.normal(0.4, 0.5, 30)
    fa = np.zeros(30, bool)
    fa[[0, 5]] = True
    b[[5, 7]] = np.nan  # index 5 fails on both sides: counted once
    r = stats.wilcoxon_signed_rank(a, b, fa, None)
    keep = np.ones(30, bool)
    keep[[0, 5, 7]] = False
    ref = sps.wilcoxon(a[keep], b[keep])
    assert (r["n_pairs"], r["n_dropped"], r["n_zero"]) == (27, 3, 0)
    assert r["pvalue"] == pytest.approx(ref.pvalue, rel=EXACT)
    assert min(r["r_plus"], r["r_minus"]) == ref.statistic
    assert r["rank_biserial"] < 0  # a is lower on most pairs


def test_wilcoxon_degenerate_cases():
    x = np.array([1.0, 2.0, 3.0])
    assert stats.wilcoxon_signed_rank(x, x)["pvalue"] == 1.0
    r = stats.wilcoxon_signed_rank(x, x, np.ones(3, bool))
    assert r["n_pairs"] == 0 and r["n_dropped"] == 3 and np.isnan(r["pvalue"])
    with pytest.raises(ValueError, match="shape"):
        stats.wilcoxon_signed_rank(x, x[:2])


def test_cliffs_delta_matches_mann_whitney_u():
    rng = np.random.default_rng(4)
    x = rng.integers(0, 8, 25).astype(float)  # integers: many ties
    y = rng.integers(1, 9, 31).astype(float)
    u = sps.mannwhitneyu(x, y).statistic  # #(x > y) + 0.5 #(x == y)
    assert stats.cliffs_delta(x, y) == pytest.approx(2 * u / (x.size * y.size) - 1, abs=EXACT)
    assert stats.cliffs_delta([1.0, 2.0], [3.0, 4.0, np.nan]) == -1.0


def test_paired_superiority_hand_case():
    # pair 1: a better, pair 2: tie, pair 3: b better -> (1 + 0.5 + 0) / 3
    assert stats.paired_superiority([1, 2, 3], [2, 2, 1]) == pytest.approx(0.5, abs=EXACT)


def test_paired_difference_uses_common_random_numbers():
    # Both controllers see the same gusts: a large shared component cancels in a - b, so the
    # paired CI of the mean difference is far narrower than either marginal CI and still
    # covers the true difference -0.1 (a fails to do so with probability 5%; seed fixed).
    rng = np.random.default_rng(5)
    gust = rng.normal(0.0, 3.0, 200)
    a = 10.0 + gust + rng.normal(0.0, 0.1, 200)
    b = 10.1 + gust + rng.normal(0.0, 0.1, 200)
    fa = np.zeros(200, bool)
    fa[:4] = True
    r = stats.paired_difference(a, b, fa, np.isnan(b), seed=1)
    assert r["n_pairs"] == 196 and r["n_dropped"] == 4
    assert r["mean_diff"] == pytest.approx(np.mean(a[4:] - b[4:]), abs=EXACT)
    assert r["ci_low"] < -0.1 < r["ci_high"] < 0.0
    lo, hi = stats.bootstrap_ci(a[4:])
    assert r["ci_high"] - r["ci_low"] < 0.1 * (hi - lo)
    assert r["superiority"] > 0.7 and r["rank_biserial"] < -0.5 and r["d_z"] < -0.5
    assert r["pvalue"] < 1e-6


# ---------------------------------------------------------------- multiple comparisons


def test_holm_reference_example():
    # The worked example of the Holm-Bonferroni method (Wikipedia, "Holm-Bonferroni
    # method"): p = 0.01, 0.04, 0.03, 0.005; at alpha 0.05 H1 and H4 are rejected.
    adj = stats.holm([0.01, 0.04, 0.03, 0.005])
    np.testing.assert_allclose(adj, [0.03, 0.06, 0.06, 0.02], atol=EXACT)
    assert list(adj <= 0.05) == [True, False, False, True]
    out = stats.holm([0.2, np.nan, 0.01])  # NaN kept, m = 2
    assert np.isnan(out[1]) and out[0] == pytest.approx(0.2) and out[2] == pytest.approx(0.02)


def test_holm_equals_sequential_rejection():
    # Holm's procedure as published: walk the sorted p-values, reject while p_(i) <=
    # alpha / (m - i + 1), stop at the first acceptance. The adjusted p-values must reject
    # exactly that set, for every alpha.
    rng = np.random.default_rng(6)
    for _ in range(50):
        p = rng.uniform(0, 0.2, 12) ** 2
        adj = stats.holm(p)
        assert np.all(adj >= p - EXACT) and np.all(adj <= np.minimum(1, 12 * p) + EXACT)
        for alpha in (0.01, 0.05, 0.1):
            reject = np.zeros(12, bool)
            for i, idx in enumerate(np.argsort(p)):
                if p[idx] > alpha / (12 - i):
                    break
                reject[idx] = True
            np.testing.assert_array_equal(adj <= alpha, reject)


def test_friedman_matches_scipy_with_ties():
    rng = np.random.default_rng(7)
    v = rng.integers(0, 5, size=(4, 15)).astype(float)  # many within-block ties
    v[2] += 1.0
    r = stats.friedman(v)
    ref = sps.friedmanchisquare(*v)
    assert r["statistic"] == pytest.approx(ref.statistic, rel=EXACT)
    assert r["pvalue"] == pytest.approx(ref.pvalue, rel=EXACT)
    assert r["kendall_w"] == pytest.approx(ref.statistic / (15 * 3), rel=EXACT)
    np.testing.assert_allclose(r["mean_ranks"], sps.rankdata(v, axis=0).mean(axis=1))


def test_iman_davenport_equals_anova_on_ranks():
    # Iman and Davenport (1980): F_F is the two-way (treatment x block) ANOVA F statistic on
    # the within-block ranks. Computed here from the sums of squares, continuous data.
    rng = np.random.default_rng(8)
    k, n = 5, 20
    v = rng.normal(size=(k, n)) + np.linspace(0, 1, k)[:, None]
    r = stats.friedman(v)
    ranks = sps.rankdata(v, axis=0)
    grand = ranks.mean()
    ss_t = n * np.sum((ranks.mean(axis=1) - grand) ** 2)
    ss_b = k * np.sum((ranks.mean(axis=0) - grand) ** 2)  # zero: every block sums the same
    ss_e = np.sum((ranks - grand) ** 2) - ss_t - ss_b
    f = (ss_t / (k - 1)) / (ss_e / ((k - 1) * (n - 1)))
    assert r["iman_davenport_f"] == pytest.approx(f, rel=1e-9)
    assert r["iman_davenport_pvalue"] == pytest.approx(sps.f.sf(f, k - 1, (k - 1) * (n - 1)))


def test_block_ranks_failure_policies():
    v = np.array([[1.0, 5.0, 1.0], [2.0, np.nan, 3.0], [3.0, 4.0, 2.0]])
    f = np.zeros((3, 3), bool)
    f[2, 2] = True
    ranks, used = stats.block_ranks(v, f, on_failed="drop")
    assert list(used) == [True, False, False]
    np.testing.assert_array_equal(ranks[:, 0], [1, 2, 3])
    ranks, used = stats.block_ranks(v, f, on_failed="worst")
    assert used.all()
    np.testing.assert_array_equal(ranks, [[1, 2, 1], [2, 3, 2], [3, 1, 3]])
    both = np.array([[1.0], [np.nan], [np.nan]])
    np.testing.assert_array_equal(
        stats.block_ranks(both, on_failed="worst")[0][:, 0], [1, 2.5, 2.5]
    )
    with pytest.raises(ValueError, match="on_failed"):
        stats.block_ranks(v, on_failed="ignore")


# Demsar (2006), Table 5(a): critical values q_0.05 of the two-tailed Nemenyi test.
DEMSAR_Q05 = {2: 1.960, 3: 2.343, 4: 2.569, 5: 2.728, 6: 2.850, 7: 2.949, 8: 3.031,
              9: 3.102, 10: 3.164}  # fmt: skip


@pytest.mark.parametrize("k", sorted(DEMSAR_Q05))
def test_critical_difference_matches_demsar_table(k):
    n = 14
    cd = stats.critical_difference(k, n)
    # The table is the studentized range Q printed to 3 decimals, divided by sqrt(2) and
    # rounded again: up to 0.0005 / sqrt(2) + 0.0005 < 1e-3 off the exact quantile.
    assert cd / np.sqrt(k * (k + 1) / (6 * n)) == pytest.approx(DEMSAR_Q05[k], abs=1e-3)


def test_nemenyi_demsar_example_and_two_treatments():
    # Demsar (2006), worked example: four algorithms on 14 data sets, mean ranks as below; at 0.05
    # CD = 1.25 and no pair differs (largest gap 1.179), at 0.10 CD = 1.12 (printed to 2
    # decimals) and the 1.179 gap does.
    ranks = np.array([3.143, 2.000, 2.893, 1.964])
    r = stats.nemenyi(ranks, 14)
    assert r["cd"] == pytest.approx(1.25, abs=0.005)
    assert not r["different"].any() and np.all(r["pvalues"] > 0.05)
    r10 = stats.nemenyi(ranks, 14, level=0.90)
    assert r10["cd"] == pytest.approx(1.12, abs=0.005)
    assert r10["different"][0, 3] and r10["pvalues"][0, 3] < 0.10 < r10["pvalues"][1, 2]
    # k = 2: the range of two standard normals is sqrt(2)|Z|, so p = 2 (1 - Phi(z)).
    r2 = stats.nemenyi(np.array([1.2, 1.8]), 25)
    z = 0.6 / np.sqrt(2 * 3 / (6 * 25))
    assert r2["pvalues"][0, 1] == pytest.approx(2 * sps.norm.sf(z), rel=1e-6)


def test_compare_controllers_orders_clearly_separated_controllers():
    rng = np.random.default_rng(9)
    gust = rng.gamma(2.0, 1.0, 40)
    v = np.stack([gust * s + rng.normal(0, 0.05, 40) for s in (1.0, 1.3, 1.6)])
    f = np.zeros_like(v, bool)
    f[2, :6] = True  # the worst controller also fails on six gusts
    out = stats.compare_controllers(v, f, ["a", "b", "c"], n_boot=500)
    assert out["ranking"] == ["a", "b", "c"]
    assert out["friedman"]["n_dropped"] == 0 and out["friedman"]["pvalue"] < 1e-6
    pairs = {(p["a"], p["b"]): p for p in out["pairs"]}
    assert set(pairs) == {("a", "b"), ("a", "c"), ("b", "c")}
    assert pairs[("a", "c")]["n_dropped"] == 6 and pairs[("a", "b")]["n_dropped"] == 0
    assert pairs[("a", "c")]["failures_b_only"] == 6
    for p in out["pairs"]:
        assert p["p_holm"] >= p["pvalue"] and p["p_holm"] < 1e-3 and p["mean_diff"] < 0
    assert out["failures"]["c"]["k"] == 6 and out["failures"]["a"]["k"] == 0


# ------------------------------------------------------------------- ranking stability


def test_kendall_w_equals_friedman_over_conditions():
    rng = np.random.default_rng(10)
    s = rng.integers(0, 4, size=(6, 5)).astype(float)  # 6 conditions ranking 5 items, ties
    r = stats.kendall_w(s)
    ref = sps.friedmanchisquare(*s.T)
    assert r["w"] == pytest.approx(ref.statistic / (6 * 4), rel=EXACT)
    assert r["pvalue"] == pytest.approx(ref.pvalue, rel=EXACT)
    same = np.tile([3.0, 1.0, 2.0, 5.0], (4, 1))
    assert stats.kendall_w(same)["w"] == pytest.approx(1.0, abs=EXACT)
    assert stats.kendall_w(np.array([[1.0, 2, 3], [3, 2, 1]]))["w"] == pytest.approx(0.0)


def test_ranking_stability_hand_case():
    s = np.array([[1.0, 2.0, 3.0], [1.5, 2.5, 3.5], [2.0, 1.0, 3.0]])
    r = stats.ranking_stability(s, ["pd", "pid", "smc"], ["weak", "mid", "strong"])
    assert r["best"] == {"weak": "pd", "mid": "pd", "strong": "pid"}
    assert r["consensus"] == ["pd", "pid", "smc"]
    assert r["top_agreement"] == pytest.approx(2 / 3)
    # Kendall tau of rankings (1,2,3) vs (2,1,3) is 1/3; two of three pairs are identical.
    assert r["mean_tau"] == pytest.approx((1 + 1 / 3 + 1 / 3) / 3)
    taus = [sps.kendalltau(x, y).statistic for x, y in itertools.combinations(r["ranks"], 2)]
    assert r["mean_tau"] == pytest.approx(np.mean(taus))


def test_ranking_stability_tau_matrix_is_symmetric_with_unit_diagonal():
    s = np.random.default_rng(11).normal(size=(4, 6))
    tau = stats.ranking_stability(s)["tau"]
    np.testing.assert_allclose(tau, tau.T)
    np.testing.assert_allclose(np.diag(tau), 1.0)
    assert tau[0, 1] == pytest.approx(sps.kendalltau(s[0], s[1]).statistic)


def test_compare_controllers_flags_deterministic_cells():
    v = np.tile([[1.0], [2.0], [3.0]], (1, 8))  # zero gust: every realisation the same flight
    out = stats.compare_controllers(v, names=["a", "b", "c"], n_boot=100)
    assert out["deterministic"]
    assert not stats.compare_controllers(v + np.arange(8) * [[0], [0], [1e-3]])["deterministic"]


# ------------------------------------------------------------------- tolerance envelope


@pytest.mark.parametrize("p", [0.5, 0.8, 0.9, 0.95, 0.99])
def test_min_realisations_is_the_smallest_n_with_wilson_bound(p):
    n = stats.min_realisations(p)
    assert stats.wilson_interval(n, n)[0] >= p - EXACT
    assert stats.wilson_interval(n - 1, n - 1)[0] < p
    if p == 0.95:
        assert n == 73  # 0.95 * 1.96^2 / 0.05 = 72.99


def test_tolerance_limit_matches_sweep_envelope():
    xr = pytest.importorskip("xarray")
    from coaxjax.sweep import tolerance_envelope

    rng = np.random.default_rng(12)
    x = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    n = 100
    v = rng.exponential(1.0, size=(2, 5, 1, n)) * (0.2 + x[None, :, None, None])
    v[1, 2, 0, :3] = np.nan  # failed realisations count as exceeding
    dims = ("controller", "intensity", "gain_set", "realisation")
    coords = {"controller": ["a", "b"], "intensity": x, "gain_set": ["g"]}
    ds = xr.Dataset({"m": (dims, v)}, coords=coords)
    env = tolerance_envelope(ds, "m", 1.0, 0.8)
    for i, c in enumerate(["a", "b"]):
        r = stats.tolerance_limit(x, v[i, :, 0], np.isnan(v[i, :, 0]), threshold=1.0,
                                  probability=0.8)  # fmt: skip
        assert r["point"] == env[c]["g"]
        np.testing.assert_allclose(r["rate"], np.mean(v[i, :, 0] <= 1.0, axis=-1))
        assert np.all(r["ci_low"] <= r["rate"]) and np.all(r["rate"] <= r["ci_high"])
        order = [-1.0 if e is None else e for e in (r["lower"], r["point"], r["upper"])]
        assert order == sorted(order)


def test_tolerance_limit_small_sample_cannot_demonstrate_probability():
    # 8 successes out of 8: the point estimate passes 95%, the Wilson lower bound (0.68) not.
    r = stats.tolerance_limit([1.0, 2.0], np.zeros((2, 8)), threshold=1.0, probability=0.95)
    assert r["point"] == 2.0 and r["lower"] is None and r["upper"] == 2.0


def test_failure_onset_interval_covers_a_known_onset():
    """failure_onset on a synthetic failure curve with a known onset (P(failure) =
    logistic((x - 1.3) / 0.08): the largest grid intensity with P <= 1 % is 0.9 m/s): its
    [lower, upper] covers it in >= 95 % of 400 studies of 1000 realisations per intensity (up
    to binomial noise, >= 93 %), and the point estimate is that intensity most of the time."""
    from coaxjax.stats import failure_onset

    rng = np.random.default_rng(1)
    x = np.array([0.0, 0.25, 0.5, 0.77, 0.9, 1.0, 1.1, 1.2, 1.35, 1.54, 1.9, 2.31])
    p = 1.0 / (1.0 + np.exp(-(x - 1.3) / 0.08))
    truth = x[p <= 0.01].max()
    hits = points = 0
    for _ in range(400):
        o = failure_onset(x, rng.random((x.size, 1000)) < p[:, None])
        lo = -1.0 if o["lower"] is None else o["lower"]
        hits += lo <= truth <= o["upper"]
        points += o["intensity"] == truth
        assert not o["at_least"] and not o["at_most"]
    assert hits / 400 >= 0.93 and points / 400 > 0.5, (hits, points)
    # grid edges: nothing fails -> at least the top; everything fails -> below the grid
    none = failure_onset(x, np.zeros((x.size, 1000), bool))
    assert none["at_least"] and none["intensity"] == none["upper"] == 2.31
    assert none["lower"] == 2.31  # 0 of 1000 demonstrates P <= 1 % at 95 %
    every = failure_onset(x, np.ones((x.size, 1000), bool))
    assert every["at_most"] and every["intensity"] is None
