"""Gain tuning (`coaxjax tune`, docs/tuning.md): autodiff gradients against central finite
differences for every law (float64, boundary layer on), the ES estimate against the gradient,
a small tuning run that lowers the held-out objective, resume = uninterrupted (bitwise), the
objective's risk measures and failure penalty, the built-in gain constraints, disjoint
training and held-out gusts, and bad input (exit 2, one line, nothing written)."""

import json
import math
from pathlib import Path

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from coaxjax import controllers as ctl
from coaxjax.cli import main
from coaxjax.config import ConfigError, load_scenario
from coaxjax.gusts import resolve_intensity
from coaxjax.metrics import Metrics
from coaxjax.rollout import realisation_keys
from coaxjax.tune import (
    ObjectiveSpec,
    es_gradient,
    evaluation_keys,
    load_tune_config,
    make_cost,
    make_parameterisation,
    realisation_cost,
    risk_measure,
    run_tune,
    training_keys,
)

NAMES = list(ctl.CONTROLLERS)


@pytest.fixture(scope="module")
def tiny(tiny_tuning):
    return tiny_tuning  # conftest: the tiny tuning job test files share


@pytest.fixture(scope="module")
def tuned(tuned_pd):
    out, _ = tuned_pd  # `coaxjax tune --controller pd` of it, once per test run (conftest)
    return out, json.loads((out / "summary.json").read_text())


# ------------------------------------------------------------------------------ gradients


def _x64_problem(name, scenario="paper"):
    """J(x) of the flattened log-gain parameters x (theta = 0: default gains), 1 s, two
    light-Dryden realisations in the paper wind after a 0.2 s burn-in, boundary layer eps =
    0.03 (the default first stage)."""
    sc = load_scenario(scenario).replace(duration=1.0, burn_in=0.2)
    spec = ObjectiveSpec(lambda_effort=1.0)
    form = sc.settings_for(name).get("form")  # the paper scenario's form, with its gains
    start = ctl.default_gains(name, form)
    param = make_parameterisation(name, start, form=form)
    cost = make_cost(sc, name, spec, eps=0.03)
    theta0 = {k: jnp.zeros(np.shape(v), jnp.float64) for k, v in param.init(start).items()}
    flat, unravel = jax.flatten_util.ravel_pytree(theta0)
    keys = realisation_keys(3, 0, np.arange(2))[None]
    intens = jnp.asarray([resolve_intensity(sc.gust, "light")], jnp.float64)
    return flat, lambda x: cost(param.gains(unravel(x)), keys, intens).objective


@pytest.mark.parametrize("name", NAMES)
def test_gradient_matches_central_differences(name):
    with jax.enable_x64(True):
        _check_gradient(name)


def test_gradient_through_the_realistic_loop_matches_central_differences():
    # servos, rotor lag, delay, IMU, EKF and navigation filter in the loop: the derivative flows
    # through the lags and the filters (the noise is a constant of the gains). PD: a smooth law,
    # so any mismatch is the new stages'. (HOSM's differentiators on noisy rates make its loss
    # rough at h = 1e-5 on this loop: AD and central differences then disagree, docs/tuning.md.)
    with jax.enable_x64(True):
        _check_gradient("pd", "paper_realistic")


_PROBLEMS = {}  # (name, scenario) -> (x0, J, jitted vmap of jvp(J)): one compilation, shared


def _jvp_problem(name, scenario="paper"):
    if (name, scenario) not in _PROBLEMS:
        flat, J = _x64_problem(name, scenario)
        jvp = jax.jit(jax.vmap(lambda x, v: jax.jvp(J, (x,), (v,))))
        _PROBLEMS[name, scenario] = (flat, J, jvp)
    return _PROBLEMS[name, scenario]


def _values_and_derivatives(name, h, scenario="paper"):
    """J(x0), J(x0 + h e_i), J(x0 - h e_i) and the forward-mode derivatives dJ/dx_i at x0 (the AD
    gradient as tuning computes it), all from one compiled program."""
    flat, _, jvp = _jvp_problem(name, scenario)
    n = flat.size
    eye = jnp.eye(n, dtype=flat.dtype)
    points = jnp.concatenate([jnp.tile(flat, (n, 1)), flat + h * eye, flat - h * eye])
    tangents = jnp.concatenate([eye, jnp.zeros((2 * n, n), flat.dtype)])
    values, derivs = jvp(points, tangents)
    assert values.dtype == jnp.float64
    v = np.asarray(values)
    return v[0], v[n : 2 * n], v[2 * n :], np.asarray(derivs[:n])


