"""Shared fixtures. Tests run on the CPU in float32 unless they enter `jax.enable_x64(True)`."""

import contextlib
import fcntl
import os
import signal
import tomllib
from collections.abc import Callable
from pathlib import Path

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Share compiled programs between tests (and test runs) through JAX's persistent cache.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


@pytest.fixture(autouse=True)
def signals_left_alone():
    """Every test leaves the worker's SIGHUP, SIGINT, SIGQUIT and SIGTERM dispositions as it
    found them: a test that ignored one would pass it on to every child the worker starts
    (docs/development.md, "Ctrl-C in tests")."""
    sigs = (signal.SIGHUP, signal.SIGINT, signal.SIGQUIT, signal.SIGTERM)
    before = [signal.getsignal(s) for s in sigs]
    yield
    changed = [s.name for s, b in zip(sigs, before, strict=True) if signal.getsignal(s) != b]
    assert not changed, f"the test changed the disposition of {', '.join(changed)}"


@pytest.fixture
def refused_untouched(tmp_path, capsys):
    """check(text, key): a sweep file of `text` makes `coaxjax sweep` exit 2 with one line
    naming `key`, and an output directory holding a user's summary.json is left as it was."""
    from coaxjax.cli import main

    def check(text: str, key: str) -> None:
        path = tmp_path / "bad.toml"
        path.write_text(text)
        out = tmp_path / "out"
        out.mkdir(exist_ok=True)
        (out / "summary.json").write_text("precious")
        assert main(["sweep", str(path), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and key in err, err
        assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
        assert (out / "summary.json").read_text() == "precious"

    return check


@pytest.fixture(scope="session")
def once_per_run(tmp_path_factory, worker_id) -> Callable[[str, Callable[[Path], None]], Path]:
    """once(name, make) -> DIR: `make(DIR)` run once per test run, whichever pytest-xdist
    worker asks first (under a file lock; the others wait for it and read DIR). DIR lies in the
    run's own temporary root, shared by its workers and by no other run. For studies a test
    and a notebook (or a CLI child) both run: the second finds every program in the persistent
    compilation cache instead of compiling it again at the same time."""
    base = tmp_path_factory.getbasetemp()
    root = base if worker_id == "master" else base.parent  # one run's, not every run's

    def once(name: str, make: Callable[[Path], None]) -> Path:
        out = root / name
        done = root / f"{name}.done"
        with open(root / f"{name}.lock", "w") as fh, contextlib.ExitStack() as stack:
            fcntl.flock(fh, fcntl.LOCK_EX)
            stack.callback(fcntl.flock, fh, fcntl.LOCK_UN)
            if not done.exists():
                out.mkdir(exist_ok=True)
                make(out)
                done.touch()
        return out

    return once


# The tiny tuning job of the tuning tests (tests/test_tune.py, tests/test_bad_input.py): one
# `coaxjax tune` of it per test run (tuned_pd).
TINY_TUNING = """
[tuning]
scenario = "paper"
duration = 1.0
burn_in = 0.5
intensities = ["light"]
iterations = 4
realisations = 8
seed = 5
checkpoint_every = 1
[objective]
lambda_effort = 1.0
[optimizer]
learning_rate = 0.1
[heldout]
seed = 6
realisations = 16
eval_every = 2
"""


@pytest.fixture(scope="session")
def tiny_tuning(once_per_run) -> Path:
    """The TINY_TUNING TOML file."""
    return once_per_run("tiny_tuning", lambda d: (d / "tiny.toml").write_text(TINY_TUNING)) / (
        "tiny.toml"
    )


@pytest.fixture(scope="session")
def tuned_pd(once_per_run, tiny_tuning) -> tuple[Path, list[str]]:
    """DIR of a finished, uninterrupted `coaxjax tune --controller pd` of tiny_tuning, and the
    argv that made it, less --out."""
    from coaxjax.cli import main

    argv = ["tune", "--controller", "pd", "--config", str(tiny_tuning)]

    def make(out: Path) -> None:
        assert main([*argv, "--out", str(out)]) == 0

    return once_per_run("tuned_pd", make), argv


@pytest.fixture(scope="session")
def paper_small(once_per_run) -> Path:
    """DIR of `coaxjax paper` at the paper notebook's small size (coaxjax.notebooks.SMALL: the
    paper scenario at its DURATION, REALISATIONS Monte Carlo flights), scenario written as the
    notebook writes it: DIR/scenario.toml, the study's files in DIR/paper."""

    def make(out: Path) -> None:
        from coaxjax import notebooks, results
        from coaxjax.cli import main
        from coaxjax.config import resolve_path

        small = notebooks.SMALL["paper_reproduction"]
        data = tomllib.loads(resolve_path("paper", "scenarios").read_text())
        data["scenario"]["duration"] = float(small["DURATION"])
        cfg = results.write_toml(out / "scenario.toml", data)
        argv = ["paper", "--config", str(cfg), "--realisations", str(small["REALISATIONS"])]
        assert main([*argv, "--out", str(out / "paper")]) == 0

    return once_per_run("paper_small", make)
