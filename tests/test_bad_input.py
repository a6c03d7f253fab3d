"""Hostile input and faults against the CLI: one line on stderr naming the file, key
or flag, exit status 2, and every earlier output intact. Concurrency, SIGINT, SIGKILL during a
write and damaged files are exercised with real processes (`python -m coaxjax`)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coaxjax import controllers as ctl
from coaxjax import results
from coaxjax.cli import main
from coaxjax.rundir import LOCK_NAME
from coaxjax.studies import MANIFEST
from coaxjax.studies.driver import _digest
from coaxjax.sweep import load_results, run_sweep
from coaxjax.validation import ConfigError

SWEEP = """
[sweep]
name = "t"
controllers = ["pd"]
gust = "dryden"
intensities = [0.0, "light"]   # the paper scenario's wind (Taylor: sigma_w <= 0.915 m/s)
realisations = 4
duration = 0.5
burn_in = 0.5
seed = 3
chunk_size = 2
"""
# a sweep whose one chunk runs for minutes: 256 realisations x 3e6 control steps
LONG_SWEEP = (
    SWEEP.replace("duration = 0.5", "duration = 3000.0")
    .replace("realisations = 4", "realisations = 256")
    .replace("chunk_size = 2", "chunk_size = 256")
)
TUNE = """
[tuning]
scenario = "paper"
duration = 0.5
burn_in = 0.5
intensities = ["light"]
iterations = 3
realisations = 8
seed = 5
checkpoint_every = 1
[heldout]
seed = 6
realisations = 8
eval_every = 2
"""
VARS = ("l2_error_roll", "l2_error_pitch", "l2_effort_roll", "rms_position_error", "failed")
# an interrupted run must be gone within PROMPT_S of SIGINT, long before its chunk (minutes)
# would end: a sweep exits 0.08 s after SIGINT at load average 4 on two cores
# (docs/run_directories.md); 10 s leaves room for a machine far busier than that
PROMPT_S = 10.0


def _snapshot(out: Path) -> dict[str, bytes]:
    """Every file under `out` but the lock: what a refused or failed command must not touch."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.name != LOCK_NAME}  # fmt: skip


def _one_line(err: str, *fragments: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("coaxjax ")]
    assert len(lines) == 1, err
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    assert "Traceback" not in err, err
    return lines[0]


def _cli(capsys, *argv: str) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


# exec(python -m coaxjax) from a process that ignores SIGHUP, SIGINT and SIGQUIT: the state of
# every child of a suite started as `nohup make test &` by a script (POSIX: a background job
# of a non-interactive shell ignores SIGINT and SIGQUIT; docs/development.md), which exec
# keeps; no preexec_fn (a fork of the multithreaded test process)
IGNORING_PARENT = (
    "import os, signal, sys\n"
    "for s in (signal.SIGHUP, signal.SIGINT, signal.SIGQUIT): signal.signal(s, signal.SIG_IGN)\n"
    "os.execv(sys.executable, [sys.executable, '-m', 'coaxjax', *sys.argv[1:]])\n"
)


