"""The paper's findings (its section 5 and conclusions), decided on paired Monte Carlo data.

A finding says that some laws (the `winners`) have the smallest (or largest) value of one metric
among the seven. On n gust realisations shared by every law (common random numbers), it is
decided by (docs/statistics.md "Findings"):
  1. the Friedman test over the seven (blocks = realisations, `coaxjax.stats.friedman`, blocks
     with a failure dropped); without a significant Friedman test no pair is tested;
  2. the Wilcoxon signed-rank test of every pair the claim needs (each winner against each
     other law, d = winner - other, one-sided in the claimed direction: "less" for smallest,
     "greater" for largest; `coaxjax.stats.wilcoxon_signed_rank`), Holm-corrected over those
     pairs (`coaxjax.stats.holm`);
  3. the claim holds when the Friedman p and every Holm-adjusted pair p are below alpha = 0.05.
The finding's p_value is the largest Holm-adjusted p of its pairs (the claim is as strong as its
weakest pair; the Friedman p where that is larger), effect_size the rank-biserial r of that
weakest pair, ci the bootstrap 95 % CI of its mean paired difference (winner - other).

`render_findings_markdown` turns the list into the text README.md quotes (`coaxjax paper`
writes it as findings.md; `coaxjax paper --into FILE.md` puts it into FILE's generated blocks,
coaxjax/report.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from coaxjax import stats

ALPHA = 0.05
# a law failing in more than this fraction of the realisations leaves a finding's comparison
MAX_FAILURE_RATE = 0.5


class Finding(NamedTuple):
    """One claim of the paper: `winners` have the `direction` ("smallest"/"largest") `metric`."""

    claim: str
    metric: str
    winners: tuple[str, ...]
    direction: str


# The paper's findings (section 5, conclusions; Tables 1-2).
PAPER_FINDINGS = (
    Finding("smallest roll error: adaptive backstepping", "l2_error_roll",
            ("adaptive_backstepping",), "smallest"),
    Finding("smallest pitch error: adaptive backstepping", "l2_error_pitch",
            ("adaptive_backstepping",), "smallest"),
    Finding("largest roll effort: first-order sliding mode", "l2_effort_roll", ("smc",),
            "largest"),
    Finding("largest pitch effort: first-order sliding mode", "l2_effort_pitch", ("smc",),
            "largest"),
    Finding("smallest roll effort: PD and PID", "l2_effort_roll", ("pd", "pid"), "smallest"),
    Finding("smallest pitch effort: PID", "l2_effort_pitch", ("pid",), "smallest"),
    Finding("largest roll error: second-order sliding mode", "l2_error_roll", ("smc2",),
            "largest"),
    Finding("largest pitch error: PD", "l2_error_pitch", ("pd",), "largest"),
    # Figure 2 and section 4.1: the sliding modes and backstepping "have presented a better
    # performance than PD, PID, and the nested saturation control in the presence of
    # disturbances" (roll): each of the four beats each of the three
    Finding("Figure 2: sliding modes and adaptive backstepping track roll better than PD, PID "
            "and nested saturation", "l2_error_roll",
            ("smc", "smc2", "hosm", "adaptive_backstepping"), "smallest"),
)  # fmt: skip


def also_decided_on(metric: str, estimated: bool) -> tuple[str, ...]:
    """The metrics a finding on `metric` is decided on besides it (docs/statistics.md): an
    effort claim also on the dynamic effort (the torque about its mean: the trim against the
    mean wind is the same for every law that flies), an error claim on a loop with an
    estimator also on the control error (the law's tracking of the estimate it sees)."""
    axis = metric.rsplit("_", 1)[1]
    if metric.startswith("l2_effort_"):
        return (f"dynamic_effort_{axis}",)
    if metric.startswith("l2_error_") and estimated:
        return (f"control_error_{axis}",)
    return ()


def _nan_to_none(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def decide_finding(
    finding: Finding,
    values: Mapping[str, np.ndarray],
    failed: Mapping[str, np.ndarray] | None = None,
    *,
    alpha: float = ALPHA,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, Any]:
    """Decide one finding on paired data.

    values: law -> (n,) metric values on the same n realisations (every law of the comparison,
    winners included); failed: law -> (n,) bool (NaN values count as failed too).
    Returns {claim, metric, winners, direction, holds, p_value, effect_size, ci, friedman_p,
    ours (the laws ranked best by mean rank, as many as the winners), weakest_pair, pairs,
    excluded (law -> failure rate, for laws failing in more than MAX_FAILURE_RATE)}.
    """
    if finding.direction not in ("smallest", "largest"):
        raise ValueError(f"direction must be 'smallest' or 'largest', not {finding.direction!r}")
    names = list(values)
    missing = [w for w in finding.winners if w not in values]
    if missing:
        raise ValueError(f"finding {finding.claim!r}: no values for {missing}")
    v = np.stack([np.asarray(values[n], float).ravel() for n in names])
    bad = stats.failure_mask(v, None if failed is None else np.stack(
        [np.asarray(failed[n], bool).ravel() for n in names]))  # fmt: skip
    # A law that fails in most realisations has no value to rank there, and dropping every
    # block it failed in would drop (nearly) all blocks of the others: such a law leaves the
    # comparison (listed in `excluded`, with its failure rate); a claim whose winner is
    # excluded does not hold.
    rate = bad.mean(axis=1)
    excluded = {n: float(r) for n, r in zip(names, rate, strict=True) if r > MAX_FAILURE_RATE}
    keep = [i for i, n in enumerate(names) if n not in excluded]
    names, v, bad = [names[i] for i in keep], v[keep], bad[keep]
    winner_out = any(w in excluded for w in finding.winners)
    sgn = 1.0 if finding.direction == "smallest" else -1.0
    fr = stats.friedman(sgn * v, bad, on_failed="drop")
    ranks = np.asarray(fr["mean_ranks"], float)
    order = np.argsort(ranks, kind="stable")  # no usable block: every rank NaN, no ours
    ours = [names[i] for i in order[: len(finding.winners)] if np.isfinite(ranks[i])]
    pairs = []
    for w in () if winner_out else finding.winners:
        i = names.index(w)
        for j, other in enumerate(names):
            if other in finding.winners:
                continue
            r = stats.paired_difference(v[i], v[j], bad[i], bad[j], n_boot=n_boot, seed=seed)
            side = "less" if finding.direction == "smallest" else "greater"
            p = stats.wilcoxon_signed_rank(v[i], v[j], bad[i], bad[j], alternative=side)["pvalue"]
            pairs.append({"winner": w, "other": other, "p": p,
                          "rank_biserial": r["rank_biserial"], "mean_diff": r["mean_diff"],
                          "ci": [r["ci_low"], r["ci_high"]], "n_pairs": r["n_pairs"]})  # fmt: skip
    adj = stats.holm([p["p"] for p in pairs])
    for p, a in zip(pairs, adj, strict=True):
        p["p_holm"] = float(a)
    friedman_p = float(fr["pvalue"])
    if pairs:
        k = int(np.nanargmax([np.inf if not np.isfinite(p["p_holm"]) else p["p_holm"]
                              for p in pairs]))  # fmt: skip
        weakest = pairs[k]
        significant = all(p["p_holm"] < alpha for p in pairs)
    else:
        weakest, significant = None, False
    holds = bool(np.isfinite(friedman_p) and friedman_p < alpha and significant)
    p_value = float("nan") if weakest is None else max(friedman_p, weakest["p_holm"])
    return {
        "claim": finding.claim,
        "metric": finding.metric,
        "winners": list(finding.winners),
        "direction": finding.direction,
        "holds": holds,
        "p_value": _nan_to_none(p_value),
        "effect_size": None if weakest is None else _nan_to_none(weakest["rank_biserial"]),
        "ci": None if weakest is None else [_nan_to_none(c) for c in weakest["ci"]],
        "friedman_p": _nan_to_none(friedman_p),
        "ours": ours,
        "weakest_pair": None if weakest is None else [weakest["winner"], weakest["other"]],
        "pairs": [p | {"ci": [_nan_to_none(c) for c in p["ci"]]} for p in pairs],
        "excluded": excluded,
    }


def decide_findings(
    values: Mapping[str, Mapping[str, np.ndarray]],
    findings: Sequence[Finding] = PAPER_FINDINGS,
    estimated: bool = False,
    **kwargs: Any,
) -> list[dict[str, Any]]:
    """Every finding on `values[law][metric]` ((n,) arrays; `values[law]["failed"]` the failure
    flags). Returns one record per finding (see :func:`decide_finding`), with `finding` = claim
    (the key the notebooks read) and `also`: the same claim decided on each metric of
    `also_decided_on(metric, estimated)` (records of decide_finding, where values has it)."""
    out = []
    fail = {law: m["failed"] for law, m in values.items() if "failed" in m}
    for f in findings:
        vals = {law: m[f.metric] for law, m in values.items()}
        r = decide_finding(f, vals, fail or None, **kwargs)
        also = []
        for metric in also_decided_on(f.metric, estimated):
            if all(metric in m for m in values.values()):
                alt = f._replace(metric=metric)
                also.append(decide_finding(alt, {law: m[metric] for law, m in values.items()},
                                           fail or None, **kwargs))  # fmt: skip
        out.append({"finding": f.claim} | r | {"also": also})
    return out


def _fmt(x: float | None, spec: str = ".3g") -> str:
    return "n/a" if x is None else format(x, spec)


def _p(x: float | None) -> str:
    if x is None:
        return "n/a"
    return "< 1e-300" if x == 0.0 else f"{x:.2g}"


def render_findings_markdown(
    findings: Sequence[Mapping[str, Any]],
    labels: Mapping[str, str] | None = None,
    units: Mapping[str, str] | None = None,
    scale: Mapping[str, float] | None = None,
    n: int | None = None,
) -> str:
    """The findings as a markdown list, one item per finding: claim, holds or not, the Friedman
    p, the weakest needed pair with its Holm-adjusted p (the finding's p_value), rank-biserial
    effect size and bootstrap CI of the paired mean difference. labels: law -> display name;
    units / scale: metric -> unit label and factor for the CI (e.g. N m -> mN m: 1e3)."""
    labels, units, scale = labels or {}, units or {}, scale or {}
    lines = []
    if n is not None:
        lines.append(
            f"Decided on {n} paired gust realisations: Friedman over the seven, then "
            f"Holm-corrected Wilcoxon signed-rank for the pairs each claim needs (alpha = "
            f"{ALPHA}); effect size: matched-pairs rank-biserial r of the weakest pair "
            "(-1: lower on every gust); CI: bootstrap 95 % of its mean paired difference.\n"
        )
    for f in findings:
        verdict = "holds" if f["holds"] else "does not hold"
        ours = " and ".join(labels.get(o, o) for o in f["ours"])
        text = f"* **{f['claim']}: {verdict}** (ours: {ours}; Friedman p = {_p(f['friedman_p'])}"
        if f.get("weakest_pair"):
            a, b = f["weakest_pair"]
            k = scale.get(f["metric"], 1.0)
            lo, hi = (None if c is None else c * k for c in f["ci"])
            unit = units.get(f["metric"], "")
            text += (
                f"; weakest pair {labels.get(a, a)} - {labels.get(b, b)}: Holm p = "
                f"{_p(f['p_value'])}, r = {_fmt(f['effect_size'], '+.2f')}, mean difference "
                f"95 % CI [{_fmt(lo)}, {_fmt(hi)}] {unit}".rstrip()
            )
        if f.get("excluded"):
            text += "; left out, failed in most realisations: " + ", ".join(
                f"{labels.get(n, n)} ({100 * r:.0f} %)" for n, r in f["excluded"].items()
            )
        for a in f.get("also", ()):  # the same claim on the dynamic effort / control error
            verdict = "holds" if a["holds"] else "does not hold"
            ours = " and ".join(labels.get(o, o) for o in a["ours"])
            text += (f"; on {a['metric']}: {verdict} (ours: {ours}; Holm p = "
                     f"{_p(a['p_value'])}, r = {_fmt(a['effect_size'], '+.2f')})")  # fmt: skip
        lines.append(text + ")")
    return "\n".join(lines) + "\n"
