"""Worst-case gust search (coaxjax.worst_case, docs/stress.md): the explicit 1-cosine model
equals the random one, the forward-mode gradient through the loop matches central differences,
the search beats random search at equal budget, and the written scenario replays the reported
metric."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coaxjax import controllers as ctl
from coaxjax.cli import main
from coaxjax.config import load_scenario
from coaxjax.gusts.discrete import (
    OneMinusCosineParams,
    explicit_one_minus_cosine,
    one_minus_cosine,
    peak_factor,
    peak_shape,
)
from coaxjax.rollout import realisation_keys
from coaxjax.worst_case import (
    active_variables,
    grid_variables,
    make_discrete_functions,
    one_minus_cosine_family,
    sample_variables,
    split_budget,
    to_params,
)

# A 2 s ideal-loop hover in a 5 m/s mean wind, hit by one 1-cosine gust inside the window.
SCENARIO = """
[scenario]
name = "wc_small"
duration = 2.0
vehicle = "coax"
[path]
kind = "hover"
center = [0.0, 0.0, 1.0]
altitude = 1.0
[gust]
model = "one_minus_cosine"
intensity = 2.0
drag = true
onset = [0.2, 1.2]
length = [1.0, 4.0]
hold = [0.0, 2.0]
amplitude = [0.5, 1.0]
direction = "sphere"
[wind]
speed = 5.0
reference = "altitude"
direction = 0.0
"""


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("wc") / "wc_small.toml"
    path.write_text(SCENARIO)
    return path


@pytest.fixture(scope="module")
def run(scenario_file, tmp_path_factory):
    """One `coaxjax worst-case` run (pd, budget 48): its summary and output directory."""
    out = tmp_path_factory.mktemp("wc_out") / "run"
    argv = ["worst-case", "--controller", "pd", "--gust", "one_minus_cosine", "--config",
            str(scenario_file), "--budget", "48", "--seed", "3", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    return json.loads((out / "summary.json").read_text()), out, argv


def test_explicit_model_equals_random_model():
    """For the parameters the random model drew, the explicit model blows the same wind (the
    amplitude fraction recovered through the length- and direction-scaled bound)."""
    kw = {"dt": 0.01, "airspeed": 5.0, "altitude": 1.0, "axis_azimuth": 30.0,
          "onset": (0.2, 1.2), "length": (1.0, 4.0), "hold": (0.0, 2.0)}  # fmt: skip
    rnd = one_minus_cosine(**kw)
    exp = explicit_one_minus_cosine(dt=0.01, airspeed=5.0, altitude=1.0, axis_azimuth=30.0)
    shape = peak_shape(1.0, "dryden_increment", 30.0)
    for i in range(4):
        s = rnd.init(jax.random.key(i), 2.0)
        vm = jnp.linalg.norm(s.peak)
        a = vm / (2.0 * peak_factor(shape, s.length, s.peak / vm))
        assert 0.5 - 1e-6 <= float(a) <= 1.0 + 1e-6  # inside the amplitude interval
        p = OneMinusCosineParams(a, s.length, s.hold, s.onset, s.peak / vm)
        e = exp.init(p, 2.0)
        w_r, w_e = [], []
        for _ in range(200):
            a, s = rnd.step(s)
            b, e = exp.step(e)
            w_r.append(a)
            w_e.append(b)
        # the same step function; the peak goes through |peak| and back: float32 rounding
        np.testing.assert_allclose(np.array(w_e), np.array(w_r), rtol=1e-6, atol=1e-6)
        assert np.max(np.abs(np.array(w_r))) > 0.5  # the gust happened inside 2 s


def test_variables_stay_in_bounds(scenario_file):
    family = one_minus_cosine_family(load_scenario(scenario_file))
    z = 50.0 * sample_variables(family, jax.random.key(0), 256)  # far outside +-Z_CLIP
    p = to_params(family, z)
    for k, name in enumerate(("amplitude", "length", "hold", "onset")):
        v = np.asarray(getattr(p, name))  # the bounds in float32, as the random model draws
        assert np.all(v >= np.float32(family.lo[k])) and np.all(v <= np.float32(family.hi[k]))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(p.direction), axis=1), 1.0, rtol=1e-6)
    assert len(grid_variables(family, 1000)) <= 1000
    b = split_budget(1000)
    assert b.n_random + 2 * b.n_starts * b.iterations + b.n_refine == 1000


def test_family_bound_follows_the_wind_axis_and_the_scaling(tmp_path):
    """The searched family takes the scenario's path altitude and [wind] direction as the
    scaling's altitude and u axis; the reported amplitude is a x intensity x F(d_m, n): a gust
    along the wind (+y here) scales with the longitudinal Dryden increment, one from above with
    the vertical; `box` reports a x intensity."""
    from coaxjax.worst_case.discrete import params_record

    text = SCENARIO.replace("direction = 0.0", "direction = 90.0")
    for scaling in ("dryden_increment", "box"):
        path = tmp_path / f"{scaling}.toml"
        path.write_text(
            text.replace('direction = "sphere"', f'direction = "sphere"\nscaling = "{scaling}"')
        )
        family = one_minus_cosine_family(load_scenario(path))
        assert (family.altitude, family.axis_azimuth, family.scaling) == (1.0, 90.0, scaling)
        z = np.zeros(7)  # sigmoid(0): the middle of every interval: a = 0.75, d_m = 2.5 m
        for n, L, ratio, transverse in (((0, 1, 0), 23.0548, 1.96298, False),
                                        ((0, 0, 1), 3.048, 1.0, True)):  # fmt: skip
            z[4:] = n
            rec = params_record(family, z)
            r = 2.5 / L
            rho = (1 - r / 2) * np.exp(-r) if transverse else np.exp(-r)
            f = ratio * np.sqrt(1 - rho) if scaling == "dryden_increment" else 1.0
            assert rec["amplitude"] == pytest.approx(0.75 * 2.0 * f, rel=1e-5)


def test_gradient_matches_central_differences(scenario_file):
    """Forward-mode gradient of l2_error_roll through the closed loop vs central differences
    of the exact law (PD has no sign function, so the smoothed and exact laws coincide)."""
    scenario = load_scenario(scenario_file)
    family = one_minus_cosine_family(scenario)
    gains = ctl.default_gains("pd")
    key = realisation_keys(0, 0, np.arange(1))[0]
    fns = make_discrete_functions(scenario, "pd", gains, family, "l2_error_roll", key)
    z = np.array(sample_variables(family, jax.random.key(7), 1), np.float32)
    z[0, :4] = np.clip(z[0, :4], -1.5, 1.5)  # away from the flat sigmoid tails
    v, g = fns.gradient(jnp.asarray(z))
    assert np.isfinite(v[0]) and v[0] > 0
    h = 1e-2  # central differences: truncation O(h^2) ~ 1e-4 relative; float32 noise of
    # the metric (~1e-6 relative) / h ~ 1e-4: 2 % of the largest component is well above both
    for j in active_variables(family):
        zp, zm = z.copy(), z.copy()
        zp[0, j] += h
        zm[0, j] -= h
        fp = float(np.asarray(fns.evaluate(jnp.asarray(np.repeat(zp, 64, 0)))[0])[0])
        fm = float(np.asarray(fns.evaluate(jnp.asarray(np.repeat(zm, 64, 0)))[0])[0])
        fd = (fp - fm) / (2 * h)
        scale = float(np.max(np.abs(np.asarray(g[0]))))
        assert abs(float(g[0, j]) - fd) <= 0.02 * scale, (j, float(g[0, j]), fd)


def test_search_beats_random_search_at_equal_budget(run):
    summary, _, _ = run
    r = summary["controllers"]["pd"]
    assert r["simulations"] == r["random_search_simulations"] == 48
    assert r["grid_simulations"] <= 48
    assert r["search_worst"] > r["random_search_worst"]
    assert r["search_worst"] >= r["search_phases"]["random"]  # ascent never loses the best
    assert r["found_by"] == "search"


def test_replay_reproduces_the_worst_metric(run, tmp_path):
    summary, out, _ = run
    r = summary["controllers"]["pd"]
    argv = ["simulate", "--config", str(out / "worst_pd.toml"), "--controller", "pd",
            "--seed", "3", "--out", str(tmp_path / "replay")]  # fmt: skip
    assert main(argv) == 0
    replay = json.loads((tmp_path / "replay" / "summary.json").read_text())
    value = replay["controllers"]["pd"]["l2_error_roll"]
    # the same one-lane code as the reported value: equal to float32 rounding (ulp ~ 6e-8)
    assert value == pytest.approx(r["worst_metric"], rel=1e-6)
    # and the search's own (N-lane batch) value: the same loop, float32 rounding of 1e3 steps
    assert value == pytest.approx(r["search_worst"], rel=1e-4)
    for k in ("amplitude", "length", "hold", "onset", "direction"):
        assert k in r
    # the summary says how far the replay is from the search's value: rounding here, no warning
    assert abs(r["replay_difference"]) < 1e-4
    assert not [w for w in summary["warnings"] if "replay of its worst gust" in w]


def test_a_replay_far_from_the_search_is_named_in_a_warning():
    """A law whose flight is chaotic in the gust (the ES-tuned printed HOSM on the realistic
    loop: 3.418 replayed against 3.875 found) gets a warning naming it and the difference;
    agreement within REPLAY_TOLERANCE, or a failure, gets none."""
    from coaxjax.worst_case import REPLAY_TOLERANCE, replay_difference, replay_warnings

    d = replay_difference(3.418, 3.875)
    assert d == pytest.approx(-0.1179, abs=1e-4)
    assert replay_difference(None, 3.0) is None and replay_difference(3.0, None) is None
    row = {"metric": "l2_error_roll", "unit": "deg", "worst_metric": 3.418}
    per = {
        "hosm": row | {"replay_difference": d},
        "pd": row | {"replay_difference": 0.5 * REPLAY_TOLERANCE},
        "smc": row | {"replay_difference": None},
    }
    (w,) = replay_warnings(per)
    assert w.startswith("hosm: ") and "-11.8%" in w and "3.418 deg" in w
    assert replay_warnings({"pd": {"worst_metric": 1.0}}) == []  # a record without the field


def test_resume_keeps_finished_controllers_and_refuses_a_used_dir(run, capsys):
    summary, out, argv = run
    assert main(argv) == 2  # DIR holds a run
    assert "--resume" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0
    again = json.loads((out / "summary.json").read_text())
    assert (
        again["controllers"]["pd"]["worst_metric"] == summary["controllers"]["pd"]["worst_metric"]
    )


def test_a_damaged_controller_file_is_searched_again_with_a_warning(run, tmp_path, capsys):
    """A finished controller's arrays (DIR/controllers/<name>.npz) whose bytes differ from the
    sha256 in DIR/run.json: --resume searches it again (the same worst gust) and says so."""
    import shutil

    summary, ref, argv = run
    out = tmp_path / "copy"
    shutil.copytree(ref, out)
    arrays = out / "controllers" / "pd.npz"
    arrays.write_bytes(b"PK\x03\x04 garbage")
    args = [a if a != str(ref) else str(out) for a in argv]
    assert main([*args, "--resume"]) == 0
    again = json.loads((out / "summary.json").read_text())
    (warning,) = again["warnings"]
    assert str(arrays) in warning and "pd computed again" in warning
    worst = summary["controllers"]["pd"]["worst_metric"]
    assert again["controllers"]["pd"]["worst_metric"] == worst
    capsys.readouterr()


def test_failure_margin_ranks_as_its_minimum():
    """The search maximises minus the margin (a failure, +inf, above everything); values are
    reported back as margins, a failure as None."""
    from coaxjax.metrics import Metrics
    from coaxjax.worst_case.search import objective, reported

    z = jnp.zeros(3)
    fields = {k: z for k in Metrics._fields}
    m = Metrics(**{**fields, "failure_margin": jnp.array([0.5, 0.2, jnp.nan]),
                   "l2_error_roll": jnp.array([1.0, 3.0, jnp.nan]),
                   "failed": jnp.array([False, False, True])})  # fmt: skip
    v = np.asarray(objective(m, "failure_margin"))
    assert v[1] > v[0] and v[2] == np.inf  # smaller margin = worse; failure worst of all
    assert reported(float(v[1]), "failure_margin") == pytest.approx(0.2)
    assert reported(np.inf, "failure_margin") is None
    w = np.asarray(objective(m, "l2_error_roll"))
    assert w[1] > w[0] and reported(float(w[1]), "l2_error_roll") == 3.0


@pytest.mark.parametrize(
    "flags, word",
    [
        (["--metric", "bogus"], "--metric"),
        (["--gust", "sinusoid"], "--gust"),
        (["--controller", "nope"], "--controller"),
        (["--budget", "2"], "--budget"),
        (["--exceedance", "0.5"], "--exceedance"),  # beta = 0: no design point
    ],
)
def test_bad_input_one_line_exit_2(flags, word, scenario_file, tmp_path, capsys):
    argv = {"--controller": "pd", "--gust": "one_minus_cosine", "--config": str(scenario_file),
            "--out": str(tmp_path / "o")}  # fmt: skip
    for f, v in zip(flags[::2], flags[1::2], strict=True):
        argv[f] = v
    assert main(["worst-case", *[x for kv in argv.items() for x in kv]]) == 2
    err = capsys.readouterr().err.strip()
    assert word in err and "\n" not in err and "Traceback" not in err


TURBULENCE = """
[scenario]
name = "wc_turb"
duration = 0.5
vehicle = "coax"
[path]
kind = "hover"
center = [0.0, 0.0, 1.0]
altitude = 1.0
[gust]
model = "dryden"
intensity = "light"
drag = true
[wind]
speed = "from_intensity"
reference = "W20"
direction = 0.0
"""


def test_turbulence_gradient_on_the_design_point_sphere(tmp_path):
    """Reverse-mode gradient over the Dryden filters' white noise xi vs a central difference
    along a random direction, on the inverse-FORM sphere ||xi|| = beta = Phi^-1(1 - p) (scipy's
    normal quantile)."""
    from scipy.stats import norm

    from coaxjax.noise_space import gust_noise_shape
    from coaxjax.worst_case import turbulence as wt

    path = tmp_path / "t.toml"
    path.write_text(TURBULENCE)
    scenario = load_scenario(path)
    shape = gust_noise_shape(scenario)
    r = wt.reliability_index(0.01)
    assert norm.cdf(-r) == pytest.approx(0.01, rel=1e-9) and wt.form_probability(r) == (
        pytest.approx(0.01, rel=1e-9))  # fmt: skip
    space = wt.turbulence_space(shape, r)
    xi = space.sample(jax.random.key(1), 2)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(xi).reshape(2, -1), axis=1), r, 1e-5)
    key = realisation_keys(0, 0, np.arange(1))[0]
    fns = wt.make_turbulence_functions(
        scenario, "pd", ctl.default_gains("pd"), "l2_error_roll", key
    )
    v, g = fns.gradient(xi)
    u = np.array(jax.random.normal(jax.random.key(2), xi.shape))
    u /= np.linalg.norm(u[0])
    h = 0.05  # 2 % of |xi| = 2.33: float32 noise / h and O(h^2) truncation are < 1e-3 of
    # the derivative here; 2 % leaves room for the metric's own rounding
    lanes = lambda x: jnp.asarray(np.repeat(np.asarray(x)[:1], 64, 0))  # noqa: E731
    fp = float(np.asarray(fns.evaluate(lanes(xi + h * u))[0])[0])
    fm = float(np.asarray(fns.evaluate(lanes(xi - h * u))[0])[0])
    fd = (fp - fm) / (2 * h)
    ad = float(np.sum(np.asarray(g[0]) * u[0]))
    assert abs(ad - fd) <= 0.02 * abs(ad) + 1e-6, (ad, fd)
    assert float(v[0]) == pytest.approx(float(np.asarray(fns.evaluate(lanes(xi))[0])[0]), 1e-5)


def test_form_design_point_of_a_linear_response():
    """A metric linear in xi, m = c . xi (d = 250): the largest metric on ||xi|| = beta is
    beta |c| at xi* = beta c / |c| (the design point; FORM is exact here: P(m > beta |c|) =
    Phi(-beta)). The search (budget 200, on the sphere's own step sizes) finds that value
    within 1 % and the direction within 0.1 rad; the failure line search along xi* finds the
    failure {m > b0} at r = b0 / |c| (its exact reliability index) within its grid step."""
    import importlib

    from scipy.stats import norm

    from coaxjax.worst_case import turbulence as wt

    ws = importlib.import_module("coaxjax.worst_case.search")  # the package exports `search`
    shape = (50, 5)
    c = np.asarray(jax.random.normal(jax.random.key(3), shape), np.float32)
    cn = float(np.linalg.norm(c))
    b0 = 3.0 * cn  # a failure at beta = 3

    def values(z):
        v = jnp.sum(z * c, axis=(1, 2))
        return jnp.where(v > b0, jnp.inf, v)  # +inf: failed (as `objective` reports it)

    fns = ws.SearchFunctions(
        evaluate=jax.jit(lambda z: (values(z), None)),
        gradient=jax.jit(lambda z: (jnp.sum(z * c, axis=(1, 2)), jnp.broadcast_to(c, z.shape))),
    )
    beta = wt.reliability_index(0.01)
    found = ws.search(fns, wt.turbulence_space(shape, beta), 200, seed=0)
    assert found["value"] == pytest.approx(beta * cn, rel=1e-2)
    angle = np.arccos(np.sum(found["z"] * c) / (np.linalg.norm(found["z"]) * cn))
    assert angle < 0.1, angle
    assert norm.sf(found["value"] / cn) == pytest.approx(0.01, rel=0.1)  # exact for a linear m
    fail = wt.most_probable_failure(fns, found["z"])
    step = wt.FAILURE_MAX_BETA / ws.EVAL_LANES**2  # the second pass's resolution
    assert fail["failure_beta"] == pytest.approx(b0 / cn / np.cos(angle), abs=2 * step)


@pytest.fixture(scope="module")
def turbulence_run(tmp_path_factory):
    """One `coaxjax worst-case --gust dryden --metric failure_margin` run (pd, budget 8, a 0.5 s
    flight): the margin is searched as its minimum."""
    base = tmp_path_factory.mktemp("wc_turb")
    path = base / "t.toml"
    path.write_text(TURBULENCE)
    out = base / "run"
    argv = ["worst-case", "--controller", "pd", "--gust", "dryden", "--config", str(path),
            "--budget", "8", "--seed", "2", "--metric", "failure_margin",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    return json.loads((out / "summary.json").read_text()), out, path


def test_turbulence_replay_through_the_cli(turbulence_run, tmp_path):
    """worst_<c>.toml names the worst xi as its [gust] noise_file; `coaxjax simulate --config`
    flies it to worst_metric (the same one-lane code) and to the search's N-lane value."""
    summary, out, _ = turbulence_run
    r = summary["controllers"]["pd"]
    assert r["replay"]["config"] == "worst_pd.toml" and r["replay"]["noise"] == "worst_pd_xi.npy"
    argv = ["simulate", "--config", str(out / "worst_pd.toml"), "--controller", "pd",
            "--seed", "2", "--out", str(tmp_path / "replay")]  # fmt: skip
    assert main(argv) == 0
    replay = json.loads((tmp_path / "replay" / "summary.json").read_text())
    value = replay["controllers"]["pd"]["failure_margin"]
    assert r["metric"] == "failure_margin" and 0.0 < value < 1.0
    assert value == pytest.approx(r["worst_metric"], rel=1e-6)  # float32 rounding (6e-8 ulp)
    # the N-lane batch value of the point reported (the search's or the random search's): the
    # same loop, float32 rounding over 500 steps
    found = {"search": r["search_worst"], "random": r["random_search_worst"]}[r["found_by"]]
    assert value == pytest.approx(found, rel=1e-4)
    assert replay["scenario"]["gust_noise_file"] == str((out / "worst_pd_xi.npy").resolve())
    # searched as its minimum: the reported worst is the smallest margin the search evaluated
    history = np.load(out / "worst_case.npz")["pd/search_history"]
    assert r["search_worst"] == pytest.approx(float(np.min(history)), rel=1e-6)
    assert r["search_worst"] <= r["search_phases"]["random"]


def test_noise_file_of_the_key_normals_is_the_key_driven_run(tmp_path):
    """A noise file holding the normals the key-driven Dryden draws for realisation 0 of a seed
    (noise_space.gust_normals) flies exactly the turbulence of `simulate --seed` on that seed,
    whatever seed the replay runs with: the noise-driven filters reproduce the key-driven ones
    bit for bit."""
    from coaxjax.noise_space import gust_normals
    from coaxjax.simulate import simulate_one

    path = tmp_path / "t.toml"
    path.write_text(TURBULENCE)
    scenario = load_scenario(path)
    gains = ctl.default_gains("pd")
    key = realisation_keys(5, 0, np.arange(1))
    np.save(tmp_path / "xi.npy", np.asarray(gust_normals(scenario, key)[0], np.float32))
    replay = tmp_path / "replay.toml"
    replay.write_text(TURBULENCE.replace("drag = true", 'drag = true\nnoise_file = "xi.npy"'))
    m_key, t_key = simulate_one(scenario, "pd", gains, 5)
    # flown with another seed: were the file ignored, seed 6's turbulence would differ (the
    # ideal loop draws nothing else from the key, so the metrics must be seed 5's too)
    m_file, t_file = simulate_one(load_scenario(replay), "pd", gains, 6)
    np.testing.assert_array_equal(t_file["wind"], t_key["wind"])
    np.testing.assert_equal(m_file, m_key)  # NaN failure_time equal to NaN


@pytest.mark.parametrize(
    "content, noise_file, word",
    [
        (np.zeros((10, 5), np.float32), "xi.npy", "shape (10, 5)"),
        (np.full((51, 5), np.nan, np.float32), "xi.npy", "non-finite"),
        (None, "missing.npy", "cannot read"),
        (np.zeros((51, 5), np.float32), "xi.npy|one_minus_cosine", "only for turbulence"),
    ],
)
def test_bad_noise_file_one_line_exit_2(content, noise_file, word, tmp_path, capsys):
    """A noise file of the wrong shape, with NaN, missing, or on a non-turbulence gust: one
    line naming gust.noise_file and what is allowed, exit 2."""
    name, _, model = noise_file.partition("|")
    if content is not None:
        np.save(tmp_path / name, content)
    text = TURBULENCE.replace("drag = true", f'drag = true\nnoise_file = "{name}"')
    if model:
        text = text.replace('model = "dryden"', f'model = "{model}"')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    argv = ["simulate", "--config", str(path), "--controller", "pd", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "gust.noise_file" in err and word in err, err
    assert "\n" not in err and "Traceback" not in err


def test_gains_flag_searches_those_gains_and_the_replay_names_them(
    scenario_file, run, tmp_path, capsys
):
    """`--gains FILE` (e.g. a tuning's gains_w<i>.toml) replaces the scenario's gains: the
    summary reports them, the request records the file's digest, the replay TOML names the
    file and replays the reported metric with them; a missing file, or one without the
    controller, is bad input (exit 2, one line)."""
    from coaxjax import results

    default = run[0]["gains"]["pd"]["pd"]  # {roll: {kp, kd}, pitch: {...}}
    stiff = {"pd": {a: {k: 2.0 * v for k, v in g.items()} for a, g in default.items()}}
    gains = results.write_toml(tmp_path / "stiff.toml", stiff)
    out = tmp_path / "stiff"
    argv = ["worst-case", "--controller", "pd", "--gust", "one_minus_cosine", "--config",
            str(scenario_file), "--budget", "16", "--seed", "3", "--gains", str(gains),
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    for axis, g in stiff["pd"].items():  # float32 gains: equal to rounding
        assert s["gains"]["pd"]["pd"][axis] == pytest.approx(g, rel=1e-6)
    assert s["request"]["gains"] == str(gains) and len(s["request"]["gains_sha256"]) == 64
    replay_cfg = out / "worst_pd.toml"
    assert str(gains.resolve()) in replay_cfg.read_text()
    assert main(["simulate", "--config", str(replay_cfg), "--controller", "pd", "--seed", "3",
                 "--out", str(tmp_path / "replay")]) == 0  # fmt: skip
    replay = json.loads((tmp_path / "replay" / "summary.json").read_text())
    r = s["controllers"]["pd"]  # the replay runs the stiff gains: the same one-lane value
    assert replay["controllers"]["pd"]["l2_error_roll"] == pytest.approx(
        r["worst_metric"], rel=1e-6
    )
    pid_only = results.write_toml(
        tmp_path / "pid.toml", ctl.gains_to_dict("pid", ctl.default_gains("pid"))
    )
    capsys.readouterr()
    for bad, word in ((tmp_path / "none.toml", "--gains"), (pid_only, "no gains for pd")):
        argv2 = [*argv[:-4], "--gains", str(bad), "--out", str(tmp_path / "o")]
        assert main(argv2) == 2
        err = capsys.readouterr().err.strip()
        assert word in err and "\n" not in err and "Traceback" not in err
        assert not (tmp_path / "o").exists()


def test_search_finds_the_tuned_1_cosine_gust_of_a_band_pass_response():
    """A known optimum inside the box: the RMS over 20 s of a band-pass response y'' + 2 zeta
    w y' + w^2 y = w u' (w = 2 rad/s, zeta = 0.2, zero DC gain) to a 1-cosine gust u = c . V_m
    d(t) along the unit direction d, swept at 5 m/s. The worst amplitude is the largest and the
    worst direction c / |c| (the response is linear in V_m d), but the worst length is the
    one tuned to the resonance, inside [2, 40] m (a short gust has little energy, a long one
    has it below the band). The reference: scipy.signal.lsim of the same transfer function on a
    0.005 s grid, maximised over the length by scipy.optimize.minimize_scalar. The search of
    `coaxjax worst-case` (1000 simulations, the command's default budget; the 1-cosine
    family's variables and steps) finds that value within 1 %, that length within 5 % and the
    direction +-c / |c| within 0.05 rad (the RMS is even in the gust's sign)."""
    import importlib

    import scipy.optimize
    import scipy.signal

    from coaxjax.gusts.discrete import one_minus_cosine_profile
    from coaxjax.worst_case.discrete import Family, discrete_space, to_params

    ws = importlib.import_module("coaxjax.worst_case.search")  # the package exports `search`
    w, zeta, V, T = 2.0, 0.2, 5.0, 20.0
    c = np.array([0.6, -0.8, 0.0])
    family = Family(np.array([0.5, 2.0, 0.0, 2.0]), np.array([1.0, 40.0, 0.0, 2.0]), "sphere",
                    1.5, V)  # fmt: skip
    # exact discretisation of the state-space form at dt (zero-order hold on u)
    dt = 0.01
    A = np.array([[0.0, 1.0], [-(w**2), -2.0 * zeta * w]])
    B, C = np.array([[0.0], [1.0]]), np.array([[0.0, w]])
    Ad, Bd, Cd, _, _ = scipy.signal.cont2discrete((A, B, C, np.zeros((1, 1))), dt)
    t = np.arange(0.0, T, dt)

    def rms(z):  # (n, 7) -> (n,)
        p = to_params(family, z)
        u = (p.direction @ jnp.asarray(c, jnp.float32)) * p.amplitude * family.intensity
        prof = one_minus_cosine_profile(V * (t[None] - p.onset[:, None]), p.length[:, None],
                                        p.hold[:, None])  # fmt: skip
        uu = u[:, None] * prof  # (n, steps)

        def body(x, uk):
            y = (jnp.asarray(Cd, jnp.float32) @ x)[0]
            return jnp.asarray(Ad, jnp.float32) @ x + jnp.asarray(Bd, jnp.float32) * uk, y

        def one(us):
            return jnp.sqrt(jnp.mean(jax.lax.scan(body, jnp.zeros((2, 1)), us)[1] ** 2))

        return jax.vmap(one)(uu)

    fns = ws.SearchFunctions(
        evaluate=jax.jit(lambda z: (rms(z), None)),
        gradient=jax.jit(lambda z: (rms(z), jax.grad(lambda q: jnp.sum(rms(q)))(z))),
    )
    found = ws.search(fns, discrete_space(family), 1000, seed=0)

    fine = np.arange(0.0, T, 0.005)
    sys_c = scipy.signal.lti(A, B, C, np.zeros((1, 1)))

    def reference(length):  # the worst amplitude and direction: V_m |c|
        x = V * (fine - 2.0)
        rise = np.clip(x / length, 0.0, 1.0)
        fall = np.clip((2.0 * length - x) / length, 0.0, 1.0)
        u = 1.5 * np.linalg.norm(c) * 0.5 * (1.0 - np.cos(np.pi * np.minimum(rise, fall)))
        y = scipy.signal.lsim(sys_c, u, fine)[1]
        return float(np.sqrt(np.mean(y**2)))

    best = scipy.optimize.minimize_scalar(lambda d: -reference(d), bounds=(2.0, 40.0),
                                          method="bounded", options={"xatol": 1e-3})  # fmt: skip
    assert 3.0 < best.x < 39.0  # the reference optimum is inside the box (not a corner)
    assert found["value"] == pytest.approx(-best.fun, rel=1e-2)
    p = to_params(family, jnp.asarray(found["z"])[None])
    assert float(p.length[0]) == pytest.approx(best.x, rel=0.05)
    cos = abs(float(np.asarray(p.direction)[0] @ c)) / np.linalg.norm(c)
    assert np.arccos(min(cos, 1.0)) < 0.05


def test_bound_probes_move_one_scalar_to_a_bound_or_mirror_the_direction():
    """The search's probes of the incumbent: each active scalar at its lower and its upper
    bound (the others kept), and the direction mirrored in x, y and z on the sphere; an inactive
    scalar (hold fixed here) is not probed."""
    from coaxjax.worst_case.discrete import Z_CLIP, Family, bound_probes, to_params

    family = Family(np.array([0.5, 2.0, 1.0, 1.0]), np.array([1.0, 20.0, 1.0, 8.0]), "sphere",
                    2.0, 5.0)  # fmt: skip
    z = jnp.asarray([0.3, -0.4, 0.0, 1.1, 0.6, 0.0, 0.8], jnp.float32)
    zp = np.asarray(bound_probes(family)(z))
    assert zp.shape == (3 * 2 + 3, 7)
    p = to_params(family, jnp.asarray(zp))
    # at the bounds to within the logit clip: sigmoid(-Z_CLIP) = 0.25 % of the interval
    np.testing.assert_allclose(np.asarray(p.amplitude)[:2], [0.5, 1.0], atol=0.0025 * 0.5)
    np.testing.assert_allclose(np.asarray(p.length)[2:4], [2.0, 20.0], atol=0.0025 * 18)
    np.testing.assert_allclose(np.asarray(p.onset)[4:6], [1.0, 8.0], atol=0.0025 * 7)
    assert np.all(np.abs(zp[:6, :4][np.arange(6), [0, 0, 1, 1, 3, 3]]) == Z_CLIP)
    np.testing.assert_allclose(zp[6:, 4:], [[-0.6, 0, 0.8], [0.6, 0, 0.8], [0.6, 0, -0.8]],
                               atol=1e-6)  # fmt: skip
