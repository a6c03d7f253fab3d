"""Build hook: the top-level configs/, sweeps/ and benchmarks/ go into the wheel as package data.

They stay where they are in the source tree (the single source of truth, docs/architecture.md);
`build_py` copies them to coaxjax/_builtin/ of the build, which `coaxjax.resources` reads with
importlib.resources once installed. An editable install skips the copy: it reads the source tree.
Everything else about the package is declared in pyproject.toml.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
SHIPPED = ("configs", "sweeps", "benchmarks")  # folders copied as coaxjax/_builtin/<folder>


class BuildPyWithBuiltins(build_py):
    """build_py, then copy SHIPPED into <build_lib>/coaxjax/_builtin (not for editable installs)."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        target = Path(self.build_lib) / "coaxjax" / "_builtin"
        for folder in SHIPPED:
            shutil.rmtree(target / folder, ignore_errors=True)
            shutil.copytree(
                ROOT / folder,
                target / folder,
                ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".*"),
            )


setup(cmdclass={"build_py": BuildPyWithBuiltins})
