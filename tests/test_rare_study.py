"""`coaxjax rare-event` and `coaxjax envelope` on a small closed-loop case (paper scenario, PD,
0.5 s flights at the light intensity): subset simulation agrees with crude Monte Carlo, the saved
event realisations replay as events, and the envelope search agrees with a fine intensity grid
on the same realisations (common random numbers)."""

from __future__ import annotations

import json
import math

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
           "pid": {"effective_sample_size": 400.0, "converged": True}}  # fmt: skip
    w = estimate_warnings(per, (201, 5))
    assert len(w) == 2 and w[0].startswith("pd: cross-entropy") and "1005-dimensional" in w[0]
    assert w[1].startswith("smc: the budget ran out")


def test_failed_event_is_graded_by_the_failure_limit():
    sc = study_scenario("paper", "light", 0.5, 0.0)
    assert parse_event(["failed"], sc) == ("max_position_error", sc.max_position_error, "failed")
    both = parse_event([EVENT, "failed"], sc)
    assert both.metric == "max_error_roll" and both.text == EVENT + " or failed"