def _proc(*argv: str, ignoring_parent: bool = False) -> subprocess.Popen:
    """`python -m coaxjax *argv`; ignoring_parent: started from a process that ignores SIGINT
    (IGNORING_PARENT), which the child inherits."""
    launcher = ["-c", IGNORING_PARENT] if ignoring_parent else ["-m", "coaxjax"]
    return subprocess.Popen([sys.executable, *launcher, *map(str, argv)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


@contextlib.contextmanager
def _background(*argv: str, ignoring_parent: bool = False):
    """`coaxjax *argv` in a process of its own (`_proc`), killed if the block leaves it running."""
    proc = _proc(*argv, ignoring_parent=ignoring_parent)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _interrupt(proc: subprocess.Popen) -> str:
    """Ctrl-C: SIGINT, then the process must be gone within PROMPT_S; returns its stderr."""
    t = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=PROMPT_S)
    assert time.monotonic() - t < PROMPT_S
    assert proc.returncode == 130, err
    return err


def _run(*argv: str, timeout: float = 600) -> tuple[int, str]:
    p = _proc(*argv)
    _, err = p.communicate(timeout=timeout)
    return p.returncode, err


def _wait_for(cond, proc: subprocess.Popen, timeout: float = 300.0) -> None:
    t = time.monotonic()
    while not cond():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t < timeout, "timed out waiting for the process"
        time.sleep(0.1)


def _same(a: Path, b: Path) -> None:
    x, y = load_results(a), load_results(b)
    for v in VARS:
        np.testing.assert_array_equal(x[v].values, y[v].values, err_msg=v)


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sw") / "t.toml"
    path.write_text(SWEEP)
    return path


@pytest.fixture(scope="module")
def finished(sweep_file, tmp_path_factory) -> Path:
    """A finished sweep (uninterrupted): the reference every resumed run must reproduce."""
    out = tmp_path_factory.mktemp("finished")
    run_sweep(sweep_file, out, progress=False)
    return out


def _cache(out: Path) -> Path:
    (cache,) = [p for p in (out / "chunks").iterdir() if p.is_dir()]
    return cache


# ------------------------------------------------------------------ 1. content fingerprints


@pytest.mark.parametrize("edited", ["gains", "scenario", "vehicle"])
def test_resume_refuses_edited_input_files(edited, tmp_path, capsys):
    veh = tmp_path / "v.toml"
    veh.write_text("[vehicle]\nmass = 0.302\n")
    scen = tmp_path / "s.toml"
    scen.write_text(
        f'[scenario]\nname = "s"\nvehicle = "{veh}"\n[path]\nkind = "paper"\n'
        "[wind]\nspeed = 7.716\n"  # W20 = 15 kt: the turbulence needs a mean wind (Taylor)
    )
    gains = tmp_path / "g.toml"
    results.write_toml(gains, ctl.gains_to_dict("pd", ctl.default_gains("pd")))
    sweep = tmp_path / "e.toml"
    sets = f'[gains]\nsets = [{{name = "hand"}}, {{name = "g", file = "{gains}"}}]\n'
    sweep.write_text(SWEEP.replace("seed = 3", f'seed = 3\nscenario = "{scen}"') + sets)
    out = tmp_path / "o"
    assert not run_sweep(sweep, out, progress=False, max_chunks=0)["complete"]
    before = _snapshot(out)
    if edited == "gains":
        gains.write_text(re.sub(r"kp = \S+", "kp = 1.5", gains.read_text()))
        assert ctl.load_gains(gains)["pd"].kp[0] == 1.5
    elif edited == "scenario":
        scen.write_text(scen.read_text() + "[command_filter]\nomega = 25.0\n")
    else:
        veh.write_text("[vehicle]\nmass = 0.31\n")
    rc, err = _cli(capsys, "sweep", sweep, "--out", out, "--resume")
    assert rc == 2
    _one_line(err, "--resume", str(out), "holds another run", "not this sweep run")
    assert _snapshot(out) == before


# ---------------------------------------------- 2 and 5. lock, and Ctrl-C, with real processes


def test_second_run_is_refused_and_ctrl_c_stops_at_once(tmp_path, capsys):
    long = tmp_path / "long.toml"
    long.write_text(LONG_SWEEP)
    out = tmp_path / "o"
    # started with SIGINT ignored, as a parent can pass it on: Ctrl-C must still stop it
    with _background("sweep", long, "--out", out, ignoring_parent=True) as first:
        _wait_for(lambda: any((out / "chunks").glob("*/manifest.json")), first)
        before = _snapshot(out)
        # a second process (`python -m coaxjax`), then the test's own process, which is also
        # not the lock holder: the flock must refuse both, with every flag
        rc, err = _run("sweep", long, "--out", out)
        assert rc == 2, err
        _one_line(err, "--out", str(out), "in use by another coaxjax run")
        for flags in (["--resume"], ["--overwrite"]):
            rc, err = _cli(capsys, "sweep", long, "--out", out, *flags)
            assert rc == 2, err
            _one_line(err, "--out", str(out), "in use by another coaxjax run")
        assert _snapshot(out) == before and first.poll() is None  # the first one goes on
        err = _interrupt(first)
    line = _one_line(err, "interrupted", "--resume", str(out))
    assert line.endswith(f"--out {out} --resume")
    assert _snapshot(out) == before


def test_ctrl_c_stops_tuning_at_once(tmp_path):
    cfg = tmp_path / "long.toml"
    cfg.write_text(TUNE.replace("duration = 0.5", "duration = 3000.0").replace(
        "realisations = 8\nseed", "realisations = 256\nseed"))  # fmt: skip
    out = tmp_path / "o"
    argv = ("tune", "--controller", "pd", "--config", cfg, "--out", out)
    with _background(*argv, ignoring_parent=True) as proc:  # as the sweep's, above
        _wait_for(lambda: (out / LOCK_NAME).is_file() and (out / LOCK_NAME).read_text(), proc)
        time.sleep(2.0)  # inside the first (compiling, then minutes-long) evaluation
        err = _interrupt(proc)
    # before the first checkpoint: nothing to continue, DIR as it was
    _one_line(err, "interrupted before anything was written", str(out), "the same command")
    assert not (out / MANIFEST).exists()


def test_a_ctrl_c_lost_in_a_finalizer_is_recorded_and_not_printed():
    """A KeyboardInterrupt raised where Python cannot propagate it (a gc callback, a __del__):
    the console script's unraisable hook records it (worker.INTERRUPTED) and prints nothing,
    so the command still ends with its one line; other unraisable errors are printed."""
    code = ("import sys\nfrom coaxjax import cli, worker\ncli.handle_ctrl_c()\n"
            "class A:\n    def __del__(self):\n        raise KeyboardInterrupt\n"
            "class B:\n    def __del__(self):\n        raise ValueError('shown')\n"
            "A()\nprint(worker.INTERRUPTED.is_set())\nB()\n")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "True", proc
    assert "KeyboardInterrupt" not in proc.stderr and "ValueError: shown" in proc.stderr


def test_the_console_script_handles_ctrl_c_before_any_heavy_import():
    """Ctrl-C during start-up: the console script's module (and the package) import no JAX or
    NumPy, so its handler is in place before the imports that take seconds, which then run
    inside main (exit 130 with one line instead of a traceback)."""
    code = ("import sys, coaxjax.cli; heavy = [m for m in sys.modules if m.split('.')[0] in "
            "('jax', 'numpy', 'scipy', 'matplotlib')]; print(heavy)")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]", proc.stdout


def test_ctrl_c_while_jax_is_imported_exits_130_with_one_line(monkeypatch, capsys):
    """The console script imports JAX in configure_jax, before main: a Ctrl-C there ends with
    exit 130 and one line, not a traceback."""
    from coaxjax import cli

    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "configure_jax", interrupted)
    monkeypatch.setattr(cli, "handle_ctrl_c", lambda: None)  # the test process keeps its own
    with pytest.raises(SystemExit) as exit_:
        cli.console_main()
    assert exit_.value.code == 130
    _one_line(capsys.readouterr().err, "interrupted")


