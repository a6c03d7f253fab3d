"""Multi-process sweeps (docs/distributed.md): two CPU processes on localhost under
jax.distributed give results bit-identical to the one-process run, and a run interrupted under
one process count resumes under the other.

The processes are real `coaxjax sweep --distributed` command lines (one CPU device each), with
the coordination service of process 0 on a free localhost port; the one-process reference runs
in this interpreter. One controller on a short flight keeps the compilation small; the
persistent compilation cache (tests/conftest.py) is shared by all processes.
"""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from coaxjax.distributed import assign_chunks
from coaxjax.sweep import load_results, run_sweep

SWEEP = """
[sweep]
name = "dist"
controllers = ["pd"]
gust = "dryden"
intensities = [0.0, "light"]
realisations = 6
duration = 0.3
burn_in = 0.2
scenario = "paper"
seed = 5
chunk_size = 3
"""
TIMEOUT_S = 300  # per multi-process launch (a cold compilation on a loaded 2-core machine)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _two_processes(sweep, out, *extra):
    """Run `coaxjax sweep SWEEP --out OUT --distributed ...` as processes 0 and 1; returns
    their CompletedProcess-like (returncode, stdout, stderr) in process order."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1",
               JAX_PLATFORMS="cpu")  # fmt: skip
    port = _free_port()
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "coaxjax",
                "sweep",
                str(sweep),
                "--out",
                str(out),
                "--distributed",
                "--coordinator",
                f"localhost:{port}",
                "--num-processes",
                "2",
                "--process-id",
                str(i),
                *extra,
            ],  # fmt: skip
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in (0, 1)
    ]
    results = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=TIMEOUT_S)
        results.append((p.returncode, stdout, stderr))
    for rc, _, stderr in results:
        assert rc == 0, stderr[-2000:]
    return results


def _same(a, b):
    assert list(a.data_vars) == list(b.data_vars)
    for v in a.data_vars:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("dist") / "dist.toml"
    path.write_text(SWEEP)
    return path


@pytest.fixture(scope="module")
def reference(sweep_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    run_sweep(sweep_file, out, progress=False)
    return load_results(out)


def test_assignment_is_contiguous_balanced_and_complete():
    sizes = [3, 3, 3, 3, 3, 3, 3, 1]
    shares = assign_chunks(sizes, 2)
    assert shares == [range(0, 4), range(4, 8)]
    assert assign_chunks(sizes, 1) == [range(0, 8)]
    three = assign_chunks([1] * 7, 3)
    assert [i for r in three for i in r] == list(range(7))  # each item exactly once, in order
    assert max(len(r) for r in three) - min(len(r) for r in three) <= 1
    assert assign_chunks([5], 3) == [range(0), range(0, 1), range(0)]  # more processes than work


@pytest.mark.slow
def test_two_processes_match_one_process(sweep_file, reference, tmp_path):
    out = tmp_path / "two"
    (rc0, stdout0, _), (_, stdout1, _) = _two_processes(sweep_file, out)
    assert "done in" in stdout0 and "process 1 of 2 computed 2 of its 2 chunks" in stdout1
    _same(load_results(out), reference)
    assert not list((out / "chunks").glob("*/parts/*"))  # parts merged into the manifest


@pytest.mark.slow
def test_interrupted_single_process_run_resumes_under_two(sweep_file, reference, tmp_path):
    out = tmp_path / "resume"
    partial = run_sweep(sweep_file, out, progress=False, max_chunks=3)
    assert not partial["complete"]
    _two_processes(sweep_file, out, "--resume")
    _same(load_results(out), reference)


@pytest.mark.slow
def test_parts_of_an_interrupted_multi_process_run_resume_under_one(
    sweep_file, reference, tmp_path
):
    """A process k > 0 killed mid-run leaves its chunks in its part manifest (process 0 never
    merged them): a one-process --resume takes them over instead of recomputing them."""
    out = tmp_path / "parts"
    run_sweep(sweep_file, out, progress=False, max_chunks=3)
    (manifest_path,) = (out / "chunks").glob("*/manifest.json")
    manifest = json.loads(manifest_path.read_text())
    moved = dict(list(manifest["chunks"].items())[1:])  # as if process 1 had written these
    manifest["chunks"] = dict(list(manifest["chunks"].items())[:1])
    manifest_path.write_text(json.dumps(manifest))
    part = manifest_path.parent / "parts" / "p0001.json"
    part.parent.mkdir()
    part.write_text(json.dumps({"fingerprint": manifest["fingerprint"], "chunks": moved}))
    summary = run_sweep(sweep_file, out, progress=False, resume=True)
    assert summary["complete"] and not summary["warnings"]
    assert summary["realisations_computed"] == 2 * 6 - 3 * 3  # only the missing chunk
    assert not part.exists()
    _same(load_results(out), reference)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--coordinator", "localhost:1234"], "--coordinator needs --distributed"),
        (["--distributed", "--coordinator", "nohost"], "--coordinator: must be HOST:PORT"),
        (
            [
                "--distributed",
                "--coordinator",
                "localhost:1",
                "--num-processes",
                "2",
                "--process-id",
                "2",
            ],
            "--process-id: must be < --num-processes 2",
        ),  # fmt: skip
        (["--process-id", "-1"], "--process-id: must be an integer >= 0"),
    ],
)
def test_bad_distributed_flags(argv, needle, sweep_file, tmp_path, capsys):
    from coaxjax.cli import main

    assert main(["sweep", str(sweep_file), "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err
    assert err.startswith("coaxjax sweep: ") and err.count("coaxjax sweep:") == 1, err
    assert not (tmp_path / "o").exists()


def test_no_cluster_detected_is_bad_input(sweep_file, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "OMPI_", "PMI_"))}
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "coaxjax",
            "sweep",
            str(sweep_file),
            "--out",
            str(tmp_path / "o"),
            "--distributed",
        ],  # fmt: skip
        env=env | {"JAX_PLATFORMS": "cpu"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr
    assert "no cluster environment (SLURM, Open MPI) detected" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
