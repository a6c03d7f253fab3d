"""`coaxjax simulate` and `coaxjax paper` end to end on a short scenario, and their bad input."""

import json

import numpy as np
import pytest

from coaxjax.cli import main
from coaxjax.findings import PAPER_FINDINGS
from coaxjax.metrics import METRIC_KEYS
from coaxjax.paper import GENUINE_FORMS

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
[wind]
speed = "from_intensity"    # the preset's own W20 = 30 kt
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


@pytest.mark.slow
def test_paper_tables(paper_small):
    out = paper_small / "paper"  # `coaxjax paper` at the paper notebook's small size (conftest)
    s = json.loads((out / "summary.json").read_text())
    for t in ("table1", "table2"):
        lines = (out / f"{t}.csv").read_text().splitlines()
        # the seven laws, then super-twisting, twisting and Levant's 3-sliding beside them
        assert len(lines) == 11 and lines[0].startswith("controller,form,label,paper_l2_error")
        assert [ln.split(",")[0] for ln in lines[8:]] == list(GENUINE_FORMS)
        assert (out / f"{t}.md").is_file()
    assert [f["claim"] for f in s["findings_monte_carlo"]] == [f.claim for f in PAPER_FINDINGS]
    for f in s["findings_monte_carlo"]:
        # holds only if significant after Holm (and Friedman) at 0.05
        assert f["holds"] == (f["p_value"] is not None and f["p_value"] < 0.05)
        assert {"p_value", "effect_size", "ci"} <= set(f)
    # findings.md is rendered from summary.json's records
    md = (out / "findings.md").read_text()
    for f in s["findings_monte_carlo"]:
        assert f"**{f['claim']}: {'holds' if f['holds'] else 'does not hold'}**" in md
    # the nominal findings are the argmin / argmax of the nominal table's values
    rows = s["tables"]["table1"]["rows"][:7]
    err = {r[0]: r[5] for r in rows}
    nominal = s["findings_nominal"][0]
    assert nominal["ours"] == min(err, key=err.get)
    assert nominal["holds"] == (nominal["ours"] == "adaptive_backstepping")


def test_simulate_on_the_realistic_loop_records_what_the_law_saw(short, tmp_path):
    cfg = tmp_path / "short_realistic.toml"
    cfg.write_text(SHORT.replace('name = "short"', 'name = "short"\nloop = "realistic"'))
    assert main(["simulate", "--config", str(cfg), "--controller", "pd", "--out",
                 str(tmp_path)]) == 0  # fmt: skip
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["scenario"]["loop"]["preset"] == "realistic"
    assert s["scenario"]["loop"]["delay_steps"] == 2
    z = np.load(tmp_path / "trajectory.npz")
    assert z["pd/meas_angle"].shape == (100, 2) and z["pd/torque_cmd"].shape == (100, 3)
    assert not np.array_equal(z["pd/meas_angle"], z["pd/state"][:, 6:8])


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