def test_a_recorded_ctrl_c_stops_the_waits_and_the_command(tmp_path, capsys):
    """A KeyboardInterrupt raised inside a garbage-collector callback is lost ("Exception
    ignored"); the CLI's handler also records the interrupt, and that alone stops a wait for a
    worker and makes the command end interrupted (exit 130), not 0."""
    from coaxjax import worker

    worker.INTERRUPTED.set()
    try:
        t = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            worker.call_interruptibly(time.sleep, 1.0)
        assert time.monotonic() - t < 0.9
        while worker.busy():  # let the abandoned sleep end (main would os._exit otherwise)
            time.sleep(0.05)
        out = tmp_path / "g"
        rc = main(["gust", "--model", "step", "--duration", "1", "--dt", "0.01", "--intensity",
                   "1", "--out", str(out)])  # fmt: skip
        assert rc == 130
        _one_line(capsys.readouterr().err, "interrupted")
    finally:
        worker.INTERRUPTED.clear()


# ------------------------------------------------------- 3. a directory that holds another run


def _sweep_or_tune(command: str, sweep_file: Path, tmp_path: Path, out: Path) -> list:
    """The argv of a small `sweep` (sweep_file) or `tune` (TUNE, pd) into `out`."""
    if command == "sweep":
        return ["sweep", sweep_file, "--out", out]
    cfg = tmp_path / "tune.toml"
    cfg.write_text(TUNE)
    return ["tune", "--controller", "pd", "--config", cfg, "--out", out]


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_rerun_into_a_finished_run_needs_overwrite(command, finished, sweep_file, tmp_path,
                                                   capsys):  # fmt: skip
    out = tmp_path / "o"
    shutil.copytree(finished, out)
    before = _snapshot(out)
    argv = _sweep_or_tune(command, sweep_file, tmp_path, out)
    rc, err = _cli(capsys, *argv)
    assert rc == 2
    _one_line(err, "--out", str(out), "already holds a run", "--overwrite")
    rc, err = _cli(capsys, *argv, "--resume", "--overwrite")
    assert rc == 2
    _one_line(err, "--overwrite", "--resume")
    assert _snapshot(out) == before
    assert (out / LOCK_NAME).is_file()  # the finished run's own lock file stays


def test_overwrite_keeps_old_results_until_the_new_ones_are_complete(finished, tmp_path):
    out = tmp_path / "o"
    shutil.copytree(finished, out)
    old = _snapshot(out)  # results, summary, figures and the chunk cache of the old run
    other = tmp_path / "other.toml"
    other.write_text(LONG_SWEEP.replace("seed = 3", "seed = 4"))
    with _background("sweep", other, "--out", out, "--overwrite") as proc:
        _wait_for(lambda: len(list((out / "chunks").glob("*/manifest.json"))) == 2, proc)
        time.sleep(1.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    now = _snapshot(out)
    kept = {k: v for k, v in old.items() if k != MANIFEST}  # the manifest is the new run's
    assert {k: now.get(k) for k in kept} == kept  # nothing of the old run changed or went
    assert any(k.startswith("chunks/") and k not in old for k in now)  # the new run's start
    # the new manifest lists the old run's files, deleted once the new run is complete
    superseded = json.loads(now[MANIFEST])["superseded"]
    assert {"results.nc", "summary.json", "summary.md"} <= set(superseded)


def test_overwrite_replaces_a_finished_run(finished, sweep_file, tmp_path, capsys):
    out = tmp_path / "o"
    shutil.copytree(finished, out)
    (out / "chunks" / "mine.txt").write_text("mine")  # a user's file: not the tool's to delete
    (old,) = [p for p in (out / "chunks").iterdir() if p.is_dir()]
    (old / "notes.txt").write_text("mine")  # and inside the tool's own folders
    chunk, edited = sorted(old.glob("*/*/*_*.npz"))[:2]
    (chunk.parent / "mine.npz").write_text("mine")
    (chunk.parent / "mydata_20240101.npz").write_text("mine")  # a chunk's name, not listed
    edited.write_bytes(edited.read_bytes() + b"mine")  # a chunk the user changed since
    backup = out / "chunks" / "backup"  # a user's copy of a cache, under another name
    backup.mkdir()
    shutil.copy(old / "manifest.json", backup / "manifest.json")
    (backup / "run_00000001.npz").write_text("mine")
    other = tmp_path / "other.toml"
    other.write_text(SWEEP.replace("seed = 3", "seed = 4"))
    rc, err = _cli(capsys, "sweep", other, "--out", out, "--overwrite")
    assert rc == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] and s["sweep"]["seed"] == 4
    names = sorted(p.name for p in (out / "chunks").iterdir())
    assert names == sorted([s["fingerprint"], old.name, "mine.txt", "backup"])
    assert sorted(p.name for p in backup.iterdir()) == ["manifest.json", "run_00000001.npz"]
    # of the old cache, the user's files alone are left (with the folders that hold them)
    mine = [p.relative_to(old).as_posix() for p in (chunk.parent / "mine.npz",
            chunk.parent / "mydata_20240101.npz", edited)]  # fmt: skip
    left = sorted(p.relative_to(old).as_posix() for p in old.rglob("*") if p.is_file())
    assert left == sorted([*mine, "notes.txt"])
    (warning,) = [w for w in s["warnings"] if str(edited) in w]
    assert "edited since" in warning
    assert load_results(out).attrs["seed"] == 4


