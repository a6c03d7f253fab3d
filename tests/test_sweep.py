"""Monte Carlo semantics: chunk-size, device-count and resume invariance (bitwise), failures
flagged and excluded, summary statistics against numpy, and bad sweep files."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from coaxjax.sweep import load_results, run_sweep

SWEEP = """
[sweep]
name = "t"
controllers = ["pd", "smc"]
gust = "dryden"
intensities = [0.0, "light"]
realisations = 6
duration = 0.5
burn_in = 0.5
scenario = "paper"
seed = 3
chunk_size = 6
"""
VARS = ("l2_error_roll", "l2_error_pitch", "l2_effort_roll", "rms_position_error", "failed")


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "t.toml"
    path.write_text(SWEEP)
    return path


@pytest.fixture(scope="module")
def reference(sweep_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    run_sweep(sweep_file, out, progress=False)
    return out, load_results(out)


def _same(a, b):
    for v in VARS:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)


def test_outputs_written(reference):
    out, ds = reference
    for name in ("results.nc", "summary.csv", "summary.md", "summary.json",
                 "failure_rate.png", "tolerance_envelope.png"):  # fmt: skip
        assert (out / name).is_file(), name
    assert dict(ds.sizes) == {"controller": 2, "intensity": 2, "gain_set": 1, "realisation": 6}
    cfg = json.loads(ds.attrs["config"])
    assert cfg["seed"] == 3 and ds.attrs["jax_version"]
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] and s["realisation_steps_per_s"] > 0


def test_chunk_size_invariance(sweep_file, reference, tmp_path):
    run_sweep(sweep_file, tmp_path, chunk_size=4, progress=False)  # 4 + 2 (padded to 4)
    _same(load_results(tmp_path), reference[1])


def test_resume_after_interruption_is_bitwise_identical(sweep_file, reference, tmp_path):
    part = run_sweep(sweep_file, tmp_path, chunk_size=2, progress=False, max_chunks=5)
    assert not part["complete"] and not (tmp_path / "results.nc").exists()
    done = run_sweep(sweep_file, tmp_path, resume=True, progress=False)
    assert done["complete"] and done["realisations_computed"] == 24 - 10
    _same(load_results(tmp_path), reference[1])
    again = run_sweep(sweep_file, tmp_path, resume=True, progress=False)
    assert again["realisations_computed"] == 0  # a finished sweep is not recomputed


def test_device_count_invariance(sweep_file, reference, tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    code = (
        "import jax, sys; from coaxjax.sweep import run_sweep; assert jax.device_count() == 2;"
        f"run_sweep({str(sweep_file)!r}, {str(tmp_path)!r}, chunk_size=3, progress=False)"
    )
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["devices"] == 2
    _same(load_results(tmp_path), reference[1])


def test_summary_statistics_match_numpy(reference):
    out, ds = reference
    import csv

    rows = list(csv.DictReader((out / "summary.csv").open()))
    row = next(r for r in rows if r["controller"] == "smc" and r["metric"] == "l2_error_pitch"
               and float(r["intensity"]) > 0)  # fmt: skip
    v = ds["l2_error_pitch"].sel(controller="smc", gain_set="nominal").isel(intensity=1).values
    ok = v[ds["failed"].sel(controller="smc", gain_set="nominal").isel(intensity=1).values == 0]
    assert float(row["mean"]) == pytest.approx(float(np.mean(ok.astype(float))), rel=1e-6)
    assert float(row["median"]) == pytest.approx(float(np.median(ok.astype(float))), rel=1e-6)
    assert float(row["p95"]) == pytest.approx(float(np.quantile(ok.astype(float), 0.95)), rel=1e-6)
    assert float(row["ci_low"]) <= float(row["mean"]) <= float(row["ci_high"])


def test_summary_md_headers_carry_units_and_efforts_are_in_mNm(reference):
    # summary.md speaks the README's units (deg, m, mN m); summary.csv keeps SI (N m).
    out, _ = reference
    import csv

    md = (out / "summary.md").read_text()
    for header in ("## l2_error_roll [deg]", "## l2_effort_roll [mN m]",
                   "## rms_position_error [m]", "## Gust-tolerance envelope [m/s]"):  # fmt: skip
        assert header in md, header
    rows = list(csv.DictReader((out / "summary.csv").open()))
    mean = next(float(r["mean"]) for r in rows if r["controller"] == "smc"
                and r["metric"] == "l2_effort_roll" and float(r["intensity"]) == 0)  # fmt: skip
    section = md.split("## l2_effort_roll [mN m]")[1].split("## ")[0]
    line = next(x for x in section.splitlines() if x.startswith("| smc |"))
    assert line.split("|")[3].strip().startswith(f"{1e3 * mean:.3g} [")


def test_failures_flagged_and_excluded(tmp_path):
    path = tmp_path / "f.toml"
    # 30 m/s sigma_w is far beyond Taylor in any wind this vehicle survives: the 2019 set-up
    # (no Taylor check) is the one that can still produce it
    sweep = SWEEP.replace('[0.0, "light"]', "[0.0, 30.0]").replace('"smc"', '"pid"')
    path.write_text(sweep.replace('scenario = "paper"', 'scenario = "paper_2019_hover"'))
    run_sweep(path, tmp_path / "o", progress=False)
    ds = load_results(tmp_path / "o")
    f = ds["failed"].values.astype(bool)
    assert not f[:, 0].any()  # calm: nobody fails
    assert f[:, 1].any(), "30 m/s sigma_w should defeat the torque authority"
    v = ds["l2_error_roll"].values
    assert np.all(np.isnan(v[f])) and np.all(np.isfinite(v[~f]))
    assert np.all(np.isfinite(ds["failure_time"].values[f]))
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    cells = [c for c in s["cells"] if c["metric"] == "l2_error_roll" and c["intensity"] == 30.0]
    assert cells
    for c in cells:  # failure rates count the failed lanes, means exclude them
        sel = ds.sel(controller=c["controller"], intensity=30.0, gain_set=c["gain_set"])
        f_cell = sel["failed"].values.astype(bool)
        assert c["n_failed"] == int(f_cell.sum())
        assert c["failure_rate"] == pytest.approx(f_cell.mean())
        v_cell = sel["l2_error_roll"].values
        if f_cell.all():
            assert c["mean"] is None
        else:
            assert c["mean"] == pytest.approx(float(np.mean(v_cell[~f_cell])), rel=1e-6)


@pytest.mark.parametrize(
    "edit, key",
    [
        (("seed = 3", "seed = 3\nbogus = 1"), "sweep.bogus"),
        (('"smc"', '"smcc"'), "sweep.controllers"),
        (('gust = "dryden"', 'gust = "hurricane"'), "sweep.gust"),
        (("realisations = 6", "realisations = -6"), "sweep.realisations"),
        (("realisations = 6", "realisations = 6.5"), "sweep.realisations"),
        (('[0.0, "light"]', "[0.0, 100.0]"), "sweep.intensities[1]"),
        (('[0.0, "light"]', "[0.0, -1.0]"), "sweep.intensities[1]"),
        (('[0.0, "light"]', '[0.0, "hurricane"]'), "sweep.intensities[1]"),
        # Taylor: moderate turbulence in the light preset's wind (5.39 < 9.1 m/s)
        (('[0.0, "light"]', '[0.0, "moderate"]\nwind_of = "light"'), "sweep.intensities[1]"),
        (('[0.0, "light"]', '[0.0, "light"]\nwind_of = "hurricane"'), "sweep.wind_of"),
        (("burn_in = 0.5", "burn_in = 0.555"), "sweep.burn_in"),
    ],
)
def test_bad_sweep_files_exit_2_and_touch_nothing(refused_untouched, edit, key):
    refused_untouched(SWEEP.replace(*edit), key)


def test_envelope_at_the_grid_top_is_marked_at_least(reference):
    """The default envelope limit (l2_error_roll <= 5 deg at q = 0.95) holds at the grid's
    top (light) for these 0.5 s flights: summary.md writes '>= x' and summary.json flags the
    grid edge, rather than presenting x as the envelope."""
    out, ds = reference
    s = json.loads((out / "summary.json").read_text())
    top = float(ds.intensity.values.max())
    env, edge = s["envelope"]["intensity"], s["envelope"]["at_grid_edge"]
    for c in env:
        for g, v in env[c].items():
            assert edge[c][g] == (v is not None and v >= top)
    assert any(edge[c][g] for c in edge for g in edge[c]), env  # the case this test is about
    section = (out / "summary.md").read_text().split("## Gust-tolerance envelope [m/s]")[1]
    assert f">= {top:g}" in section


def test_intensities_batched_as_lanes_equal_one_cell_alone(sweep_file):
    """The sweep runs the chunks of several intensities as the lanes of one call (intensity
    per lane): each cell's numbers must be bitwise those of the cell alone, computed by the
    rollout with its scalar intensity (the path before the batching), whatever it is
    batched with or padded to."""
    import jax

    from coaxjax.rollout import make_batch_rollout, realisation_keys
    from coaxjax.sweep import gains_for, load_sweep, make_cell_fn

    spec = load_sweep(sweep_file)
    gains = gains_for(spec, spec.gain_sets[0], "pd")
    fn = make_cell_fn(spec, "pd")
    idx = np.arange(0, 6, dtype=np.uint32)
    n_dev = len(jax.local_devices())
    lanes = 2 * 64 * n_dev  # LANE_BLOCK lanes per device, twice
    batched = fn(gains, [(0, idx), (1, idx[2:])], lanes)
    alone = fn(gains, [(1, idx[2:])], lanes)
    single = jax.jit(make_batch_rollout(spec.scenario, "pd"))
    keys = realisation_keys(spec.seed, 1, np.arange(64, dtype=np.uint32) % 4 + 2)
    ref = single(gains, keys, np.float32(spec.intensities[1]))
    for k in VARS:
        np.testing.assert_array_equal(batched[1][k], alone[0][k], err_msg=k)
        np.testing.assert_array_equal(batched[1][k], np.asarray(getattr(ref, k))[:4], err_msg=k)
    assert batched[0]["l2_error_roll"].shape == (6,)


def test_position_metrics_do_not_depend_on_the_lane_count(sweep_file):
    """Every metric of a realisation is bitwise the same in a narrow call (64 lanes per device)
    and a wide one (1536 per device: XLA emits a reduce over the (3, N) position-error
    components differently above ~600 lanes per device, which moved the position metrics by
    1 ulp with the chunk size before metrics.squared_norm3)."""
    import jax

    from coaxjax.metrics import METRIC_KEYS
    from coaxjax.sweep import gains_for, load_sweep, make_cell_fn

    spec = load_sweep(sweep_file)
    gains = gains_for(spec, spec.gain_sets[0], "pd")
    fn = make_cell_fn(spec, "pd")
    n_dev = len(jax.local_devices())
    cells = [(1, np.arange(0, 64, dtype=np.uint32))]
    narrow = fn(gains, cells, 64 * n_dev)[0]
    wide = fn(gains, cells, 1536 * n_dev)[0]
    for k in METRIC_KEYS:
        np.testing.assert_array_equal(narrow[k], wide[k], err_msg=k)
