"""`coaxjax rare-event` and `coaxjax envelope` on a small closed-loop case (paper scenario, PD,
0.5 s flights at the light intensity): subset simulation agrees with crude Monte Carlo, the saved
event realisations replay as events, and the envelope search agrees with a fine intensity grid
on the same realisations (common random numbers)."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from coaxjax.cli import main
from coaxjax.config import lane_winds
from coaxjax.envelope import envelope_from_tolerated, quantile_ci
from coaxjax.rare_study import (
    crude_monte_carlo,
    event_score,
    parse_event,
    parse_limit,
    replay_events,
    study_scenario,
)
from coaxjax.rollout import make_batch_rollout, realisation_keys
from coaxjax.simulate import resolve_gains

# a 2 % event: the 98th percentile of PD's max roll error in 0.5 s flights (probed, 4096 flights)
EVENT = "max_error_roll > 5.4"
SMALL = ["--controller", "pd", "--duration", "0.5", "--burn-in", "0"]


@pytest.fixture(scope="module")
def rare_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rare")
    argv = ["rare-event", *SMALL, "--intensity", "light", "--event", EVENT, "--seed", "4",
            "--samples-per-level", "500", "--budget", "3000", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    return out, argv


def test_subset_agrees_with_crude_monte_carlo(rare_run):
    out, _ = rare_run
    s = json.loads((out / "summary.json").read_text())
    r = s["controllers"]["pd"]
    for key in ("probability", "cov", "ci", "simulations", "method", "event"):
        assert key in r
    assert r["method"] == "subset" and r["event"] == EVENT and r["converged"]
    sc = study_scenario("paper", "light", 0.5, 0.0)
    gains = resolve_gains(["pd"], sc.gains, sc)["pd"]
    ev = parse_event([EVENT], sc)
    mc = crude_monte_carlo(sc, "pd", gains, sc.intensity, 9, ev, 16384)  # independent seed
    sd_mc = math.sqrt(mc["probability"] * (1 - mc["probability"]) / mc["simulations"])
    sd_ss = r["probability"] * r["cov"]
    assert 5e-3 < mc["probability"] < 5e-2  # the case is what it claims to be
    # two independent estimates: within 3 combined standard deviations (fixed seeds)
    assert abs(r["probability"] - mc["probability"]) < 3 * math.hypot(sd_mc, sd_ss), (r, mc)
    assert r["ci"][0] < mc["ci"][1] and mc["ci"][0] < r["ci"][1]  # the two CIs overlap


def test_saved_events_replay_as_events(rare_run):
    out, _ = rare_run
    m = replay_events(out, "pd")
    y = event_score(m, "max_error_roll")
    saved = np.load(out / "pd" / "events.npz")
    assert len(y) == len(saved["score"]) > 0
    np.testing.assert_array_equal(y, saved["score"])  # the same loop on the same inputs
    assert np.all(y > 5.4)


def test_resume_keeps_a_finished_controller_and_refuses_other_settings(rare_run, capsys):
    out, argv = rare_run
    before = (out / "pd" / "result.json").read_text()
    assert main([*argv, "--resume"]) == 0
    assert (out / "pd" / "result.json").read_text() == before
    assert main(argv) == 2  # holds a run
    assert "--resume" in capsys.readouterr().err
    other = [a if a != "3000" else "4000" for a in argv]
    assert main([*other, "--resume"]) == 2
    assert "other settings" in capsys.readouterr().err


def test_a_damaged_controller_file_is_computed_again_with_a_warning(rare_run, tmp_path):
    """The unit of a rare-event run is a controller: its files are listed in DIR/run.json with
    their sha256, and --resume computes again (the same numbers) one whose file changed."""
    import shutil

    ref, argv = rare_run
    out = tmp_path / "copy"
    shutil.copytree(ref, out)
    unit = json.loads((out / "run.json").read_text())["units"]["pd"]
    assert sorted(unit["files"]) == ["pd/events.npz", "pd/result.json"]
    events = out / "pd" / "events.npz"
    events.write_bytes(events.read_bytes()[:100])  # truncated
    args = [a if a != str(ref) else str(out) for a in argv]
    assert main([*args, "--resume"]) == 0
    s = json.loads((out / "summary.json").read_text())
    (warning,) = s["warnings"]
    assert str(events) in warning and "pd computed again" in warning
    before = json.loads((ref / "summary.json").read_text())["controllers"]["pd"]
    assert s["controllers"]["pd"]["probability"] == before["probability"]
    assert (out / "pd" / "events.npz").read_bytes() == (ref / "pd" / "events.npz").read_bytes()


@pytest.mark.parametrize(
    "event,fragment",
    [("max_error_roll >= 3", "not 'METRIC > VALUE'"), ("speed > 3", "unknown metric"),
     ("max_error_roll > x", "not a number")],
)  # fmt: skip
def test_bad_events_exit_2(event, fragment, tmp_path, capsys):
    argv = ["rare-event", *SMALL, "--intensity", "light", "--event", event, "--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--event" in err[0] and fragment in err[0], err


def test_bad_rare_event_flags_exit_2(tmp_path, capsys):
    base = ["rare-event", *SMALL, "--event", EVENT, "--out", str(tmp_path)]
    light = ["--intensity", "light"]
    for extra, fragment in [(["--intensity", "31"], "--intensity"),
                            ([*light, "--samples-per-level", "25"], "multiple"),
                            ([*light, "--budget", "100"], "--budget"),
                            ([*light, "--method", "mcmc"], "--method")]:  # fmt: skip
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and fragment in err[0], err
    assert not (tmp_path / "summary.json").exists()


def test_order_statistic_ci_covers_a_known_quantile():
    """The envelope's CI is the distribution-free CI of a quantile: over 400 samples of 200
    uniforms its coverage of the 0.1 quantile is >= 95 % (up to binomial noise: >= 92 %)."""
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(400):
        s = np.sort(rng.random(200))
        lo, hi = quantile_ci(s, 0.1)
        hits += s[lo - 1] <= 0.1 <= s[hi - 1]
    assert hits >= 0.92 * 400, hits
    env = envelope_from_tolerated(np.arange(1.0, 11.0), 0.9, high=10.0)
    assert env.tolerated_intensity == 2.0  # 9 of the 10 tolerate 2; only 8 tolerate 3
    assert not env.at_least
    assert envelope_from_tolerated(np.full(10, 10.0), 0.9, high=10.0).at_least


def test_envelope_search_agrees_with_a_fine_grid(tmp_path):
    """The search's answer on 256 realisations vs the largest point of a 0.02 m/s grid at which
    P(max_error_roll <= 4.1 deg) >= 0.9 on the same realisations, each grid point in its own
    wind: they differ by at most one grid step (the search resolves its top / 2^10 m/s)."""
    n, q, limit = 256, 0.9, 4.1
    argv = ["envelope", *SMALL, "--limit", f"max_error_roll <= {limit}", "--probability",
            str(q), "--realisations", str(n), "--steps", "10", "--seed", "2", "--out",
            str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    r = json.loads((tmp_path / "summary.json").read_text())["controllers"]["pd"]
    assert {"tolerated_intensity", "ci"} <= set(r)
    high = r["search_high"]
    sc = study_scenario("paper", None, 0.5, 0.0)
    gains = resolve_gains(["pd"], sc.gains, sc)["pd"]
    keys = realisation_keys(2, 0, np.arange(n))
    grid = np.arange(0.0, min(high, 2.0), 0.02)  # the answer lies far below 2 m/s
    batch = jax.jit(make_batch_rollout(sc, "pd", winds=lane_winds(sc, grid, "test", "grid")))
    frac = np.array([np.mean(event_score(batch(gains, keys, np.full(n, x, np.float32),
                                               wind_index=np.full(n, j, np.int32)),
                                         "max_error_roll") <= limit)
                     for j, x in enumerate(grid)])  # fmt: skip
    ok = frac >= q
    assert ok[0] and not ok[-1]  # the answer lies inside the grid
    grid_answer = grid[np.argmin(ok) - 1]  # the last point before the first miss
    assert abs(r["tolerated_intensity"] - grid_answer) <= 0.02 + high / 2**10, (r, grid_answer)
    assert r["ci"][0] <= r["tolerated_intensity"] <= r["ci"][1] and not r["at_least"]


def test_untrustworthy_estimates_are_flagged():
    from coaxjax.rare_study import estimate_warnings

    per = {"pd": {"effective_sample_size": 2.5, "converged": True},
           "smc": {"converged": False, "levels": [{}, {}], "probability": 1e-2},
           "pid": {"effective_sample_size": 400.0, "converged": True},
           "hosm": {"converged": False, "stalled": True, "probability": 0.02,
                    "levels": [{"threshold": 0.5}, {"threshold": 0.75}]}}  # fmt: skip
    w = estimate_warnings(per, (201, 5))
    assert len(w) == 3 and w[0].startswith("pd: cross-entropy") and "1005-dimensional" in w[0]
    assert w[1].startswith("smc: the budget ran out")
    # a stalled run (rare_event.subset_simulation: no sample above a level) is not told to
    # raise the budget
    assert w[2].startswith("hosm: no sample above level 1 (every one at 0.75")
    assert "upper estimate" in w[2] and "more --budget does not lower" in w[2]


def test_failed_event_is_graded_by_the_failure_limit():
    sc = study_scenario("paper", "light", 0.5, 0.0)
    assert parse_event(["failed"], sc) == ("max_position_error", sc.max_position_error, "failed",
                                           1.0)  # fmt: skip
    both = parse_event([EVENT, "failed"], sc)
    assert both.metric == "max_error_roll" and both.text == EVENT + " or failed"


def test_below_event_is_the_negated_score_and_failures_always_count():
    sc = study_scenario("paper", "light", 0.5, 0.0)
    ev = parse_event(["failure_margin < 0.25"], sc)
    assert ev == ("failure_margin", -0.25, "failure_margin < 0.25", -1.0)
    m = SimpleNamespace(failure_margin=np.array([0.1, 0.3, 0.2]), failed=np.array([0, 0, 1]))
    y = event_score(m, ev.metric, ev.sign)
    np.testing.assert_array_equal(y > ev.threshold, [True, False, True])  # 0.1 < 0.25; failed
    lim = parse_limit("failure_margin >= 0")  # the envelope's limit: its violation as an Event
    assert (lim.metric, lim.threshold, lim.sign) == ("failure_margin", 0.0, -1.0)
    assert parse_limit("max_error_roll <= 4").sign == 1.0


def test_tail_quantile_of_a_normal_tail():
    """Subset simulation run without a final threshold on Y = U ~ N(0, 1): its levels' 1e-3
    and 1e-4 quantiles against Phi^-1, inside their 95 % intervals (fixed seed; the levels'
    CoV at n = 2000 is about 0.1 per level)."""
    from scipy.stats import norm

    from coaxjax import rare_event

    rng = np.random.default_rng(3)

    def draw(start, m):
        return rng.standard_normal((m, 1)).astype(np.float32), np.zeros((m, 0))

    n, p0 = 2000, 0.1
    budget = n + (rare_event.levels_for(1e-4, p0) + 1) * (n - 200)
    est = rare_event.subset_simulation(lambda u, a: u[:, 0], draw, math.inf, n=n, budget=budget,
                                       down_to=1e-4)  # fmt: skip
    assert len(est.levels) in (4, 5) and not est.converged
    for p in (1e-3, 1e-4, 3e-4):
        y, (lo, hi) = rare_event.tail_quantile(est.levels, p)
        exact = norm.isf(p)
        assert lo < exact < hi and lo < y < hi, (p, y, lo, hi, exact)
        assert abs(y - exact) < 0.1 * exact  # a 95 % interval a few tenths of a sigma wide
    with pytest.raises(ValueError):
        rare_event.tail_quantile(est.levels, 1e-6)  # beyond the levels


def test_subset_envelope_agrees_with_the_search_on_many_realisations(tmp_path):
    """The envelope at q = 0.99 (a 1 % violation probability) by subset simulation of the
    tolerated intensity's tail against the order-statistic search over 4096 realisations
    (independent seeds): the two 95 % intervals overlap, and both answers lie inside the
    search's range."""
    limit = "max_error_roll <= 4.1"
    common = [*SMALL, "--limit", limit, "--probability", "0.99", "--steps", "12"]
    a = tmp_path / "search"
    b = tmp_path / "subset"
    assert main(["envelope", *common, "--realisations", "4096", "--seed", "5",
                 "--out", str(a)]) == 0  # fmt: skip
    assert main(["envelope", *common, "--method", "subset", "--samples-per-level", "500",
                 "--seed", "6", "--out", str(b)]) == 0  # fmt: skip
    ra = json.loads((a / "summary.json").read_text())["controllers"]["pd"]
    rb = json.loads((b / "summary.json").read_text())["controllers"]["pd"]
    assert rb["method"] == "subset" and rb["samples"] in (950, 1400)
    assert rb["simulations"] == rb["samples"] * 14  # 12 halvings and the two bracket ends
    assert rb["ci"][0] <= rb["tolerated_intensity"] <= rb["ci"][1] and not rb["at_least"]
    assert rb["ci"][0] < ra["ci"][1] and ra["ci"][0] < rb["ci"][1], (ra, rb)  # overlap
    assert (b / "violation_tail.png").stat().st_size > 0  # the figure of the tail
    env = rb["envelopes"]  # every decade down to 1 - q, from the tail: q's is the envelope
    assert list(env) == ["0.1", "0.01"] and env["0.1"]["tolerated_intensity"] > env["0.01"][
        "tolerated_intensity"
    ] == pytest.approx(rb["tolerated_intensity"], rel=1e-9)
    p = [t["probability_violated"] for t in rb["tail"]]
    # p0 per level, a little more where tolerances tie (the search's top / 2^12 grid)
    assert 0.1 <= p[0] < 0.12 and p[-1] <= 0.01 < p[-2], p