def test_overwrite_never_follows_a_symlinked_chunk_folder(sweep_file, tmp_path, capsys):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "thesis.tex").write_text("mine")
    out = tmp_path / "o"
    out.mkdir()
    (out / "results.nc").write_text("an old run")
    (out / "chunks").symlink_to(elsewhere)
    rc, err = _cli(capsys, "sweep", sweep_file, "--out", out, "--overwrite")
    assert rc == 2
    _one_line(err, "--out", "chunks", "symbolic link")
    assert (elsewhere / "thesis.tex").read_text() == "mine"


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_a_symlinked_lock_is_refused_and_its_target_untouched(command, sweep_file, tmp_path,
                                                              capsys):  # fmt: skip
    victim = tmp_path / "victim.txt"
    victim.write_text("data\n")
    out = tmp_path / "d"
    out.mkdir()
    (out / LOCK_NAME).symlink_to(victim)
    argv = _sweep_or_tune(command, sweep_file, tmp_path, out)
    rc, err = _cli(capsys, *argv)
    assert rc == 2
    _one_line(err, "--out", LOCK_NAME, "symbolic link")
    assert victim.read_text() == "data\n"
    # a hard link to the victim is refused the same way (the lock would be the victim itself)
    (out / LOCK_NAME).unlink()
    (out / LOCK_NAME).hardlink_to(victim)
    rc, err = _cli(capsys, *argv)
    assert rc == 2
    _one_line(err, "--out", "hard links")
    assert victim.read_text() == "data\n"


def test_a_run_refused_under_the_lock_leaves_the_directory_as_it_was(tmp_path, monkeypatch):
    """A refusal inside `rundir.lock` removes the lock file it created (the directory stays);
    a lock file that was there before stays (the previous run's). A lock file removed by such
    a refusal between another run's create and open is taken again, not reported missing."""
    from coaxjax import rundir

    def refuse(out):
        with pytest.raises(ConfigError, match="refused"), rundir.lock(out):
            assert (out / LOCK_NAME).read_text() == f"{os.getpid()}\n"
            raise ConfigError("--out", "", "refused")

    fresh = tmp_path / "new" / "o"
    refuse(fresh)
    assert fresh.is_dir() and not any(fresh.iterdir())
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    refuse(mine)
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    (mine / LOCK_NAME).write_text("")
    refuse(mine)
    assert (mine / LOCK_NAME).is_file()
    with rundir.lock(mine):  # a run that goes ahead keeps its lock file
        pass
    assert (mine / LOCK_NAME).is_file()
    real_open, vanished = os.open, []

    def open_once_gone(path, flags, *mode):  # the file removed just before the plain open
        if not flags & os.O_CREAT and not vanished:
            vanished.append(path)
            raise FileNotFoundError(path)
        return real_open(path, flags, *mode)

    monkeypatch.setattr(rundir.os, "open", open_once_gone)
    with rundir.lock(mine):
        assert (mine / LOCK_NAME).read_text() == f"{os.getpid()}\n"
    assert vanished


def test_a_refused_run_deletes_none_of_the_users_tmp_files(finished, sweep_file, tmp_path,
                                                           capsys):  # fmt: skip
    out = tmp_path / "o"
    shutil.copytree(finished, out)
    mine = [out / ".draft.tmp", out / "sub" / "x.tmp", out / ".notes.20240101.tmp"]
    mine[1].parent.mkdir()
    for p in mine:
        p.write_text("mine")
    rc, err = _cli(capsys, "sweep", sweep_file, "--out", out)  # no --resume: refused
    assert rc == 2
    _one_line(err, "already holds a run")
    assert all(p.read_text() == "mine" for p in mine)
    # a run that goes ahead removes only the temporaries of an atomic write (8 random chars)
    stale = out / ".summary.json.coaxjax-ab12cd_9.tmp"
    stale.write_text("half")
    rc, err = _cli(capsys, "sweep", sweep_file, "--out", out, "--resume")
    assert rc == 0, err
    assert not stale.exists() and all(p.read_text() == "mine" for p in mine)


@pytest.mark.parametrize("command", ["rare-event", "envelope", "worst-case", "paper", "bench"])
def test_overwrite_of_a_directory_that_is_not_a_run_deletes_nothing(command, tmp_path, capsys):
    """A thesis folder given as --out: no command continues, replaces or deletes anything in
    it (not even the lock file stays), whatever the flag."""
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "thesis.tex").write_text("mine")
    argv = {
        "rare-event": ["--controller", "pd", "--duration", "0.5", "--burn-in", "0",
                       "--intensity", "light", "--event", "failed"],
        "envelope": ["--controller", "pd", "--limit", "l2_error_roll <= 1", "--duration", "0.5"],
        "worst-case": ["--controller", "pd", "--gust", "one_minus_cosine"],
        "paper": ["--realisations", "1"],
        "bench": ["--realisations", "4", "--duration", "0.01", "--controller", "pd",
                  "--no-baselines"],
    }[command]  # fmt: skip
    rc, err = _cli(capsys, command, *argv, "--out", out, "--overwrite")
    assert rc == 2
    _one_line(err, "--out", "holds files but no coaxjax run", "nothing in it is replaced")
    assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]  # not even a lock file
    assert (out / "thesis.tex").read_text() == "mine"


# ----------------------------------------------------------------------------- 4. seed ranges

SEED_CASES = [
    ("sweep", "seed = 3", f"seed = {2**31}", "sweep.seed"),
    ("sweep", "seed = 3", "seed = -1", "sweep.seed"),
    ("tune", "seed = 5", f"seed = {2**31}", "tuning.seed"),
    ("tune", "seed = 6", f"seed = {2**32 + 6}", "heldout.seed"),
    ("gust", "", "4294967297", "--seed"),
    ("gust", "", str(2**64 + 1), "--seed"),
    ("simulate", "", str(2**31), "--seed"),
]


