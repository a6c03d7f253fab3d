"""Fair comparison (docs/tuning.md "Budget", "Never worse", "Pareto fronts"): the
gradient and ES methods spend the same realisation-steps (counted where the rollout is called,
independently of the tuner's own ledger), the returned gains are never worse than the hand
gains on the training objective, evosax's OpenES step is the antithetic estimate of
`es_gradient`, and a small front is monotone (more effort, less error) within its CIs."""

import dataclasses
import json

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

import coaxjax.tune.objective as objective
from coaxjax.cli import main
from coaxjax.tune import load_tune_config, run_tune, tune_controller
from coaxjax.tune.pareto import equal_effort_table, error_at_effort, mark_front, weight_config
from coaxjax.tune.steps import es_init, make_open_es, make_optimizer

SMALL = """
[tuning]
scenario = "paper"
duration = 0.5
burn_in = 0.5
intensities = ["light"]
iterations = 4
realisations = 8
seed = 5
checkpoint_every = 2
[methods]
smc = "es"
[es]
pairs = 2                 # 4 gain sets x 2 gusts = the gradient's 8 gusts per step
[optimizer]
learning_rate = 0.3
[heldout]
seed = 6
realisations = 12
eval_every = 2
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.fixture(scope="module")
def counted(small, tmp_path_factory):
    """pd (gradient) and smc (ES) tuned, with every rollout call's lane count recorded by a
    wrapper of make_batch_rollout (at trace time: the lanes one call of the traced function
    simulates), independently of the tuner's SpendLedger."""
    lanes: dict[str, list[int]] = {}
    real = objective.make_batch_rollout
    mp = pytest.MonkeyPatch()
    out = tmp_path_factory.mktemp("counted")
    cfg = load_tune_config(small)
    results = {}
    try:
        for name in ("pd", "smc"):
            seen = lanes.setdefault(name, [])

            def wrapped(*a, seen=seen, **kw):
                batch = real(*a, **kw)

                def counting(gains, keys, *rest, **kw2):
                    seen.append(int(keys.shape[0]))
                    return batch(gains, keys, *rest, **kw2)

                return counting

            mp.setattr(objective, "make_batch_rollout", wrapped)
            results[name] = tune_controller(cfg, name, out, progress=False)
    finally:
        mp.undo()
    return cfg, results, lanes


def test_gradient_and_es_spend_the_same_counted_budget(counted):
    cfg, results, lanes = counted
    steps = cfg.scenario.n_burn_steps + cfg.scenario.n_steps
    held = len(cfg.intensities) * cfg.heldout_realisations  # 12 lanes: the evaluations
    budgets = {}
    for name, r in results.items():
        per_step = {n for n in lanes[name] if n != held}  # the training step's lanes
        assert len(per_step) == 1, (name, lanes[name])
        (n_lanes,) = per_step
        budgets[name] = n_lanes * r["iterations"] * steps  # at the rollout's own input
        assert r["budget_realisation_steps"] == budgets[name]
        assert r["budget_realisation_steps"] == cfg.budget_for(name).realisation_steps
    assert results["smc"]["method"] == "es" and results["pd"]["method"] == "gradient"
    assert results["smc"]["gain_sets_per_iteration"] == 4  # 2 P of evosax's OpenES
    assert results["smc"]["realisations_per_intensity"] == 2
    assert budgets["pd"] == budgets["smc"]


def test_returned_gains_are_never_worse_on_the_training_objective(counted, small, tmp_path):
    _, results, _ = counted
    # one step far too long (lr 10 into the x10 gain box) leaves PID's final iterate worse than
    # the hand gains: the start must then be returned
    bad = small.read_text().replace("learning_rate = 0.3", "learning_rate = 10.0")
    bad = bad.replace("iterations = 4", "iterations = 1")
    (tmp_path / "bad.toml").write_text(bad + "[smoothing]\neps = [0.01]\n")
    cfg = load_tune_config(tmp_path / "bad.toml")
    results = dict(results, pid_bad=tune_controller(cfg, "pid", tmp_path, progress=False))
    for name, r in results.items():
        cand = r["train_objective_candidates"]
        assert r["train"]["after"]["objective"] <= r["train"]["before"]["objective"], name
        assert r["train"]["after"]["objective"] == min(cand.values()), name
        if r["selected"] == "start":
            assert r["tuned_gains"] == r["start_gains"], name
    assert results["pid_bad"]["selected"] == "start"
    cand = results["pid_bad"]["train_objective_candidates"]
    assert cand["final"] > cand["start"]


