"""`coaxjax bench` runs end to end on a tiny size and writes DIR/summary.json; bad flags exit 2.

No timing is asserted (the machine is shared); only that every number was measured.
"""

import contextlib
import io
import json
import math

import pytest

from coaxjax import report
from coaxjax.cli import main


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    doc = out.parent / f"{out.name}_notes.md"  # --into: the run's table goes into the block
    doc.write_text(f"{report.BEGIN.format(name=out.name + '/summary.md')}\n"
                   f"{report.END.format(name=out.name + '/summary.md')}\n")  # fmt: skip
    argv = [
        "bench",
        "--into",
        str(doc),
        "--realisations",
        "4",
        "8",
        "--duration",
        "0.01",
        "--controller",
        "pd",
        "--json",
        "--realistic",
        "--out",
        str(out),
    ]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(argv)
    return status, out, buf.getvalue()


def test_bench_writes_summary_with_three_rates(bench_run):
    status, out, _ = bench_run
    assert status == 0
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["controllers"]) == ["pd"]
    pd = summary["controllers"]["pd"]
    for key in (
        "jax_steps_per_s",
        "numpy_steps_per_s",
        "numba_steps_per_s",
        "numba_f32_steps_per_s",
    ):
        assert isinstance(pd[key], float) and math.isfinite(pd[key]) and pd[key] > 0, key
    assert pd["n"] == 8  # the headline is the largest N
    assert [r["n"] for r in pd["details"]["jax"]["rows"]] == [4, 8]
    # the cold run filled the persistent compilation cache that the second process read
    assert pd["details"]["jax"]["cache_entries"] > 0
    assert pd["compile_cold_s"] > 0 and pd["compile_cached_s"] > 0
    # the cold cache is a directory of its own: nothing of DIR's was deleted
    assert not (out / "jax_cache").exists()  # the cold compile's cache is not in DIR
    # --into wrote the table into the block
    table = (out / "summary.md").read_text().strip()
    assert table.splitlines()[-1] in (out.parent / f"{out.name}_notes.md").read_text()
    assert pd["jax_peak_rss_mb"] > 0
    # baselines never run more steps than the JAX horizon (10 control steps here)
    assert all(r["steps"] <= 10 for r in pd["details"]["numpy"]["rows"])
    assert (out / "summary.md").is_file()
    # --realistic: the realistic loop timed in the same run, its cost relative to the ideal
    r = pd["jax_realistic_steps_per_s"]
    assert isinstance(r, float) and math.isfinite(r) and r > 0
    # both loops timed in one worker, interleaved: the ratio of their own rates
    pair = pd["details"]["jax_realistic"]
    assert pair["rounds"] == len(pair["wall_s"]["ideal"]) == len(pair["wall_s"]["realistic"])
    ideal = pd["jax_ideal_paired_steps_per_s"]
    assert pd["realistic_time_over_ideal"] == pytest.approx(ideal / r)
    assert pd["realistic_time_over_ideal"] == pytest.approx(
        min(pair["wall_s"]["realistic"]) / min(pair["wall_s"]["ideal"])
    )
    assert "realistic_le_1.5x_ideal" in summary["targets"]["pd"]
    assert "Realistic loop" in (out / "summary.md").read_text()


def test_bench_json_flag_prints_the_summary(bench_run):
    status, out, printed = bench_run
    assert status == 0
    assert json.loads(printed) == json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--controller", "nope"], "nope"),
        (["--duration", "0.0001"], "--duration"),
        (["--realisations", "0"], "--realisations"),
    ],
)
def test_bench_bad_input_exits_2(argv, flag, tmp_path, capsys):
    assert main(["bench", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err
    assert not (tmp_path / "summary.json").exists()
