"""`coaxjax gust`: files, summary and exit status 2 with one line and nothing written on bad
input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coaxjax.cli import main
from coaxjax.gusts import gust_parameters, resolve_intensity


def _run(tmp_path, name, *args):
    out = tmp_path / name
    return out, main(["gust", *args, "--out", str(out)])


def test_dryden_record_files_and_summary(tmp_path, capsys):
    args = ["--model", "dryden", "--intensity", "moderate", "--duration", "30", "--dt", "0.01"]
    args += ["--mean-wind", "18.75"]  # the moderate preset's own mean wind at 10 m
    out, rc = _run(tmp_path, "a", *args, "--seed", "3")
    assert rc == 0
    assert "gust.npz" in capsys.readouterr().out
    assert {p.name for p in out.iterdir()} == {"gust.npz", "gust.png", "summary.json"}
    data = np.load(out / "gust.npz")
    assert set(data.files) == {"t", "u", "v", "w"}
    assert all(data[k].shape == (3000,) for k in data.files)
    np.testing.assert_allclose(np.diff(data["t"]), 0.01, rtol=1e-12)
    summary = json.loads((out / "summary.json").read_text())
    expected = gust_parameters(
        "dryden", resolve_intensity("dryden", "moderate"), mean_wind=(18.75, 0.0, 0.0)
    )
    assert summary["turbulence"]["airspeed"] == pytest.approx(18.75, rel=1e-12)
    assert summary["turbulence"]["mean_wind"] == [18.75, 0.0, 0.0]
    assert summary["turbulence"]["sigma_u"] == pytest.approx(expected["sigma"][0], rel=1e-12)
    assert summary["model"] == "dryden" and summary["seed"] == 3
    assert summary["intensity"] == pytest.approx(0.1 * 30 * 1852 / 3600, rel=1e-12)
    assert summary["intensity_preset"] == "moderate"
    np.testing.assert_allclose(summary["sigma"], expected["sigma"], rtol=1e-12)
    np.testing.assert_allclose(summary["length_scale"], expected["length_scale"], rtol=1e-12)
    assert summary["airspeed"] == 18.75 and summary["dt"] == 0.01 and summary["duration"] == 30.0
    # same seed -> bitwise the same record; another seed -> another record
    out_b, rc = _run(tmp_path, "b", *args, "--seed", "3")
    out_c, rc_c = _run(tmp_path, "c", *args, "--seed", "4")
    assert rc == rc_c == 0
    b, c = np.load(out_b / "gust.npz"), np.load(out_c / "gust.npz")
    assert all(np.array_equal(data[k], b[k]) for k in "uvw")
    assert not np.array_equal(data["u"], c["u"])


@pytest.mark.parametrize(
    "args",
    [
        ["--model", "one_minus_cosine", "--intensity", "2.5", "--airspeed", "4"],
        [
            "--model",
            "von_karman",
            "--intensity",
            "uav_light",
            "--altitude",
            "50",
            "--airspeed",
            "10",
        ],
    ],
)
def test_other_models_run(tmp_path, args):
    out, rc = _run(tmp_path, "x", *args, "--duration", "40", "--dt", "0.02")
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["model"] == args[1] and len(summary["sigma"]) == 3
    assert (out / "gust.png").stat().st_size > 0


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--model", "gale"], "allowed: none, constant, sinusoid, step, one_minus_cosine"),
        (["--model", "dryden", "--intensity", "-0.5"], "must be >= 0"),
        (["--model", "dryden", "--intensity", "extreme"], "unknown intensity preset"),
        (["--model", "dryden", "--dt", "2"], "dt must be <="),
        (["--model", "von_karman", "--dt", "0.2"], "dt must be <="),
        (["--model", "dryden", "--duration", "0.1"], "need at least 16"),
        (["--model", "dryden", "--duration", "-5"], "--duration"),
        (["--model", "dryden", "--altitude", "400"], "low-altitude"),
        (["--model", "sinusoid", "--dt", "0.5"], "dt must be <="),
        # Taylor: 4 m/s is below 3 sigma_u = 8.7 m/s of moderate turbulence at 10 m
        (["--model", "dryden", "--intensity", "moderate", "--airspeed", "4"], "Taylor"),
        (["--model", "dryden", "--airspeed", "0"], "0 m/s"),
    ],
)
def test_bad_input_exits_2_one_line_nothing_written(tmp_path, capsys, args, fragment):
    full = {"--duration": "10", "--dt": "0.01", "--airspeed": "10"}
    for flag, value in zip(args[::2], args[1::2], strict=True):
        full[flag] = value
    argv = [x for kv in full.items() for x in kv]
    out, rc = _run(tmp_path, "bad", *argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and fragment in err and "Traceback" not in err
    assert not out.exists()