def test_openes_step_is_the_antithetic_estimate():
    """evosax's OpenES (identity fitness shaping) moves the mean by our optax chain applied to
    g = sum_i f_i z_i / (2 P sigma), the antithetic estimate of es_gradient (Salimans et al.
    2017), on a quadratic: agreement to float32 rounding."""
    cfg = load_tune_config("default")
    theta = {"a": jnp.array([0.3, -0.2]), "b": jnp.array([0.1, 0.5])}
    flat, unravel = jax.flatten_util.ravel_pytree(theta)
    opt = make_optimizer(cfg)
    es = make_open_es(cfg, theta, opt)
    state = es_init(cfg, theta, opt)
    key = jax.random.key(3)
    pop, state = es.ask(key, state, es.default_params)
    f = jnp.sum((pop - 1.0) ** 2, axis=1)
    new, _ = es.tell(key, pop, f, state, es.default_params)
    z = (pop - flat) / cfg.es_sigma
    assert pop.shape == (2 * cfg.es_pairs, flat.size)
    np.testing.assert_allclose(z[: cfg.es_pairs], -z[cfg.es_pairs :], atol=1e-4)  # antithetic
    g = f @ z / (2 * cfg.es_pairs * cfg.es_sigma)
    upd, _ = opt.update(unravel(g), opt.init(theta), theta)
    expected = jax.flatten_util.ravel_pytree(jax.tree.map(jnp.add, theta, upd))[0]
    np.testing.assert_allclose(new.mean, expected, rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def front_and_builds(small, tmp_path_factory):
    """pd's front at weights 0.001 and 1000 (and CVaR at 1000), and how many rollouts the
    study built (each built rollout is jitted and compiled once)."""
    text = small.read_text() + "[pareto]\nweights = [0.001, 1000.0]\ncompare_cvar = true\n"
    path = tmp_path_factory.mktemp("cfg") / "front.toml"
    path.write_text(text)
    out = tmp_path_factory.mktemp("front")
    built = []
    real = objective.make_batch_rollout
    mp = pytest.MonkeyPatch()
    mp.setattr(objective, "make_batch_rollout", lambda *a, **kw: built.append(a) or real(*a, **kw))
    try:
        summary = run_tune("pd", str(path), None, None, out, False, progress=False)
    finally:
        mp.undo()
    return out, summary, path, len(built)


@pytest.fixture(scope="module")
def front(front_and_builds):
    return front_and_builds[:2]


def test_pareto_weights_share_one_compilation_bit_identically(front_and_builds, tmp_path):
    """The weights of one law and its CVaR run reuse one evaluator and one training step
    (lambda, the risk measure and the objective scale are traced): the study builds them once
    per law, not once per weight or risk measure, and the second weight's result equals a
    separate tune_controller call's, bit for bit (gains, learning curve, held-out evaluation
    and point), as does the CVaR run's."""
    out, summary, path, built = front_and_builds
    runs = summary["controllers"]["pd"]
    per_law = 1 + len(runs[0]["eps_stages"])  # the evaluator and one step per boundary layer
    assert built == per_law  # 3 * per_law if built per weight and risk measure
    cfg = weight_config(load_tune_config(path), 1000.0)
    alone = tune_controller(cfg, "pd", tmp_path, progress=False, tag="w1")
    shared = tune_controller(cfg, "pd", out, resume=True, progress=False, tag="w1")  # stored
    assert shared["tuned_gains"] == runs[1]["tuned_gains"]
    assert shared["lambda_effort"] == alone["lambda_effort"] == 1000.0
    for key in ("tuned_gains", "final_iterate_gains", "train_objective_candidates", "train",
                "heldout", "heldout_point", "heldout_point_start", "budget_realisation_steps",
                "evaluation_realisation_steps", "objective_scale_j_ref"):  # fmt: skip
        assert shared[key] == alone[key], key
    np.testing.assert_array_equal(shared["history"], alone["history"])  # NaN == NaN here
    # the CVaR run, compiled with the mean runs, against its own separate call
    cv = dataclasses.replace(cfg, objective=dataclasses.replace(cfg.objective, risk="cvar"))
    alone = tune_controller(cv, "pd", tmp_path, progress=False, tag="w1-cvar")
    shared = tune_controller(cv, "pd", out, resume=True, progress=False, tag="w1-cvar")
    for key in ("tuned_gains", "train", "heldout", "heldout_point", "objective_scale_j_ref"):
        assert shared[key] == alone[key], key
    np.testing.assert_array_equal(shared["history"], alone["history"])


def test_front_on_a_small_case_is_monotone_within_its_cis(front):
    out, summary = front
    pts = summary["pareto"]["pd"]
    assert [p["weight"] for p in pts] == [0.001, 1000.0]
    lo, hi = pts  # weight up: effort down, error up (each within the other's CI at worst)
    assert hi["heldout_l2_effort"] <= lo["heldout_l2_effort_ci"][1]
    assert hi["heldout_l2_error"] >= lo["heldout_l2_error_ci"][0]
    # and the means trade strictly: more weight on effort, less effort and more error (here
    # the effort is mostly the steady torque against the mean wind's moment, which no gain
    # removes, so the effort CIs overlap; the test asks the order, not a separation)
    assert hi["heldout_l2_effort"] < lo["heldout_l2_effort"]
    assert hi["heldout_l2_error"] > lo["heldout_l2_error"]
    written = json.loads((out / "summary.json").read_text())
    assert written["pareto"]["pd"][0]["heldout_l2_error_ci"] == lo["heldout_l2_error_ci"]
    assert (out / "pareto_fronts.png").stat().st_size > 0
    assert (out / "pareto.csv").read_text().count("\n") == 3
    assert written["budget_realisation_steps"]["pd"] == [pts[0]["budget_realisation_steps"]]
    # the CVaR objective at the middle weight (1000), with both risk measures held out
    risk = written["risk_comparison"]["pd"]
    assert risk["weight"] == 1000.0 and set(risk) == {"weight", "mean", "cvar"}
    assert risk["mean"]["cvar90_cost"] >= risk["mean"]["mean_cost"]  # a tail mean >= mean
    assert (out / "gains_w1-cvar.toml").is_file()


def test_cvar_comparison_leaves_out_a_law_whose_gain_sets_see_one_gust(front, tmp_path):
    """With 4 ES pairs on the small budget, each of smc's 8 gain sets trains on 1 gust per
    intensity, where CVaR is the mean: the study runs no CVaR tuning for smc and says why in
    risk_comparison_skipped; pd (8 gusts) keeps its comparison. run_pareto is driven by a
    stand-in tuner that returns pd's stored results (nothing is simulated)."""
    from coaxjax.tune.pareto import run_pareto

    out, summary = front
    stored = {r["lambda_effort"]: r for r in summary["controllers"]["pd"]}
    text = SMALL.replace("pairs = 2", "pairs = 4")
    text += "[pareto]\nweights = [0.001, 1000.0]\ncompare_cvar = true\n"
    path = tmp_path / "one_gust.toml"
    path.write_text(text)
    cfg = load_tune_config(path)
    assert cfg.budget_for("smc").realisations == 1 and cfg.cvar_is_mean("smc")
    asked = []

    def stand_in(c, name, out, *, tag, **kw):
        asked.append((name, tag, c.objective.risk))
        return stored[c.objective.lambda_effort] | {"lambda_effort": c.objective.lambda_effort}

    (tmp_path / "study").mkdir()
    result = run_pareto(cfg, ["pd", "smc"], tmp_path / "study", False, False, None, stand_in)
    assert ("pd", "w1-cvar", "cvar") in asked
    assert not [a for a in asked if a[0] == "smc" and a[2] == "cvar"]
    assert set(result["risk_comparison"]) == {"pd"}
    reason = result["risk_comparison_skipped"]["smc"]
    assert "1 gust(s)" in reason and "mean" in reason
    assert summary["risk_comparison_skipped"] == {}  # pd alone: nothing left out


def _pt(u, e):
    return {
        "heldout_l2_effort": u,
        "heldout_l2_error": e,
        "heldout_l2_effort_ci": [u, u],
        "heldout_l2_error_ci": [e - 0.1, e + 0.1],
    }


def test_front_marking_and_equal_effort_interpolation():
    pts = mark_front([_pt(1.0, 3.0), _pt(2.0, 2.0), _pt(2.5, 2.5), _pt(4.0, 1.0)])
    assert [p["on_front"] for p in pts] == [True, True, False, True]  # (2.5, 2.5) dominated
    v = error_at_effort(pts, 3.0)  # between (2, 2) and (4, 1): 1.5
    assert v["error"] == pytest.approx(1.5) and v["ci"] == pytest.approx([1.4, 1.6])
    assert error_at_effort(pts, 5.0) is None
    other = mark_front([_pt(1.0, 1.0), _pt(4.0, 0.5)])
    row = equal_effort_table({"a": pts, "b": other}, [3.0])[0]
    assert row["best"] == "b" and row["separated"]


@pytest.mark.parametrize(
    "table, key",
    [
        ("[pareto]\nweights = [1.0, 0.5]\n", "pareto.weights"),
        ("[pareto]\nweights = [1.0]\ncount = 3\n", "pareto.weights"),
        ("[pareto]\ncount = 3\nlow = 5.0\nhigh = 1.0\n", "pareto.high"),
    ],
)
def test_bad_pareto_table_exits_2_with_one_line(table, key, small, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(small.read_text() + table)
    args = ["tune", "--controller", "pd", "--config", str(path), "--out", str(tmp_path / "o")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]
    assert not (tmp_path / "o").exists()


def test_es_budget_that_cannot_be_equal_is_refused(small, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(small.read_text().replace("pairs = 2 ", "pairs = 3 "))
    args = ["tune", "--controller", "smc", "--config", str(path), "--out", str(tmp_path / "o")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "es.pairs" in err[0] and "budget" in err[0]


def test_es_resume_equals_uninterrupted(counted, tmp_path):
    """The OpenES state (evosax) is checkpointed: stopped after 2 of 4 generations and
    resumed, smc ends with the gains and history of the uninterrupted run, bit for bit."""
    cfg, results, _ = counted
    part = tune_controller(cfg, "smc", tmp_path, progress=False, max_iterations=2)
    assert not part["complete"]
    done = tune_controller(cfg, "smc", tmp_path, progress=False, resume=True)
    assert done["tuned_gains"] == results["smc"]["tuned_gains"]
    assert done["final_iterate_gains"] == results["smc"]["final_iterate_gains"]
    np.testing.assert_array_equal(done["history"], results["smc"]["history"])