def test_envelope_subset_refuses_a_common_violation(tmp_path, capsys):
    argv = ["envelope", *SMALL, "--limit", "max_error_roll <= 4", "--probability", "0.5",
            "--method", "subset", "--out", str(tmp_path / "x")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--probability" in err[0] and "q >= 0.9" in err[0]


def test_subset_agrees_with_crude_monte_carlo_on_the_realistic_loop(tmp_path):
    """A ~1 % event of a realistic loop with a burn-in (the simple loop; PD at the moderate
    intensity, 1 s burn-in then 1 s of flight; the 1 % quantile of failure_margin is 0.447,
    probed on 4096 flights of seed 1): subset simulation (seed 4; sensor noise redrawn at every
    proposal) against crude Monte Carlo (seed 9), within 3 combined standard deviations."""
    event = "failure_margin < 0.45"
    argv = ["rare-event", "--config", "paper_realistic_complementary", "--controller", "pd",
            "--duration", "1", "--burn-in", "1", "--intensity", "moderate", "--event", event,
            "--seed", "4", "--samples-per-level", "500", "--budget", "2000",
            "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    r = json.loads((tmp_path / "summary.json").read_text())["controllers"]["pd"]
    assert r["converged"] and r["event"] == event
    sc = study_scenario("paper_realistic_complementary", "moderate", 1.0, 1.0)
    gains = resolve_gains(["pd"], sc.gains, sc)["pd"]
    mc = crude_monte_carlo(sc, "pd", gains, sc.intensity, 9, parse_event([event], sc), 4096)
    assert 3e-3 < mc["probability"] < 3e-2  # the case is what it claims to be
    sd_mc = math.sqrt(mc["probability"] * (1 - mc["probability"]) / mc["simulations"])
    sd_ss = r["probability"] * r["cov"]
    assert abs(r["probability"] - mc["probability"]) < 3 * math.hypot(sd_mc, sd_ss), (r, mc)


def test_controllers_by_comma_separated_names():
    from coaxjax.simulate import resolve_controllers
    from coaxjax.validation import ConfigError

    assert resolve_controllers("smc, pd") == ["pd", "smc"]  # the canonical order
    with pytest.raises(ConfigError, match="unknown controller 'xyz'"):
        resolve_controllers("pd,xyz")


def test_decade_envelopes_read_the_tail_at_its_levels():
    """A tail whose levels sit exactly at P = 0.1, 0.01, 0.001 gives those levels' intensities as
    the envelopes, with intervals around them; an infinite CoV (written as null) widens the
    interval to 0."""
    from coaxjax.rare_study import decade_envelopes

    tail = [{"intensity": 3.0, "probability_violated": 0.1, "cov": 0.1},
            {"intensity": 2.0, "probability_violated": 0.01, "cov": 0.15},
            {"intensity": 1.0, "probability_violated": 0.001, "cov": 0.2}]  # fmt: skip
    env = decade_envelopes(tail, 1e-3)
    assert list(env) == ["0.1", "0.01", "0.001"]
    for p, x in (("0.01", 2.0), ("0.001", 1.0)):
        assert env[p]["tolerated_intensity"] == pytest.approx(x)
        lo, hi = env[p]["ci"]
        assert lo < x < hi
    tail[2]["cov"] = None
    assert decade_envelopes(tail, 1e-3)["0.001"]["ci"][0] == 0.0
