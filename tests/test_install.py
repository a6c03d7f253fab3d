"""The package works once installed, outside the source tree.

A wheel is built from a copy of the sources (offline: no build isolation, no index, no
dependencies fetched; setuptools comes with the `test` extra), installed with
`pip install --no-deps --target SITE`, and run with SITE first on PYTHONPATH from an empty
temporary directory: the built-in configs and sweeps must come from the installed package data,
and a relative path given by the user must resolve against that directory.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # docs/development.md: the slow tier

SOURCE = Path(__file__).resolve().parent.parent
# What a wheel is built from (pyproject.toml, setup.py and the folders setup.py ships).
SOURCE_PATHS = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "coaxjax", "configs",
                "sweeps", "benchmarks")  # fmt: skip
TIMEOUT_S = 300  # per subprocess; the whole test takes ~30-60 s on two shared cores

SCENARIO = """
[scenario]
name = "short"
duration = 0.5
vehicle = "coax"
"""

SWEEP = """
[sweep]
name = "tiny"
controllers = ["pd"]
gust = "dryden"
intensities = [0.0, "light"]
realisations = 4
duration = 0.5
burn_in = 0.5
scenario = "paper"
seed = 0
"""


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=TIMEOUT_S)  # fmt: skip
    assert proc.returncode == 0, f"{args} failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """(SITE, empty working directory): the wheel installed into SITE."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    src.mkdir()
    for name in SOURCE_PATHS:
        if (SOURCE / name).is_dir():
            shutil.copytree(SOURCE / name, src / name, ignore=skip)
        else:
            shutil.copy2(SOURCE / name, src / name)
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w",
          str(tmp / "dist"), str(src)], tmp, env)  # fmt: skip
    (wheel,) = (tmp / "dist").glob("coaxjax-*.whl")
    site = tmp / "site"
    _run([*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)], tmp, env)
    work = tmp / "work"
    work.mkdir()
    return site, work


def _env(site: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(site)  # the installed copy first, ahead of the editable install
    env["JAX_PLATFORMS"] = "cpu"
    return env


def test_installed_package_is_the_wheel_and_carries_the_builtins(installed):
    site, work = installed
    code = ("import coaxjax, coaxjax.resources as r; print(coaxjax.__file__); "
            "print(r.builtin_dir('configs')); print(r.builtin_dir('sweeps'))")  # fmt: skip
    lines = _run([sys.executable, "-c", code], work, _env(site)).stdout.split()
    assert all(Path(p).is_relative_to(site) for p in lines), lines
    assert (Path(lines[1]) / "scenarios" / "paper.toml").is_file()
    assert (Path(lines[2]) / "default.toml").is_file()
    # the built-ins are copies of the top-level folders, file for file
    shipped = sorted(p.relative_to(lines[1]) for p in Path(lines[1]).rglob("*.toml"))
    assert shipped == sorted(p.relative_to(SOURCE / "configs")
                             for p in (SOURCE / "configs").rglob("*.toml"))  # fmt: skip


def test_installed_simulate_and_sweep_from_another_directory(installed):
    site, work = installed
    env = _env(site)
    coaxjax = [sys.executable, "-m", "coaxjax"]
    (work / "short.toml").write_text(SCENARIO)  # a user path: resolved against `work`
    _run([*coaxjax, "simulate", "--controller", "pd", "--config", "short.toml", "--out", "sim"],
         work, env)  # fmt: skip
    summary = json.loads((work / "sim" / "summary.json").read_text())
    assert summary["scenario"]["name"] == "short", summary.get("scenario")
    (work / "tiny.toml").write_text(SWEEP)
    _run([*coaxjax, "sweep", "tiny.toml", "--out", "sw"], work, env)
    assert (work / "sw" / "summary.md").is_file() and (work / "sw" / "results.nc").is_file()
    # the console script installed with the wheel runs too
    proc = _run([str(site / "bin" / "coaxjax"), "--version"], work, env)
    assert proc.stdout.strip().endswith(__import__("coaxjax").__version__)
    assert not (work / "out").exists()


def test_installed_bench_finds_its_reference_loops_and_notebooks_say_why_not(installed):
    site, work = installed
    env = _env(site)
    code = ("from coaxjax.bench import import_benchmarks; common, np_loop, nb_loop = "
            "import_benchmarks(); print(np_loop.__file__)")  # fmt: skip
    where = _run([sys.executable, "-c", code], work, env).stdout.strip()
    assert Path(where).is_relative_to(site), where
    proc = subprocess.run([sys.executable, "-m", "coaxjax.notebooks"], cwd=work, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT_S)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "not installed" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
