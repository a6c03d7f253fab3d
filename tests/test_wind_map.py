"""Mean wind x intensity sweeps (`[sweep] mean_winds`): each grid cell is bitwise the cell of
a 1-D sweep whose scenario fixes that mean wind; cells where Taylor's hypothesis fails are not
flown and poison nothing; chunk-size invariance; the outputs; bad grids exit 2."""

import json
from pathlib import Path

import numpy as np
import pytest

from coaxjax.resources import REPO_ROOT
from coaxjax.sweep import load_results, load_sweep, run_sweep

GRID = """
[sweep]
name = "grid"
controllers = ["pd"]
gust = "dryden"
intensities = [0.0, 0.5, 1.0]
mean_winds = [0.0, 4.0, 7.0]
realisations = 6
duration = 0.5
burn_in = 0.5
scenario = "paper"
seed = 3
chunk_size = 6
"""
VARS = ("l2_error_roll", "l2_error_pitch", "l2_effort_roll", "rms_position_error", "failed")


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    d = tmp_path_factory.mktemp("grid")
    (d / "grid.toml").write_text(GRID)
    run_sweep(d / "grid.toml", d / "out", progress=False)
    return d, load_results(d / "out")


def _fixed_wind_scenario(path: Path, speed: float) -> Path:
    """The paper scenario with its [wind] speed fixed at `speed` m/s at the flight altitude."""
    text = (REPO_ROOT / "configs" / "scenarios" / "paper.toml").read_text()
    text = text.replace('speed = "from_intensity"\nreference = "W20"',
                        f'speed = {speed}\nreference = "altitude"')  # fmt: skip
    assert f"speed = {speed}" in text
    path.write_text(text)
    return path


def test_taylor_decides_which_cells_are_flown(grid):
    """sigma_u = 1.96 sigma_w at the paper's 10 ft floor: V >= 5.88 sigma_w. Still air flies
    only calm air; 4 m/s up to 0.5 (2.94 m/s needed); 7 m/s every intensity up to 1.0."""
    _, ds = grid
    want = [[True, False, False], [True, True, False], [True, True, True]]
    assert ds.taylor_holds.values.tolist() == want
    assert dict(ds.sizes) == {"controller": 1, "mean_wind": 3, "intensity": 3, "gain_set": 1,
                              "realisation": 6}  # fmt: skip
    flown = ds.taylor_holds.values[None, :, :, None, None]
    v = ds["l2_error_roll"].values
    assert np.all(np.isnan(v[~np.broadcast_to(flown, v.shape)]))
    assert np.all(np.isfinite(v[np.broadcast_to(flown, v.shape)]))
    assert not ds["failed"].values.any()


def test_a_grid_row_equals_the_1d_sweep_in_that_fixed_wind(grid, tmp_path):
    """Row 7 m/s of the grid (a per-lane wind among six cells) is bitwise the 1-D sweep of the
    same intensities and seed on a scenario whose [wind] fixes 7 m/s at the vehicle (one wind,
    no lane table): same gusts (keys by intensity index), same wind, same numbers."""
    d, ds = grid
    sc = _fixed_wind_scenario(tmp_path / "wind7.toml", 7.0)
    one = GRID.replace("mean_winds = [0.0, 4.0, 7.0]\n", "").replace(
        'scenario = "paper"', f'scenario = "{sc}"'
    )
    (tmp_path / "one.toml").write_text(one)
    assert load_sweep(tmp_path / "one.toml").winds is None  # the fixed-wind path
    run_sweep(tmp_path / "one.toml", tmp_path / "out", progress=False)
    ref = load_results(tmp_path / "out")
    np.testing.assert_allclose(ref.mean_wind.values, 7.0)
    for k in VARS:
        np.testing.assert_array_equal(ds[k].sel(mean_wind=7.0).values, ref[k].values, err_msg=k)


def test_grid_chunk_size_invariance(grid, tmp_path):
    d, ds = grid
    run_sweep(d / "grid.toml", tmp_path, chunk_size=4, progress=False)  # 4 + 2 per cell
    for k in VARS:
        np.testing.assert_array_equal(load_results(tmp_path)[k].values, ds[k].values, err_msg=k)