@pytest.mark.parametrize("command,old,new,key", SEED_CASES)
def test_seed_out_of_range(command, old, new, key, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    if command == "sweep":
        path = tmp_path / "s.toml"
        path.write_text(SWEEP.replace(old, new))
        argv = ["sweep", path]
    elif command == "tune":
        path = tmp_path / "t.toml"
        path.write_text(TUNE.replace(old, new))
        argv = ["tune", "--controller", "pd", "--config", path]
    elif command == "gust":
        argv = ["gust", "--model", "dryden", "--duration", "1", "--dt", "0.01", "--seed", new]
    else:
        argv = ["simulate", "--controller", "pd", "--seed", new]
    rc, err = _cli(capsys, *argv, "--out", out)
    assert rc == 2
    _one_line(err, key, "2^31")
    assert _snapshot(out) == {"keep.txt": b"precious"}


def test_largest_seed_is_accepted_without_aliasing(tmp_path, capsys):
    args = ["gust", "--model", "dryden", "--mean-wind", "10", "--duration", "1", "--dt", "0.01"]
    args += ["--out"]
    assert main([*args, str(tmp_path / "a"), "--seed", str(2**31 - 1)]) == 0
    assert main([*args, str(tmp_path / "b"), "--seed", "0"]) == 0
    a, b = np.load(tmp_path / "a" / "gust.npz"), np.load(tmp_path / "b" / "gust.npz")
    assert not np.array_equal(a["u"], b["u"])
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["seed"] == 2**31 - 1


# ------------------------------------------------------------------------ 6. duration limits


@pytest.mark.parametrize(
    "value,fragment",
    [
        ("1e12", "control steps"),
        ("1e6", "control steps"),
        ("1.005", "whole multiple of gust_dt"),
        ("0.0", "must be > 0"),
        ("nan", "must be finite"),
    ],  # fmt: skip
)
@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_duration_limits_are_the_scenarios(command, value, fragment, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    path = tmp_path / "d.toml"
    if command == "sweep":
        path.write_text(SWEEP.replace("duration = 0.5", f"duration = {value}"))
        argv, key = ["sweep", path], "sweep.duration"
    else:
        path.write_text(TUNE.replace("duration = 0.5", f"duration = {value}"))
        argv, key = ["tune", "--controller", "pd", "--config", path], "tuning.duration"
    rc, err = _cli(capsys, *argv, "--out", out)
    assert rc == 2
    _one_line(err, str(path), key, fragment)
    assert _snapshot(out) == {"keep.txt": b"precious"}


@pytest.mark.parametrize(
    "case,key,fragment",
    [
        ("plant_substeps", "scenario.plant_substeps", "must be <= 100"),
        ("delay", "delay.steps", "must be <= 1000"),
        ("samples", "gains.samples", "must be <= 10000"),
        ("realisations", "sweep.realisations", "must be <= 10000000"),
        ("cli", "--realisations", "must be <= 10000000"),
        ("tune", "tuning.iterations", "< 2^32"),
    ],
)  # fmt: skip
def test_sizes_are_bounded_before_any_work(case, key, fragment, tmp_path, capsys):
    """Sizes that ran out of memory, hit RESOURCE_EXHAUSTED or ran silently for ever."""
    path = tmp_path / "s.toml"
    paper = Path(__file__).parents[1] / "configs" / "scenarios" / "paper_realistic.toml"
    if case in ("plant_substeps", "delay"):
        text = paper.read_text()
        text = (text.replace("plant_substeps = 1", "plant_substeps = 1000000") if case ==
                "plant_substeps" else text.replace("steps = 2 ", "steps = 100000000 "))  # fmt: skip
        path.write_text(text)
        argv = ["simulate", "--controller", "pd", "--config", path]
    elif case == "samples":
        path.write_text(SWEEP + "[gains]\nsamples = 1000000000\n")
        argv = ["sweep", path]
    elif case == "realisations":
        path.write_text(SWEEP.replace("realisations = 4", "realisations = 1099511627776"))
        argv = ["sweep", path]
    elif case == "cli":
        argv = ["paper", "--realisations", str(2**40)]
    else:
        path.write_text(TUNE.replace("iterations = 3", "iterations = 1000000000"))
        argv = ["tune", "--controller", "pd", "--config", path]
    out = tmp_path / "o"
    rc, err = _cli(capsys, *argv, "--out", out)
    assert rc == 2, err
    _one_line(err, key, fragment)
    assert not out.exists()


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["sweep", "sweeps/smoke.toml", "--out", "o", "--bogus", "x"], "coaxjax sweep: "),
        (["tune", "--controller", "pd", "--out", "o", "--bogus"], "coaxjax tune: "),
        (["--bogus", "tune", "--controller", "pd", "--out", "o"], "coaxjax: "),
    ],
)  # fmt: skip
def test_unknown_flags_are_named_with_their_command(argv, fragment, tmp_path, capsys):
    """An unknown flag is reported by the command it was given to (a subcommand, or coaxjax
    itself before one), in one line."""
    rc, err = _cli(capsys, *(str(tmp_path / a) if a == "o" else a for a in argv))
    assert rc == 2
    (line,) = err.strip().splitlines()
    assert line.startswith(fragment) and "unrecognized arguments: --bogus" in line, line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["sweep", "tune", "rare-event", "scenario"])
def test_burn_in_has_the_durations_bound(command, tmp_path, capsys):
    """1e9 s of burn-in (1e12 control steps) overflowed the step counter or aborted XLA."""
    path = tmp_path / "b.toml"
    if command == "sweep":
        path.write_text(SWEEP.replace("burn_in = 0.5", "burn_in = 1e9"))
        argv, where = ["sweep", path], (str(path), "sweep.burn_in")
    elif command == "tune":
        path.write_text(TUNE.replace("burn_in = 0.5", "burn_in = 1e9"))
        argv = ["tune", "--controller", "pd", "--config", path]
        where = (str(path), "tuning.burn_in")
    elif command == "rare-event":
        argv = ["rare-event", "--controller", "pd", "--intensity", "light", "--event", "failed",
                "--burn-in", "1e9"]  # fmt: skip
        where = ("--burn-in",)
    else:
        text = (Path(__file__).parents[1] / "configs" / "scenarios" / "paper.toml").read_text()
        path.write_text(text.replace("burn_in = 5.0", "burn_in = 1e9"))
        argv, where = ["simulate", "--controller", "pd", "--config", path], ("scenario.burn_in",)
    out = tmp_path / "o"
    rc, err = _cli(capsys, *argv, "--out", out)
    assert rc == 2
    _one_line(err, *where, "control steps", "at most 10000000")
    assert not out.exists()


