"""`coaxjax simulate` and `coaxjax paper` end to end on a short scenario, and their bad input."""

import json

import numpy as np
import pytest

from coaxjax.cli import main
from coaxjax.metrics import METRIC_KEYS

SHORT = """
[scenario]
name = "short"
duration = 1.0
vehicle = "coax"
[path]
kind = "paper"
[gust]
model = "dryden"
intensity = "moderate"
"""


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "short.toml"
    p.write_text(SHORT)
    return p


def test_simulate_writes_metrics_trajectory_and_figures(short, tmp_path):
    assert main(["simulate", "--config", str(short), "--controller", "smc2", "--out",
                 str(tmp_path)]) == 0  # fmt: skip
    s = json.loads((tmp_path / "summary.json").read_text())
    m = s["controllers"]["smc2"]
    assert set(METRIC_KEYS) <= set(m) and m["failed"] is False
    assert s["scenario"]["gust"] == "dryden" and s["scenario"]["intensity"] > 0
    z = np.load(tmp_path / "trajectory.npz")
    assert z["smc2/state"].shape == (100, 12)  # 1 s at the 100 Hz record rate
    for f in ("fig02_roll.png", "fig10_pitch.png", "fig07_roll_smc2.png", "fig21_path3d.png"):
        assert (tmp_path / f).stat().st_size > 1000


def test_paper_tables(short, tmp_path):
    assert main(["paper", "--config", str(short), "--realisations", "3", "--out",
                 str(tmp_path)]) == 0  # fmt: skip
    s = json.loads((tmp_path / "summary.json").read_text())
    for t in ("table1", "table2"):
        lines = (tmp_path / f"{t}.csv").read_text().splitlines()
        assert len(lines) == 8 and lines[0].startswith("controller,paper_l2_error")
        assert (tmp_path / f"{t}.md").is_file()
    assert len(s["findings_monte_carlo"]) == 5
    assert all(isinstance(f["holds"], bool) for f in s["findings_nominal"])


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["simulate", "--controller", "lqr"], "unknown controller 'lqr'"),
        (["simulate", "--gust", "tornado"], "unknown gust model 'tornado'"),
        (["simulate", "--config", "/no/such.toml"], "file not found"),
        (["simulate", "--intensity", "-2"], "intensity"),
        (["simulate", "--seed", "x"], "--seed"),
        (["paper", "--realisations", "0"], "--realisations"),
        (["simulate", "--gains", "/no/gains.toml"], "gains.toml"),
    ],
)
def test_bad_input_one_line_exit_2(tmp_path, capsys, argv, fragment):
    out = tmp_path / "o"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and fragment in err, err
    assert not out.exists()