def _check_gradient(name, scenario="paper"):
    h = 1e-5
    _, plus, minus, ad = _values_and_derivatives(name, h, scenario)
    fd = (plus - minus) / (2 * h)
    scale = np.max(np.abs(ad))
    assert np.all(np.isfinite(ad)) and scale > 0
    # Central differences: truncation h^2 |J'''| / 6 ~ 1e-10 relative for O(1)-O(100) log-gain
    # curvatures, roundoff 1e-16 |J| / h ~ 1e-11; each non-smooth point of the loop (torque and
    # nested saturations, the safe power's subgradient at 0) crossed within +-h adds O(h) =
    # 1e-5 relative. 1e-4 passes a correct gradient and fails any wrong chain-rule factor (O(1)).
    err = np.max(np.abs(fd - ad)) / scale
    assert err < 1e-4, (name, err, ad, fd)


def test_es_estimate_agrees_with_the_gradient():
    with jax.enable_x64(True):
        _check_es()


def _check_es():
    flat, J, _ = _jvp_problem("pd")
    j0, _, _, grad = _values_and_derivatives("pd", 1e-5)
    pairs = 128
    g, value, _ = jax.jit(
        lambda x: es_gradient(lambda y: (J(y), ()), x, jax.random.key(0), 1e-3, pairs)
    )(flat)
    assert float(value) == pytest.approx(float(j0), rel=1e-12)
    g = np.asarray(g)
    # For a locally linear J the antithetic estimate has mean grad J and covariance
    # (|g|^2 I + g g^T) / P, so its relative error is about sqrt((d + 1) / P) = 0.2 for d = 4,
    # P = 128 (sigma = 1e-3 keeps the O(sigma^2) smoothing bias negligible). cos > 0.9 allows
    # twice that error; a sign or scale error in the estimator fails it.
    cos = g @ grad / (np.linalg.norm(g) * np.linalg.norm(grad))
    assert cos > 0.9, (cos, g, grad)
    assert 0.5 < np.linalg.norm(g) / np.linalg.norm(grad) < 1.5


# ------------------------------------------------------------------------------ tuning runs


def test_tuning_lowers_the_heldout_objective(tuned):
    out, summary = tuned
    r = summary["controllers"]["pd"]
    before, after = r["heldout"]["before"]["objective"], r["heldout"]["after"]["objective"]
    assert after < before, (before, after)
    assert r["heldout"]["before"]["realisations"] == 16
    assert r["train"]["after"]["objective"] < r["train"]["before"]["objective"]


def test_outputs_are_written_and_loadable(tuned, tmp_path):
    out, summary = tuned
    for name in ("gains.toml", "history.csv", "summary.json", "learning_curves.png",
                 "heldout_objective.png", "checkpoints/pd.npz"):  # fmt: skip
        assert (out / name).is_file(), name
    loaded = ctl.load_gains(out / "gains.toml")
    assert set(loaded) == {"pd"}
    tuned_gains = summary["controllers"]["pd"]["tuned_gains"]["pd"]
    kp = [tuned_gains["roll"]["kp"], tuned_gains["pitch"]["kp"]]
    np.testing.assert_allclose(loaded["pd"].kp, kp, rtol=1e-6)
    lines = (out / "history.csv").read_text().splitlines()
    assert lines[0].startswith("controller,iteration,eps,learning_rate,train_objective")
    assert len(lines) == 1 + 4 + 1  # header, 4 iterations, the final gains
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] and s["controllers"]["pd"]["iterations"] == 4
    # a sweep compares hand and tuned gains side by side through [gains] sets
    from coaxjax.sweep import gains_for, load_sweep

    sweep = tmp_path / "hvt.toml"
    sweep.write_text(
        '[sweep]\ncontrollers = ["pd"]\ngust = "dryden"\nintensities = ["light"]\n'
        'realisations = 2\nduration = 0.5\nburn_in = 0.5\n[gains]\nsets = [{name = "hand"}, '
        f'{{name = "tuned", file = "{out / "gains.toml"}"}}]\n'
    )
    spec = load_sweep(sweep)
    hand, tuned_set = spec.gain_sets
    np.testing.assert_array_equal(gains_for(spec, hand, "pd").kp, ctl.default_gains("pd").kp)
    np.testing.assert_array_equal(gains_for(spec, tuned_set, "pd").kp, loaded["pd"].kp)