def test_scenario_duration_uses_the_same_check(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text("[scenario]\nduration = 1e12\n")
    rc, err = _cli(capsys, "simulate", "--config", path, "--out", tmp_path / "o")
    assert rc == 2
    _one_line(err, str(path), "scenario.duration", "control steps")


# ----------------------------------------------------- 7. damaged chunk, manifest, checkpoint


def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif how == "flip":  # one byte inside the first array's data: only a checksum sees it
        i = len(data) // 3
        path.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :])
    else:
        path.write_text("{ not json")


@pytest.mark.parametrize("what,how", [("chunk", "truncate"), ("chunk", "flip"),
                                      ("manifest", "garbage")])  # fmt: skip
def test_damaged_sweep_files_are_named_and_recomputed(what, how, finished, sweep_file, tmp_path,
                                                       capsys):  # fmt: skip
    out = tmp_path / "o"
    shutil.copytree(finished, out)
    cache = _cache(out)
    target = sorted(cache.rglob("*.npz"))[1] if what == "chunk" else cache / "manifest.json"
    _damage(target, how)
    before = _snapshot(out)
    rc, err = _cli(capsys, "sweep", sweep_file, "--out", out)  # without --resume: refused
    assert rc == 2, err
    _one_line(err, str(out))
    assert _snapshot(out) == before  # untouched
    rc, err = _run("sweep", sweep_file, "--out", out, "--resume")
    assert rc == 0, err
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and str(target) in warn[0] and "damaged" in warn[0], err
    _same(out, finished)


def test_damaged_tuning_checkpoint_is_named_and_recomputed(tuned_pd, tmp_path, capsys):
    ref, argv = tuned_pd  # conftest: a finished tuning run, once per test run
    out = tmp_path / "o"
    shutil.copytree(ref, out)
    ck = out / "checkpoints" / "pd.npz"
    _damage(ck, "truncate")
    before = _snapshot(out)
    rc, err = _cli(capsys, *argv, "--out", out)  # without --resume: refused
    assert rc == 2, err
    _one_line(err, str(out))
    assert _snapshot(out) == before  # untouched
    rc, err = _run(*argv, "--out", out, "--resume")
    assert rc == 0, err
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and str(ck) in warn[0] and "damaged checkpoint" in warn[0], err
    assert (out / "gains.toml").read_text() == (ref / "gains.toml").read_text()


def test_checkpoint_with_wrong_arrays_exits_2_naming_it(tuned_pd, tmp_path, capsys):
    """A checkpoint that was written but not yet recorded in the manifest (a kill between the
    two) is read whole: one of the wrong shapes exits 2 naming it. (One the manifest lists
    with other bytes is tuned again instead: test_damaged_tuning_checkpoint_...)"""
    ref, argv = tuned_pd
    out = tmp_path / "o"
    shutil.copytree(ref, out)
    ck = out / "checkpoints" / "pd.npz"
    with np.load(ck) as z:
        arrays = {k: z[k] for k in z.files}
    arrays = {k: (np.zeros(7, v.dtype) if k.startswith("theta/") else v) for k, v in arrays.items()}
    arrays["result"] = np.array("")  # unfinished, so that resume loads the arrays
    results.write_npz(ck, **arrays)
    manifest = json.loads((out / MANIFEST).read_text())
    del manifest["files"]["checkpoints/pd.npz"]
    manifest["sha256"] = _digest(manifest)  # as if the kill came before the record
    results.write_json(out / MANIFEST, manifest)
    before = _snapshot(out)
    rc, err = _cli(capsys, *argv, "--out", out, "--resume")
    assert rc == 2
    _one_line(err, str(ck), "damaged checkpoint")
    assert _snapshot(out) == before


# ------------------------------------------------------ 8. gains files without the controller


def test_gains_file_without_the_controller(tmp_path, capsys):
    gains = tmp_path / "pd_only.toml"
    results.write_toml(gains, ctl.gains_to_dict("pd", ctl.default_gains("pd")))
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    rc, err = _cli(capsys, "simulate", "--controller", "smc", "--gains", gains, "--out", out)
    assert rc == 2
    _one_line(err, str(gains), "no gains for smc")
    sweep = tmp_path / "s.toml"
    sets = f'[gains]\nsets = [{{name = "hand"}}, {{name = "g", file = "{gains}"}}]\n'
    sweep.write_text(SWEEP.replace('["pd"]', '["pd", "smc"]') + sets)
    rc, err = _cli(capsys, "sweep", sweep, "--out", out)
    assert rc == 2
    _one_line(err, str(sweep), "gains.sets[1].file", "no gains for smc")
    assert _snapshot(out) == {"keep.txt": b"precious"}


