"""Mean wind, Taylor's hypothesis and the metric window (docs/gusts.md "Mean wind",
docs/closed_loop.md "Metric window")."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from coaxjax import controllers
from coaxjax.cli import main
from coaxjax.config import ConfigError, load_scenario, load_toml, scenario_from_dict
from coaxjax.gusts import make_gust
from coaxjax.gusts.record import gust_record
from coaxjax.rollout import make_batch_rollout, realisation_keys

FT, KT = 0.3048, 1852.0 / 3600.0


def _mil_reference(h_m: float, w20_kt: float):
    """MIL-F-8785C 3.7.2.3 written out here (h in ft, z0 = 2 ft): W(h), sigma_u,v,w, L_u,v,w."""
    h = max(h_m / FT, 10.0)
    W = w20_kt * KT * math.log(h / 2.0) / math.log(20.0 / 2.0)
    sw = 0.1 * w20_kt * KT
    su = sw / (0.177 + 0.000823 * h) ** 0.4
    Lu = h / (0.177 + 0.000823 * h) ** 1.2 * FT
    return W, (su, su, sw), (Lu, Lu, h * FT)


@pytest.mark.parametrize("altitude", [5.0, 60.0])
@pytest.mark.parametrize("preset, w20_kt", [("light", 15.0), ("moderate", 30.0)])
def test_resolved_sigma_L_and_airspeed_match_mil(altitude, preset, w20_kt):
    sc = load_scenario("hover")
    data = load_toml(sc.source)
    data["gust"]["intensity"] = preset
    data["path"]["altitude"] = altitude
    sc = scenario_from_dict(data, sc.source)
    rep = sc.turbulence()
    W, sig, L = _mil_reference(altitude, w20_kt)
    # the MIL formulas are closed forms: agreement to float64 round-off (1e-9 relative)
    assert rep["mean_wind"] == pytest.approx([W, 0.0, 0.0], rel=1e-9, abs=1e-12)
    assert rep["airspeed"] == pytest.approx(W, rel=1e-9)
    assert [rep["sigma_u"], rep["sigma_v"], rep["sigma_w"]] == pytest.approx(sig, rel=1e-9)
    assert [rep["L_u"], rep["L_v"], rep["L_w"]] == pytest.approx(L, rel=1e-9)
    assert rep["altitude"] == pytest.approx(max(altitude, 10 * FT), rel=1e-12)
    assert [rep["T_u"], rep["T_v"], rep["T_w"]] == pytest.approx(np.array(L) / W, rel=1e-9)
    assert rep["taylor_ratio"] >= 3.0


def test_filter_time_constant_uses_reported_airspeed():
    """The sampled u filter is AR(1): corr(u_k, u_k+1) = exp(-dt V / L_u) with the reported V."""
    sc = load_scenario("hover")
    rep = sc.turbulence()
    dt = 0.05  # <= L_w / V / 5 at 10 ft in the moderate wind
    opts = {"altitude": sc.path.altitude, **dict(sc.gust_options)}
    gust = make_gust(sc.gust, dt=dt, **opts)
    keys = jax.random.split(jax.random.key(3), 64)
    u = np.stack([gust_record(gust, k, sc.intensity, 2000)[:, 0] for k in keys])
    u = u - u.mean(axis=1, keepdims=True)
    rho = np.sum(u[:, 1:] * u[:, :-1]) / np.sum(u[:, :-1] ** 2)
    expect = math.exp(-dt * rep["airspeed"] / rep["L_u"])
    old_floor = math.exp(-dt * 2.0 / rep["L_u"])  # what a 2 m/s airspeed floor would give
    # sd of the lag-1 estimate ~ sqrt((1 - rho^2) / n), n = 64 * 1999 pairs: 4 sd
    tol = 4 * math.sqrt((1 - expect**2) / u[:, 1:].size) * 2  # x2: keys' means removed, bias
    assert abs(rho - expect) < tol
    assert abs(old_floor - expect) > 3 * tol  # and the test tells the two apart


def test_mean_wind_reaches_the_plant():
    """W in the plant: drag tilts the vehicle into the wind (pitch -> -atan(D W / (m g))) while
    it holds its position (hover path, 3 s burn-in from rest, no turbulence)."""
    sc = load_scenario("hover").replace(duration=2.0, burn_in=3.0, intensity=0.0)
    from coaxjax.rollout import make_rollout

    run = jax.jit(make_rollout(sc, "pid", record_every=10))
    out = run(controllers.default_gains("pid"), realisation_keys(0, 0, np.arange(1))[0], 0.0)
    theta = np.asarray(out.trajectory.state[:, 7])
    v = sc.vehicle
    # drag D (W - x') at x' -> 0: the position loop (omega_n = 1 rad/s) has settled to ~10 %
    # of its drag offset transient after 3 s, so the mean pitch is within 25 % of the trim
    trim = math.atan(v.drag_xy * sc.mean_wind[0] / (v.mass * v.g))
    assert trim > math.radians(3)
    assert abs(np.mean(theta) + trim) < 0.25 * trim  # pitch down (theta < 0) against +x wind


@pytest.mark.parametrize("ki", [0.0, 0.2])
def test_outer_loop_integral_removes_the_mean_wind_offset(ki):
    """Hover in the mean wind (no turbulence), metrics over 4 s after a 16 s burn-in: the PD
    outer loop holds the drag force D W with a position offset e = D W / (m kp) (its steady
    state), the integral (ki = 0.2 1/s^3: poles -1, -0.4 +- 0.2j of s^3 + kd s^2 + kp s + ki,
    settled to e^-6.4 of the offset in 16 s) removes it: below 2 % of that offset."""
    sc = load_scenario("hover").replace(duration=4.0, burn_in=16.0, intensity=0.0)
    sc = sc.replace(outer_loop=sc.outer_loop._replace(ki=ki))
    from coaxjax.rollout import make_rollout

    run = jax.jit(make_rollout(sc, "pid"))
    m = run(controllers.default_gains("pid"), realisation_keys(0, 0, np.arange(1))[0], 0.0)
    v = sc.vehicle
    offset = v.drag_xy * sc.mean_wind[0] / (v.mass * sc.outer_loop.kp)
    assert offset > 0.5  # m: the offset the integral has to remove
    err = float(m.metrics.rms_position_error)
    if ki:
        assert err < 0.02 * offset, (err, offset)
    else:  # the settled PD: kp e = D (W - x') / m with x' = 0, up to its transient (e^-7)
        assert err == pytest.approx(offset, rel=1e-3)


def _write(tmp_path, text):
    p = tmp_path / "sc.toml"
    p.write_text(text)
    return p


LOW_WIND = """
[scenario]
name = "low"
duration = 2.0
[path]
kind = "hover"
[gust]
model = "dryden"
intensity = "moderate"
[wind]
speed = 5.0
reason = "a test of the Taylor check"
"""


def test_low_airspeed_refused_exit_2_one_line(tmp_path, capsys):
    p = _write(tmp_path, LOW_WIND)
    with pytest.raises(ConfigError, match="Taylor"):
        load_scenario(p)
    rc = main(["simulate", "--config", str(p), "--controller", "pd", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "wind.speed" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_no_wind_refused_and_preset_consistency(tmp_path):
    with pytest.raises(ConfigError, match="0 m/s"):
        load_scenario(_write(tmp_path, LOW_WIND.split("[wind]")[0]))
    bad = LOW_WIND.replace('reason = "a test of the Taylor check"\n', "").replace("5.0", "7.7")
    with pytest.raises(ConfigError, match="wind.speed: W20 = 7.7"):
        load_scenario(_write(tmp_path, bad))
    ok = bad.replace("7.7", '"from_intensity"')
    sc = load_scenario(_write(tmp_path, ok))
    assert sc.mean_wind[0] == pytest.approx(_mil_reference(1.0, 30.0)[0], rel=1e-9)


# ------------------------------------------------------------------ metric window (start-up)
N_STARTUP = 48  # realisations: the paired CI half-width is ~0.3 % at this N (measured)


@pytest.mark.parametrize("law", ["pid", "adaptive_backstepping"])
def test_metric_window_free_of_startup(law):
    """Turbulence filters at rest instead of stationary at the start of the burn-in: the mean L2
    errors over the same realisations change by < 2 %, CI included (paired differences, 95 %).
    Without the burn-in the pitch error moves by ~5 % (docs/closed_loop.md): the test can fail."""
    sc = load_scenario("paper").replace(duration=3.0)
    assert sc.burn_in > 0
    keys = realisation_keys(0, 0, np.arange(N_STARTUP))
    out = {}
    for stationary in (True, False):
        opts = {**dict(sc.gust_options), "stationary_start": stationary}
        s = sc.replace(gust_options=tuple(sorted(opts.items())))
        m = jax.jit(make_batch_rollout(s, law))(controllers.default_gains(law), keys, s.intensity)
        assert not np.any(np.asarray(m.failed))
        out[stationary] = np.stack([np.asarray(m.l2_error_roll), np.asarray(m.l2_error_pitch)])
    for axis in range(2):
        d = out[False][axis] - out[True][axis]
        mean = out[True][axis].mean()
        half = 1.96 * d.std(ddof=1) / math.sqrt(d.size)
        assert abs(d.mean()) + half < 0.02 * mean, (axis, d.mean() / mean, half / mean)


# ------------------------------------------------------------------ the wind of each intensity
PER_INTENSITY = [0.0, 0.5, 2.31]  # calm air, between calm and light, severe


def test_every_intensity_flies_in_its_own_wind_taylor_holds_at_each():
    """speed = "from_intensity": W20 = sigma_w / 0.1 at every intensity (MIL-F-8785C 3.7.2.3,
    written out in `_mil_reference`), so V / sigma_u is the same at every severity and above
    Taylor's 3; intensity 0 is calm air. A fixed wind keeps its speed and refuses what Taylor
    refuses."""
    sc = load_scenario("paper")
    ratios = []
    for x in [0.25, *PER_INTENSITY[1:], 1.54]:
        at = sc.at_intensity(x, "t", "")
        W, sigma, _ = _mil_reference(1.0, x / 0.1 / KT)
        assert at.mean_wind[0] == pytest.approx(W, rel=1e-12) and at.intensity == x
        rep = at.turbulence()
        assert rep["airspeed"] == pytest.approx(W, rel=1e-12)
        assert rep["sigma_u"] == pytest.approx(sigma[0], rel=1e-12)
        ratios.append(rep["taylor_ratio"])
        assert sc.turbulence(x) == rep  # the summary.json block of a sweep's intensity
    assert np.ptp(ratios) < 1e-12 and ratios[0] == pytest.approx(3.56, abs=0.005)
    calm = sc.at_intensity(0.0, "t", "")
    assert calm.mean_wind == (0.0, 0.0, 0.0)
    pinned = sc.pinned_at(0.7716666666666667, "t", "k")
    assert pinned.at_intensity(0.5, "t", "k").mean_wind == sc.mean_wind
    with pytest.raises(ConfigError, match="k: .*Taylor"):
        pinned.at_intensity(1.54, "t", "k")


def test_a_lane_wind_is_bit_identical_to_the_scenario_that_pins_it():
    """One batch mixing three intensities, each lane in its intensity's wind (one program),
    gives every lane the metrics of a batch of the scenario pinned at that wind, bit for bit
    (the chaotic second-order SM included: any change of arithmetic would show)."""
    sc = load_scenario("paper").replace(duration=0.5, burn_in=0.2)
    winds = tuple(sc.at_intensity(x, "t", "") for x in PER_INTENSITY)
    n = 32
    keys = realisation_keys(0, 0, np.arange(3 * n))
    index = np.repeat(np.arange(3, dtype=np.int32), n)
    intensity = np.asarray(PER_INTENSITY, np.float32)[index]
    g = controllers.default_gains("smc2", "paper")
    mixed = jax.jit(make_batch_rollout(sc, "smc2", winds=winds))(
        g, keys, intensity, wind_index=index
    )
    for j, w in enumerate(winds):
        one = jax.jit(make_batch_rollout(w, "smc2"))(g, keys[index == j], np.float32(w.intensity))
        for k in ("l2_error_roll", "l2_error_pitch", "l2_effort_roll", "rms_position_error"):
            got = np.asarray(getattr(mixed, k))[index == j]
            np.testing.assert_array_equal(got, np.asarray(getattr(one, k)), err_msg=f"{k} at {j}")
    with pytest.raises(ValueError, match="wind_index"):
        make_batch_rollout(sc, "smc2", winds=winds)(g, keys, intensity)


@pytest.mark.parametrize("speeds", [(3.5, 5.39, 16.1), tuple(np.linspace(1.0, 16.0, 17))])
def test_tabulated_turbulence_is_each_cells_model_bit_for_bit(speeds):
    """The gust alone: a tabulated model's lane equals the one-wind model built at that lane's
    airspeed, sample for sample, compiled on the lane-minor layout the rollout uses (64 lanes:
    rollout.LANE_BLOCK, full-width vector code); 3 cells select, 17 (> SELECT_MAX_CELLS)
    gather each lane's matrices. The noise-driven form (an envelope's rare-event search) fed
    the normals the key-driven one draws gives the same winds too."""
    from coaxjax.gusts import make_lane_gust
    from coaxjax.gusts.turbulence import key_normals, noise_size, tabulated

    cells = [{"airspeed": float(v), "altitude": 1.0, "axis_azimuth": 0.0} for v in speeds]
    tab = make_lane_gust("dryden", dt=0.01, cells=cells)
    keys = realisation_keys(3, 0, np.arange(64))
    index = (np.arange(64) % len(cells)).astype(np.int32)
    checked = sorted({0, len(cells) // 2, len(cells) - 1})  # the first, a middle, the last cell
    x = np.full(64, 1.2, np.float32)

    def record(model, lane_input, inputs=keys):
        s0 = jax.vmap(model.init, in_axes=(0, 0), out_axes=-1)(inputs, lane_input)
        return jax.lax.scan(lambda s, _: model.step(s)[::-1], s0, None, length=50)[1]

    w = jax.jit(record, static_argnums=0)(tab, (x, index))  # (50, 3, 64)
    for j in checked:
        ref = jax.jit(record, static_argnums=0)(make_gust("dryden", dt=0.01, **cells[j]), x)
        lanes = index == j
        np.testing.assert_array_equal(np.asarray(w)[..., lanes], np.asarray(ref)[..., lanes])
    full = [{"airspeed": None, "altitude": None, **c} for c in cells]
    driven = tabulated("dryden", 0.01, full, driven=True)
    xi = jax.vmap(lambda k: key_normals(k, 50, noise_size("dryden")))(keys)  # (64, 51, n)
    wd = jax.jit(record, static_argnums=0)(driven, (x, index), xi)
    np.testing.assert_array_equal(np.asarray(wd), np.asarray(w))


def test_simulate_at_severe_reports_failures_exit_0(tmp_path, capsys):
    """Moderate and severe turbulence run on both paper scenarios (each in its own wind); a law
    that fails is reported as failed with its failure time, exit 0, never refused."""
    import json

    for config in ("paper", "paper_realistic"):
        out = tmp_path / config
        argv = ["simulate", "--config", config, "--controller", "nested_saturation", "--gust",
                "dryden", "--intensity", "severe", "--out", str(out)]  # fmt: skip
        assert main(argv) == 0, capsys.readouterr().err
        s = json.loads((out / "summary.json").read_text())
        m = s["controllers"]["nested_saturation"]
        m = m.get("metrics", m)
        assert m["failed"] and m["failure_time"] is not None, m
        assert s["turbulence"]["mean_wind"][0] == pytest.approx(_mil_reference(1.0, 45.0)[0])


@pytest.mark.parametrize("ki, fragment", [(1.8, "unstable"), (-0.1, ">= 0"), (0.5, None)])
def test_outer_loop_integral_is_checked_against_routh_hurwitz(ki, fragment):
    """ki must lie in [0, kp kd) (kp = 1, kd = 1.8 in the paper scenario): the key is named."""
    from coaxjax.config import ConfigError, load_toml, resolve_path, scenario_from_dict

    data = load_toml(resolve_path("paper", "scenarios"))
    data["outer_loop"]["ki"] = ki
    if fragment is None:
        assert scenario_from_dict(data, "x.toml").outer_loop.ki == ki
        return
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data, "x.toml")
    assert err.value.key == "outer_loop.ki" and fragment in str(err.value), str(err.value)