def test_grid_outputs(grid):
    """summary.json: the grid, per-wind envelope and failure onset (None where nothing is
    flown), the turbulence of every flown cell; summary.csv has the mean wind; the maps."""
    d, ds = grid
    out = d / "out"
    s = json.loads((out / "summary.json").read_text())
    assert s["grid"]["mean_winds"] == [0.0, 4.0, 7.0]
    assert s["grid"]["taylor_holds"] == ds.taylor_holds.values.tolist()
    onset = s["failure_onset"]["intensity"]["pd"]["nominal"]
    assert len(onset) == 3
    # nothing fails: each wind's onset is at least its top intensity flown
    assert [o["intensity"] for o in onset] == [0.0, 0.5, 1.0] and all(o["at_least"] for o in onset)
    per_cell = s["turbulence"]["per_cell"]
    assert per_cell[0][1] is None and per_cell[2][2]["airspeed"] == pytest.approx(7.0)
    assert per_cell[2][2]["sigma_w"] == pytest.approx(1.0)
    assert per_cell[0][0]["sigma_w"] == 0.0  # calm air
    cells = [c for c in s["cells"] if c["metric"] == "l2_error_roll"]
    assert len(cells) == 6 and {c["mean_wind"] for c in cells} == {0.0, 4.0, 7.0}
    for c in cells:
        v = (
            ds["l2_error_roll"]
            .sel(
                controller="pd",
                mean_wind=c["mean_wind"],
                intensity=c["intensity"],
                gain_set="nominal",
            )
            .values
        )
        assert c["mean"] == pytest.approx(float(v.mean()), rel=1e-6)
    header = (out / "summary.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["controller", "mean_wind", "intensity"]
    for q in ("failed", "l2_error_roll", "l2_error_pitch"):
        assert (out / f"wind_map_{q}.png").stat().st_size > 10_000
        assert f"wind_map_{q}.png" in s["files"]
    md = (out / "summary.md").read_text()
    assert "| pd | nominal | 0 | " in md and "| - | - |" in md


@pytest.mark.parametrize(
    "edits, key",
    [
        ((("[0.0, 4.0, 7.0]", "[]"),), "sweep.mean_winds"),
        ((("[0.0, 4.0, 7.0]", "[0.0, -4.0]"),), "sweep.mean_winds[1]"),
        ((("[0.0, 4.0, 7.0]", "[4.0, 0.0]"),), "sweep.mean_winds[1]"),
        ((("[0.0, 4.0, 7.0]", "[4.0, 4.0]"),), "sweep.mean_winds[1]"),
        ((("[0.0, 4.0, 7.0]", '["calm"]'),), "sweep.mean_winds[0]"),
        ((("[0.0, 4.0, 7.0]", "[1000.0]"),), "sweep.mean_winds[0]"),
        ((("[0.0, 4.0, 7.0]", "[1e-300]"),), "sweep.mean_winds[0]"),  # filters break down
        ((("[0.0, 0.5, 1.0]", "[0.5, 0.0]"),), "sweep.intensities"),
        ((("[0.0, 0.5, 1.0]", '[0.5, 1.0]\nwind_of = "light"'),), "sweep.mean_winds"),
        # no cell flown: 1 m/s of mean wind carries no turbulence of 0.5 m/s or more
        ((("[0.0, 4.0, 7.0]", "[1.0]"), ("[0.0, 0.5, 1.0]", "[0.5, 1.0]")), "sweep.mean_winds"),
    ],
)
def test_bad_grids_exit_2_and_touch_nothing(refused_untouched, edits, key):
    text = GRID
    for edit in edits:
        text = text.replace(*edit)
    refused_untouched(text, key)


def test_frozen_fields_are_not_flown_in_still_air(tmp_path):
    """A 1-cosine gust is a frozen field too: in still air only its zero intensity is flown;
    a steady (constant) gust needs no sweep speed and is flown everywhere."""
    for gust, want in (("one_minus_cosine", [True, False, False]), ("constant", [True] * 3)):
        path = tmp_path / f"{gust}.toml"
        path.write_text(GRID.replace('gust = "dryden"', f'gust = "{gust}"'))
        assert load_sweep(path).taylor_holds()[0].tolist() == want


def test_a_sweep_without_mean_winds_flies_every_intensity():
    spec = load_sweep("smoke")
    assert spec.taylor_holds().tolist() == [[True] * len(spec.intensities)]


def test_shipped_wind_map_loads():
    spec = load_sweep("wind_map")
    assert len(spec.mean_winds) >= 5 and len(spec.intensities) >= 5
    assert max(spec.intensities) >= 2.31 and spec.taylor_holds().any(axis=0).all()


@pytest.mark.parametrize(
    "airspeed, intensity, holds",
    [(0.5, 0.0, True), (2.9, 0.5, False), (3.0, 0.5, True), (5.8, 1.0, False),
     (6.0, 1.0, True)],
)  # fmt: skip
def test_taylor_holds_at_three_sigma_u(airspeed, intensity, holds):
    """`taylor_holds` (which decides a grid cell is not flown) at both sides of V = 3 sigma_u,
    sigma_u = 1.96 sigma_w at the 10 ft floor (MIL-F-8785C): 2.94 m/s at sigma_w = 0.5, 5.88
    at 1.0; check_taylor refuses exactly where it is False; not a turbulence model: True."""
    from coaxjax.gusts import check_taylor, taylor_holds
    from coaxjax.validation import ConfigError

    opts = {"airspeed": airspeed, "altitude": 3.048}
    assert taylor_holds("dryden", intensity, **opts) is holds
    if holds:
        check_taylor("dryden", intensity, "x", "k", **opts)
    else:
        with pytest.raises(ConfigError, match="Taylor"):
            check_taylor("dryden", intensity, "x", "k", **opts)
    assert taylor_holds("one_minus_cosine", intensity, **opts)


def test_a_cell_with_a_bad_setting_is_refused_not_left_unflown():
    """Only Taylor's hypothesis makes a cell "not flown": any other bad setting of a cell's
    scenario is a ConfigError naming it."""
    from coaxjax.config import load_scenario
    from coaxjax.validation import ConfigError

    sc = load_scenario("paper")
    assert sc.in_mean_wind(4.0, 0.5, "g.toml", "sweep.mean_winds") is not None  # flown
    assert sc.in_mean_wind(4.0, 1.0, "g.toml", "sweep.mean_winds") is None  # V < 3 sigma_u
    bad = sc.replace(gust_options=(("altitude", -5.0),))
    with pytest.raises(ConfigError, match="altitude") as err:
        bad.in_mean_wind(4.0, 0.5, "g.toml", "sweep.mean_winds[1]")
    assert (err.value.source, err.value.key) == ("g.toml", "sweep.mean_winds[1]")