@pytest.mark.parametrize("value", [1e40, 1e-50])
def test_a_gain_outside_float32_is_refused(value, tmp_path, capsys):
    """Gains run in float32: 1e40 would be inf and 1e-50 (which passes "> 0") would be 0."""
    gains = tmp_path / "g.toml"
    d = ctl.gains_to_dict("pd", ctl.default_gains("pd"))
    d["pd"]["roll"]["kp"] = value
    results.write_toml(gains, d)
    out = tmp_path / "o"
    rc, err = _cli(capsys, "simulate", "--controller", "pd", "--gains", gains, "--out", out)
    assert rc == 2
    _one_line(err, str(gains), "pd.roll.kp", "representable in float32")
    assert not out.exists()


@pytest.mark.parametrize(
    "old,new,key",
    [
        ('imu = "icm20602"', 'imu = "icm20602"\ngyro_noise_density = 1e-50 #',
         "sensors.gyro_noise_density"),
        ("servo_tau = 0.028", "servo_tau = 1e40", "actuators.servo_tau"),
        ("kp = 1.0            # [1/s^2]", "kp = 1e39 #", "outer_loop.kp"),
        ("[wind]\n", "[wind]\nspeed = 1e-45\n", "wind.speed"),
        ('vehicle = "coax"', 'vehicle = "VEHICLE"', "vehicle.mass"),
    ],
)  # fmt: skip
def test_scenario_values_outside_float32_are_refused(old, new, key, tmp_path, capsys):
    """The rollout runs in float32: a vehicle, loop, wind or sensor value that would be inf or
    flushed to 0 there is refused, naming the file and key, before anything is computed."""
    text = Path(__file__).parents[1] / "configs" / "scenarios" / "paper_realistic.toml"
    text = text.read_text()
    if old == "[wind]\n":  # the shipped file's speed key goes, the test's own replaces it
        text = text.replace('speed = "from_intensity"\n', "")
    assert old in text, old
    path = tmp_path / "s.toml"
    vehicle = tmp_path / "v.toml"  # the vehicle's own file: mass 1e-40, the rest CoaX
    coax = (Path(__file__).parents[1] / "configs" / "vehicle" / "coax.toml").read_text()
    vehicle.write_text(coax.replace("mass = 0.302", "mass = 1e-40"))
    path.write_text(text.replace(old, new.replace("VEHICLE", str(vehicle)), 1))
    out = tmp_path / "o"
    rc, err = _cli(capsys, "simulate", "--controller", "pd", "--config", path, "--out", out)
    assert rc == 2, err
    _one_line(err, str(vehicle if key == "vehicle.mass" else path), key,
              "representable in float32")  # fmt: skip
    assert not out.exists()


def test_a_tuning_weight_outside_float32_is_refused_before_anything_is_written(tmp_path, capsys):
    cfg = tmp_path / "t.toml"
    cfg.write_text(TUNE + "[objective]\nlambda_effort = 1e300\n")
    out = tmp_path / "o"
    rc, err = _cli(capsys, "tune", "--controller", "pd", "--config", cfg, "--out", out)
    assert rc == 2
    _one_line(err, str(cfg), "objective.lambda_effort", "representable in float32")
    assert not out.exists()


# ---------------------------------------------------------------------- 9. intensity ceiling


@pytest.mark.parametrize(
    "argv,key",
    [
        (["gust", "--model", "dryden", "--duration", "1", "--dt", "0.01", "--intensity", "1e300"],
         "--intensity"),
        (["gust", "--model", "one_minus_cosine", "--duration", "1", "--dt", "0.01",
          "--intensity", "30.5"], "--intensity"),
        (["simulate", "--controller", "pd", "--intensity", "31"], "--intensity"),
        (["sweep", "INTENSITY"], "sweep.intensities[1]"),
    ],
)  # fmt: skip
def test_intensity_has_one_ceiling(argv, key, tmp_path, capsys):
    if argv[-1] == "INTENSITY":
        path = tmp_path / "s.toml"
        path.write_text(SWEEP.replace('"light"', "31.0"))
        argv = ["sweep", str(path)]
    out = tmp_path / "o"
    rc, err = _cli(capsys, *argv, "--out", out)
    assert rc == 2
    _one_line(err, key, "out of range (allowed: 0 to 30 m/s)")
    assert not out.exists()


@pytest.mark.parametrize("dup", ["[0.5, 0.5]", '["light", 0.7716666666666667]'])
def test_an_intensity_given_twice_is_refused(dup, tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SWEEP.replace('[0.0, "light"]', dup))
    out = tmp_path / "o"
    rc, err = _cli(capsys, "sweep", path, "--out", out)
    assert rc == 2
    _one_line(err, str(path), "sweep.intensities[1]", "sweep.intensities[0]", "once")
    assert not out.exists()


def test_a_1_cosine_onset_after_the_run_is_refused(tmp_path, capsys):
    """onset [6, 13] s in a 2.5 s run (no burn-in): a search would report a gust that never
    acts. The onset counts from the start of the run, burn-in included."""
    text = Path(__file__).parents[1] / "configs" / "scenarios" / "worst_case_realistic.toml"
    path = tmp_path / "wc.toml"
    path.write_text(text.read_text().replace("duration = 10.0", "duration = 2.5")
                    .replace("burn_in = 5.0", "burn_in = 0.0"))  # fmt: skip
    out = tmp_path / "o"
    argv = ["worst-case", "--controller", "pd", "--gust", "one_minus_cosine", "--config", path,
            "--budget", "8", "--out", out]  # fmt: skip
    rc, err = _cli(capsys, *argv)
    assert rc == 2
    _one_line(err, str(path), "gust.onset", "past the end of the run at 2.5 s")
    assert not out.exists()


SHORTENED = {  # worst_case_realistic cut to a 1 s flight after its 5 s burn-in
    "sweep": '[sweep]\ncontrollers = ["pd"]\nintensities = ["light"]\nrealisations = 2\n',
    "tune": '[tuning]\nintensities = ["light"]\niterations = 1\nrealisations = 2\n',
}
RARE_SHORTENED = ["rare-event", "--controller", "pd", "--intensity", "light", "--duration", "1",
                  "--config", "worst_case_realistic", "--event", "l2_error_roll > 5"]  # fmt: skip


