"""coaxjax.findings on synthetic paired data with a known answer.

With n = 10 realisations on which the winner is lower than every other law with distinct |d|,
the one-sided exact Wilcoxon p of each pair is 2^-10 (only the all-negative sign pattern is as
extreme: scipy's exact null distribution), Holm over m pairs gives m 2^-10 for every pair, and
the matched-pairs rank-biserial r is exactly -1. The other laws keep a fixed order on every
gust, so Friedman's chi-square is n (k - 1) (perfect agreement) and its p is far below those.
"""

import numpy as np
import pytest

from coaxjax.findings import (
    PAPER_FINDINGS,
    Finding,
    decide_finding,
    decide_findings,
    render_findings_markdown,
)

LAWS = ["pd", "pid", "nested_saturation", "smc", "smc2", "hosm", "adaptive_backstepping"]
N = 10


def _ordered(order: list[str], n: int = N, seed: int = 0) -> dict[str, np.ndarray]:
    """law -> (n,) values: order[0] lowest on every realisation, distinct gaps."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(5.0, 6.0, n)
    gaps = np.arange(1, n + 1) * 0.01  # distinct |d| per realisation: no ties in the ranks
    return {law: base + rank * gaps for rank, law in enumerate(order)}


def test_known_answer_single_winner():
    order = ["adaptive_backstepping", "pid", "hosm", "smc", "smc2", "nested_saturation", "pd"]
    f = Finding("smallest roll error: adaptive backstepping", "m", ("adaptive_backstepping",),
                "smallest")  # fmt: skip
    r = decide_finding(f, _ordered(order))
    assert r["holds"] is True
    assert r["p_value"] == pytest.approx(6 * 2.0**-N, rel=1e-12)
    assert r["effect_size"] == -1.0
    assert r["friedman_p"] < 1e-8
    assert r["ours"] == ["adaptive_backstepping"]
    # weakest pair: all Holm p equal, the first tested; its CI lies below 0 (winner lower)
    assert r["ci"][1] < 0
    assert len(r["pairs"]) == 6


def test_two_winners_need_ten_pairs():
    order = ["pid", "pd", "hosm", "smc", "smc2", "nested_saturation", "adaptive_backstepping"]
    f = Finding("smallest roll effort: PD and PID", "m", ("pd", "pid"), "smallest")
    r = decide_finding(f, _ordered(order))
    assert r["holds"] and len(r["pairs"]) == 10
    assert r["p_value"] == pytest.approx(10 * 2.0**-N, rel=1e-12)


def test_largest_and_wrong_winner():
    order = ["pd", "pid", "nested_saturation", "hosm", "smc2", "adaptive_backstepping", "smc"]
    vals = _ordered(order)
    big = Finding("largest effort: smc", "m", ("smc",), "largest")
    r = decide_finding(big, vals)
    assert r["holds"] and r["effect_size"] == 1.0
    assert r["p_value"] == pytest.approx(6 * 2.0**-N, rel=1e-12)
    wrong = Finding("largest effort: smc2", "m", ("smc2",), "largest")
    r = decide_finding(wrong, vals)
    assert not r["holds"] and r["ours"] == ["smc"]
    # smc2 is below smc and backstepping on every gust: those one-sided "greater" p are
    # exactly 1 (Holm keeps 1), and the weakest pair is one of them
    assert r["weakest_pair"][1] in ("smc", "adaptive_backstepping") and r["p_value"] == 1.0


def test_no_difference_does_not_hold():
    """Same distribution for every law (independent noise): no finding may hold; a test that
    rejected here more than about alpha of the time would be wrong, one draw must not."""
    rng = np.random.default_rng(1)
    vals = {law: rng.normal(1.0, 0.1, 200) for law in LAWS}
    r = decide_finding(PAPER_FINDINGS[0]._replace(metric="m"), vals)
    assert not r["holds"] and r["p_value"] > 0.05


def test_failed_realisations_are_dropped():
    order = ["adaptive_backstepping", "pid", "hosm", "smc", "smc2", "nested_saturation", "pd"]
    vals = _ordered(order, n=N + 3)
    failed = {law: np.zeros(N + 3, bool) for law in LAWS}
    failed["pd"][:3] = True  # pd's first 3 fail: those blocks/pairs are dropped
    vals["pd"][:3] = np.nan
    r = decide_finding(PAPER_FINDINGS[0]._replace(metric="m"), vals, failed)
    pd_pair = next(p for p in r["pairs"] if p["other"] == "pd")
    assert pd_pair["n_pairs"] == N and r["holds"]


def test_decide_findings_and_markdown():
    order = ["adaptive_backstepping", "pid", "pd", "hosm", "nested_saturation", "smc2", "smc"]
    vals = _ordered(order)
    metrics = ("l2_error_roll", "l2_error_pitch", "l2_effort_roll", "l2_effort_pitch")
    values = {law: dict.fromkeys(metrics, vals[law]) | {"failed": np.zeros(N, bool)}
              for law in LAWS}  # fmt: skip
    out = decide_findings(values)
    assert [f["finding"] for f in out] == [f.claim for f in PAPER_FINDINGS]
    holds = [f["holds"] for f in out]
    # backstepping lowest: both error findings hold; smc highest: both largest-effort hold;
    # PD and PID are 2nd and 3rd after backstepping: "smallest effort PD and PID" and "PID"
    # do not hold
    # the paper's largest errors (2-SMC roll, PD pitch) and Figure 2's four nonlinear laws
    # beating PD, PID and nested saturation: smc is the largest, PID and PD beat hosm
    assert holds == [True, True, True, True, False, False, False, False, False]
    assert all(f["also"] == [] for f in out)  # no dynamic effort or control error given
    md = render_findings_markdown(out, labels={"adaptive_backstepping": "Adaptive backstepping"},
                                  n=N)  # fmt: skip
    assert md.count("\n* **") == 9
    assert "**smallest roll error: adaptive backstepping: holds**" in md
    assert "**smallest pitch effort: PID: does not hold**" in md
    assert f"Holm p = {6 * 2.0**-N:.2g}" in md
    for f in out:
        assert set(f) >= {"claim", "holds", "p_value", "effect_size", "ci"}


def test_law_failing_in_most_realisations_leaves_the_comparison():
    # hosm fails on every gust (NaN metrics): the six others are still decided on all blocks
    order = ["adaptive_backstepping", "pid", "hosm", "smc", "smc2", "nested_saturation", "pd"]
    vals = _ordered(order)
    vals["hosm"] = np.full(N, np.nan)
    f = Finding("smallest roll error: adaptive backstepping", "m", ("adaptive_backstepping",),
                "smallest")  # fmt: skip
    r = decide_finding(f, vals)
    assert r["excluded"] == {"hosm": 1.0}
    assert r["holds"] is True and r["ours"] == ["adaptive_backstepping"]
    assert len(r["pairs"]) == 5  # against the five laws left
    assert r["p_value"] == pytest.approx(5 * 2.0**-N, rel=1e-12)
    assert "left out, failed in most realisations: hosm (100 %)" in render_findings_markdown([r])
    # a claim whose winner is the excluded law does not hold, and no pair is tested for it
    g = Finding("smallest roll error: hosm", "m", ("hosm",), "smallest")
    r = decide_finding(g, vals)
    assert r["holds"] is False and r["pairs"] == [] and r["ours"] == ["adaptive_backstepping"]


def test_claims_are_also_decided_on_the_dynamic_effort_and_the_control_error():
    """An effort claim is decided on the dynamic effort too, an error claim on a loop with an
    estimator on the control error too (`also_decided_on`), each with its own verdict."""
    from coaxjax.findings import also_decided_on

    assert also_decided_on("l2_effort_roll", False) == ("dynamic_effort_roll",)
    assert also_decided_on("l2_error_pitch", False) == ()
    assert also_decided_on("l2_error_pitch", True) == ("control_error_pitch",)
    up = _ordered(["adaptive_backstepping", "pid", "pd", "hosm", "nested_saturation", "smc2",
                   "smc"])  # fmt: skip
    down = _ordered(["smc", "smc2", "nested_saturation", "hosm", "pd", "pid",
                     "adaptive_backstepping"])  # fmt: skip
    values = {law: {"l2_error_roll": up[law], "l2_error_pitch": up[law], "l2_effort_roll": up[law],
                    "l2_effort_pitch": up[law], "dynamic_effort_roll": down[law],
                    "dynamic_effort_pitch": down[law], "control_error_roll": down[law],
                    "control_error_pitch": down[law], "failed": np.zeros(N, bool)}
              for law in LAWS}  # fmt: skip
    out = {f["finding"]: f for f in decide_findings(values, estimated=True)}
    big = out["largest roll effort: first-order sliding mode"]
    assert big["holds"] and [a["metric"] for a in big["also"]] == ["dynamic_effort_roll"]
    assert not big["also"][0]["holds"] and big["also"][0]["ours"] == ["adaptive_backstepping"]
    err = out["smallest roll error: adaptive backstepping"]
    assert err["holds"] and err["also"][0]["metric"] == "control_error_roll"
    assert not err["also"][0]["holds"]
    md = render_findings_markdown(list(out.values()))
    assert "; on dynamic_effort_roll: does not hold (ours: adaptive_backstepping" in md
    assert "; on control_error_pitch: does not hold" in md
