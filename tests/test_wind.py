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