def test_resume_equals_uninterrupted(tuned, tiny, tmp_path):
    out, _ = tuned
    part = run_tune("pd", str(tiny), None, None, tmp_path, False, progress=False,
                    max_iterations=2)  # fmt: skip
    assert not part["complete"] and not (tmp_path / "gains.toml").exists()
    done = run_tune("pd", str(tiny), None, None, tmp_path, True, progress=False)
    assert done["complete"]
    assert (tmp_path / "gains.toml").read_text() == (out / "gains.toml").read_text()
    assert (tmp_path / "history.csv").read_text() == (out / "history.csv").read_text()
    with np.load(out / "checkpoints/pd.npz") as a, np.load(tmp_path / "checkpoints/pd.npz") as b:
        for k in a.files:
            if k.startswith(("theta/", "opt/")):
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_resume_with_another_budget_is_refused(tuned, tiny, capsys):
    out, _ = tuned
    rc = main(["tune", "--controller", "pd", "--config", str(tiny), "--iterations", "5",
               "--out", str(out), "--resume"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "not this tune run" in err and "--overwrite" in err


# ------------------------------------------------------------------------------ objective


def _metrics(e_roll, e_pitch, u_roll, u_pitch, failed, t_fail):
    z = np.zeros_like(np.asarray(e_roll, np.float64))
    given = {"l2_error_roll": e_roll, "l2_error_pitch": e_pitch, "l2_effort_roll": u_roll,
             "l2_effort_pitch": u_pitch, "rms_position_error": z + 0.5, "failed": failed,
             "failure_time": t_fail}  # fmt: skip
    return Metrics(**{k: jnp.asarray(given.get(k, z)) for k in Metrics._fields})


def test_cost_units_and_failure_penalty():
    spec = ObjectiveSpec(lambda_effort=2.0, position_weight=4.0, failure_penalty=1000.0)
    limit = jnp.asarray([0.1, 0.2])
    m = _metrics([1.0, 3.0, 3.0], [2.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.1, 0.0, 0.0],
                 [False, True, True], [np.nan, 2.0, 8.0])  # fmt: skip
    c = np.asarray(realisation_cost(m, limit, spec, duration=10.0, t0=0.0))
    # 1 + 4 deg^2 + 2 ((0.05/0.1)^2 + (0.1/0.2)^2) + 4 * 0.5^2 = 7
    assert c[0] == pytest.approx(7.0, rel=1e-6)
    # failed: P (1 + lost fraction), whatever the partial metrics were; earlier costs more
    assert c[1] == pytest.approx(1000.0 * (1 + 0.8)) and c[2] == pytest.approx(1000.0 * 1.2)
    assert float(risk_measure(jnp.asarray(c), spec)) == pytest.approx(np.mean(c))


def test_failure_penalty_keeps_falling_with_the_failure_time_through_the_burn_in():
    """A failure in the burn-in (t < t0) costs P (1 + (T - t) / (T - t0)): more than one at
    the window's start, the earlier the more, continuous at t0, so gain sets that all fail in
    the burn-in still rank by how long they flew (what the ES compares)."""
    spec = ObjectiveSpec(failure_penalty=1000.0)
    times = [-5.0, -2.5, -0.001, 0.0, 0.001, 2.5, 5.0]  # window [0, 5] s after a 5 s burn-in
    n = len(times)
    m = _metrics([1.0] * n, [1.0] * n, [0.0] * n, [0.0] * n, [True] * n, times)
    c = np.asarray(realisation_cost(m, jnp.asarray([0.1, 0.2]), spec, duration=5.0, t0=0.0))
    np.testing.assert_allclose(c, [1000.0 * (1 + (5.0 - t) / 5.0) for t in times], rtol=1e-6)
    assert np.all(np.diff(c) < 0)  # strictly falling: no plateau anywhere in the flight
    assert c[0] == pytest.approx(3000.0)  # failed at the burn-in's first step: P (2 + B / W)


@pytest.mark.parametrize("alpha", [0.5, 0.75, 0.9])
def test_cvar_is_the_mean_of_the_worst_tail(alpha):
    rng = np.random.default_rng(0)
    costs = rng.lognormal(size=(3, 20))
    spec = ObjectiveSpec(risk="cvar", cvar_level=alpha)
    k = math.ceil((1 - alpha) * 20 - 1e-9)
    expected = np.sort(costs, axis=1)[:, -k:].mean(axis=1)
    np.testing.assert_allclose(risk_measure(jnp.asarray(costs), spec), expected, rtol=1e-6)
    # Rockafellar-Uryasev: CVaR = min_z z + E[(c - z)+] / (1 - alpha), at z = VaR
    z = np.sort(costs, axis=1)[:, -k][:, None]
    ru = z[:, 0] + np.mean(np.maximum(costs - z, 0), axis=1) / (1 - alpha)
    np.testing.assert_allclose(expected, ru, rtol=1e-6)


# ------------------------------------------------------------------------------ parameterisation


FORMS = [(n, None) for n in NAMES] + [("smc2", "paper"), ("smc2", "twisting"),
                                      ("hosm", "paper_continuous")]  # fmt: skip


@pytest.mark.parametrize(("name", "form"), FORMS)
def test_parameterisation_keeps_gains_positive_and_constrained(name, form):
    start = ctl.default_gains(name, form)
    p = make_parameterisation(name, start, max_log_ratio=2.0, form=form)
    rng = np.random.default_rng(1)
    for _ in range(5):
        theta = {k: jnp.asarray(rng.normal(0, 3, 2), jnp.float32) for k in p.names}
        g = p.gains(theta)
        assert all(np.all(np.asarray(x) > 0) for x in g)
        back = p.init(g)
        for k in p.names:
            np.testing.assert_allclose(back[k], theta[k], atol=2e-5)
        proj = p.project(theta)
        assert all(np.all(np.abs(np.asarray(v)) <= 2.0) for v in proj.values())
        if name == "smc2" and form in ("paper", "twisting"):  # beta1 > beta2 for every theta
            assert np.all(np.asarray(g.beta1) > np.asarray(g.beta2))
            ratio = np.asarray(g.L) / (np.asarray(g.beta1) + np.asarray(g.beta2))
            r0 = np.asarray(start.L) / (np.asarray(start.beta1) + np.asarray(start.beta2))
            np.testing.assert_allclose(ratio, r0 * np.exp(theta["L_ratio"]), rtol=1e-5)
        if name == "hosm":  # the differentiator's L scales with alpha
            ratio = np.asarray(g.L) / np.asarray(g.alpha)
            r0 = np.asarray(start.L) / np.asarray(start.alpha)
            np.testing.assert_allclose(ratio, r0 * np.exp(theta["L_ratio"]), rtol=1e-5)
    zero = p.gains({k: jnp.zeros(2, jnp.float32) for k in p.names})
    for a, b in zip(zero, start, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6)


def test_start_gains_violating_a_constraint_are_refused():
    g = ctl.default_gains("smc2", "paper")._replace(beta1=jnp.asarray([4.0, 4.0]))
    with pytest.raises(ConfigError, match="smc2.beta1"):
        make_parameterisation("smc2", g, form="paper")
    # super-twisting's gains are free (beta2 = 1.1 C > beta1 = 1.5 sqrt(C) by design)
    st = ctl.default_gains("smc2", "super_twisting")
    assert float(st.beta2[0]) > float(st.beta1[0])
    make_parameterisation("smc2", st, form="super_twisting")


# ------------------------------------------------------------------------------ keys and config


def test_training_and_heldout_keys_are_disjoint(tiny):
    cfg = load_tune_config(str(tiny))
    data = lambda keys: np.asarray(jax.random.key_data(keys)).reshape(-1, 2)  # noqa: E731
    train = np.concatenate([data(training_keys(cfg, k)) for k in range(cfg.iterations)])
    held = data(evaluation_keys(cfg.heldout_seed, cfg))
    assert len({tuple(r) for r in train}) == len(train)  # fresh gusts every iteration
    assert not {tuple(r) for r in train} & {tuple(r) for r in held}
    # the in-sample evaluation set is the first M training realisations
    insample = data(evaluation_keys(cfg.seed, cfg))
    np.testing.assert_array_equal(insample, train[: len(insample)])


BAD = [
    ("[tuning]\nbogus = 1\n", "tuning.bogus"),
    ("[tuning]\nmethod = 'newton'\n", "tuning.method"),
    ("[tuning]\nintensities = ['stormy']\n", "tuning.intensities[0]"),
    ("[tuning]\niterations = 0\n", "tuning.iterations"),
    ("[objective]\nrisk = 'max'\n", "objective.risk"),
    ("[objective]\ncvar_level = 1.5\n", "objective.cvar_level"),
    ("[objective]\ncvar_level = 0\n", "objective.cvar_level"),  # CVaR_0 is the mean
    ("[smoothing]\neps = [0.01, 0.1]\n", "smoothing.eps"),
    ("[smoothing.controllers]\nfoo = [0.1]\n", "smoothing.controllers.foo"),
    ("[methods]\nsmc = 'adam'\n", "methods.smc"),
    ("[tuning]\nseed = 3\n[heldout]\nseed = 3\n", "heldout.seed"),
    ("[tuning]\ngains = 'missing.toml'\n", "tuning.gains"),
]


@pytest.mark.parametrize("text,key", BAD)
def test_bad_config_names_file_and_key(text, key, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_tune_config(str(path))
    assert str(path) in str(err.value) and key in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    "args",
    [["--controller", "nope"], ["--controller", "pd", "--config", "no_such_tuning_config"]],
)
def test_cli_bad_input_exits_2_with_one_line(args, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["tune", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("coaxjax tune: ")
    assert not out.exists()  # nothing written


def test_cli_bad_config_key_exits_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[optimizer]\nschedule = 'sawtooth'\n")
    rc = main(["tune", "--controller", "all", "--config", str(path), "--out",
               str(tmp_path / "o")])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "optimizer.schedule" in err and str(path) in err
    assert not (tmp_path / "o").exists()


def test_es_without_evosax_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    """evosax is the optional `tune` extra: tuning a law whose method is the ES (smc by
    default) without it exits 2 naming the key and the extra, before anything is written; a
    gradient law does not need it."""
    from coaxjax.tune import run as tune_run

    monkeypatch.setattr(tune_run, "have_evosax", lambda: False)
    out = tmp_path / "out"
    assert main(["tune", "--controller", "smc", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "evosax" in err and "coaxjax[tune]" in err, err
    assert "tuning.method" in err or "methods.smc" in err, err
    assert not out.exists() or not any(out.iterdir())
    cfg = load_tune_config("default")
    assert cfg.method_for("smc") == "es" and cfg.method_for("pd") == "gradient"
    tune_run.check_es_available(cfg, ["pd", "pid"])  # no ES: nothing to refuse


def test_error_ratio_is_none_where_a_gain_set_failed_everywhere():
    """hand / tuned held-out error; a gain set that failed on every held-out gust has no error
    (heldout_point gives None), so neither has the ratio (the printed HOSM's hand gains on
    the realistic loop)."""
    from coaxjax.tune import error_ratio

    def point(e):
        return {"heldout_l2_error": e}

    assert error_ratio(point(4.0), point(2.0)) == 2.0
    assert error_ratio(point(None), point(4.3)) is None
    assert error_ratio(point(4.3), point(None)) is None
    assert error_ratio(point(None), point(None)) is None


def test_cvar_of_one_gust_per_gain_set_is_refused_in_one_line(tmp_path, capsys):
    """The ES of the default budget trains each of its 8 gain sets on 1 gust per intensity:
    CVaR of one cost is that cost, so a CVaR objective for it is refused (exit 2, the key,
    nothing written); with 2 gusts per gain set its CVaR75 is the worse of the two, not the
    mean, and the gradient laws' 8 gusts per intensity pass."""
    from coaxjax.tune import run as tune_run

    path = tmp_path / "cvar.toml"
    text = (Path(__file__).parents[1] / "configs" / "tuning" / "default.toml").read_text()
    text = text.replace('risk = "mean"', 'risk = "cvar"').replace(
        "cvar_level = 0.9", "cvar_level = 0.75"
    )
    path.write_text(text)
    cfg = load_tune_config(str(path))
    assert cfg.objective.risk == "cvar" and cfg.budget_for("smc").realisations == 1
    assert cfg.cvar_is_mean("smc") and not cfg.cvar_is_mean("pd")
    tune_run.check_risk(cfg, ["pd", "pid"])  # gradient laws: nothing to refuse
    out = tmp_path / "out"
    assert main(["tune", "--controller", "smc", "--config", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "objective.risk" in err and str(path) in err, err
    assert "smc" in err and "es.realisations" in err, err
    assert not out.exists()
    # 8 gain sets x 2 gusts x 10 steps = the gradient's 20 steps x 8 gusts: a real tail
    path.write_text(text.replace("[es]", "[es]\nrealisations = 2"))
    two = load_tune_config(str(path))
    assert two.budget_for("smc").realisations == 2 and not two.cvar_is_mean("smc")
    tune_run.check_risk(two, ["smc"])