@pytest.mark.parametrize("command", ["sweep", "tune", "rare-event"])
def test_a_1_cosine_onset_after_a_shortened_run_is_refused(command, tmp_path, capsys):
    """worst_case_realistic's onset [6, 13] s is inside its own 5 + 10 s run, not inside the
    5 + 1 s one a sweep, a tuning job or --duration makes of it."""
    out = tmp_path / "o"
    path = tmp_path / "c.toml"
    if command == "rare-event":
        argv, key, src = RARE_SHORTENED, "--duration", "--duration"
    else:
        path.write_text(SHORTENED[command] + 'scenario = "worst_case_realistic"\n'
                        'gust = "one_minus_cosine"\nduration = 1.0\n')  # fmt: skip
        table = "sweep" if command == "sweep" else "tuning"
        argv = ["sweep", path] if command == "sweep" else ["tune", "--controller", "pd",
                                                           "--config", path]  # fmt: skip
        key, src = f"{table}.duration", str(path)
    rc, err = _cli(capsys, *argv, "--out", out)
    assert rc == 2, err
    _one_line(err, src, key, "gust.onset [6, 13] s", "past the end of the run at 6 s")
    assert not out.exists() or not any(out.iterdir())


# ------------------------------------------------------------------------------- 10. --out


@pytest.mark.parametrize("command", ["gust", "simulate", "paper", "sweep", "tune", "bench"])
@pytest.mark.parametrize("kind", ["file", "empty", "inside_file"])
def test_out_must_be_a_directory(command, kind, sweep_file, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocker = tmp_path / "a_file"
    blocker.write_text("precious")
    out = {"file": str(blocker), "empty": "", "inside_file": str(blocker / "sub")}[kind]
    gust = ["--model", "dryden", "--duration", "1", "--dt", "0.01"]
    rest = {"gust": gust, "sweep": [str(sweep_file)], "tune": ["--controller", "pd"]}
    rest = rest.get(command, [])
    rc, err = _cli(capsys, command, *rest, "--out", out)
    assert rc == 2
    _one_line(err, "--out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]
    assert blocker.read_text() == "precious"


# ------------------------------------------------------------------------------- 11. minor


def test_sigkill_during_a_write_leaves_no_temporaries_after_resume(finished, sweep_file,
                                                                   tmp_path, capsys):  # fmt: skip
    """SIGKILL while a chunk is being written (np.savez made slow to catch the moment): the
    .tmp file is left, no chunk is half-written, --resume removes it and ends bit-identical."""
    out = tmp_path / "o"
    code = (
        "import sys, time, numpy as np; from coaxjax.cli import main; savez = np.savez\n"
        "def slow(*a, **k):\n    savez(*a, **k); time.sleep(600)\n"
        "np.savez = slow\n"
        f"sys.exit(main(['sweep', {str(sweep_file)!r}, '--out', {str(out)!r}]))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: any(out.rglob(".*.npz.*.tmp")), proc)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    tmps = list(out.rglob(".*.tmp"))
    assert tmps and not list(out.rglob("*.npz"))  # killed inside the first chunk's write
    rc, err = _cli(capsys, "sweep", sweep_file, "--out", out, "--resume")
    assert rc == 0, err
    assert not list(out.rglob(".*.tmp"))
    _same(out, finished)


def test_directory_given_as_sweep_file(tmp_path, capsys):
    rc, err = _cli(capsys, "sweep", tmp_path, "--out", tmp_path / "o")
    assert rc == 2
    _one_line(err, str(tmp_path), "is a directory")


@pytest.mark.parametrize(
    "dt,where",
    [("1e-30", ("--duration", "steps")), ("1e-300", ("--dt", "float32")),
     ("5e-324", ("--dt", "float32"))],
)  # fmt: skip
def test_tiny_dt_message_is_short(dt, where, tmp_path, capsys):
    rc, err = _cli(capsys, "gust", "--model", "dryden", "--mean-wind", "10", "--duration", "1",
                   "--dt", dt, "--out", tmp_path / "o")  # fmt: skip
    assert rc == 2
    line = _one_line(err, *where)
    assert len(line) < 200 and not re.search(r"\d{20}", line), line


def test_stale_lock_of_a_dead_process_does_not_block(finished, sweep_file, tmp_path, capsys):
    """The lock is a flock: a run killed with SIGKILL leaves the file but not the lock."""
    out = tmp_path / "o"
    shutil.copytree(finished, out)
    (out / LOCK_NAME).write_text("99999999\n")
    rc, err = _cli(capsys, "sweep", sweep_file, "--out", out, "--resume")
    assert rc == 0, err
    _same(out, finished)


UNCREATABLE = "/proc/coaxjax-no-such/x"  # mkdir fails there (ENOENT) even for root


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
@pytest.mark.parametrize(
    "argv",
    [
        ["gust", "--model", "dryden", "--duration", "1", "--dt", "0.01", "--mean-wind", "5"],
        ["simulate", "--controller", "pd"],
        ["paper", "--realisations", "1"],
        ["bench", "--controller", "pd", "--realisations", "4", "--duration", "0.01",
         "--no-baselines"],
    ],
    ids=lambda a: a[0],
)  # fmt: skip
def test_an_out_that_cannot_be_created_is_refused_before_any_work(argv, capsys):
    rc, err = _cli(capsys, *argv, "--out", UNCREATABLE)
    assert rc == 2, err
    _one_line(err, "--out", "cannot create", UNCREATABLE)
