"""Built-in configuration files, and how a name or a path given by the user resolves.

The top-level `configs/` and `sweeps/` of the source tree are the single source of truth. A wheel
carries a copy made at build time (setup.py copies them to `coaxjax/_builtin/configs` and
`coaxjax/_builtin/sweeps`), read here through `importlib.resources`; a source checkout or an
editable install has no such copy and reads the top-level folders directly.

A path given by the user (anything with a `.toml` suffix or an existing file) resolves against the
current directory, never the source tree; only a bare name (`paper`, `coax`, `default`) means a
built-in file. Leaf module: imports nothing of coaxjax.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

BUILTIN_KINDS = ("configs", "sweeps")
# The source checkout this module was imported from (meaningful only in a checkout: notebooks and
# `make` targets write under REPO_ROOT/out). Never used to find built-in files of an install.
REPO_ROOT = Path(__file__).resolve().parent.parent


def builtin_dir(kind: str) -> Path:
    """Built-in `configs` or `sweeps` folder (package data if installed, else the checkout)."""
    if kind not in BUILTIN_KINDS:
        raise ValueError(f"unknown built-in folder {kind!r} (allowed: {', '.join(BUILTIN_KINDS)})")
    shipped = importlib.resources.files("coaxjax") / "_builtin" / kind
    if shipped.is_dir():
        return Path(str(shipped))  # pip installs unpack to a real directory
    return REPO_ROOT / kind


def config_dir(kind: str) -> Path:
    """configs/<kind>/ of the built-ins (kind: vehicle, gains, gusts, scenarios, tuning)."""
    return builtin_dir("configs") / kind


def resolve_path(name_or_path: str | Path, kind: str) -> Path:
    """A config file by path (against the current directory), or by bare name under configs/<kind>/.

    `resolve_path("coax", "vehicle")` -> the built-in configs/vehicle/coax.toml;
    `resolve_path("my.toml", "vehicle")` -> ./my.toml (a `.toml` suffix always means a user path).
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    return config_dir(kind) / f"{name_or_path}.toml"


def resolve_sweep(name_or_path: str | Path) -> Path:
    """A sweep file by path (against the current directory), or by bare name under sweeps/."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    return builtin_dir("sweeps") / f"{name_or_path}.toml"


def reference_loops_root() -> Path | None:
    """The folder that holds the `benchmarks` package (the NumPy and Numba reference loops of
    `coaxjax bench`): the wheel's coaxjax/_builtin, else the source checkout; None if neither."""
    shipped = Path(str(importlib.resources.files("coaxjax") / "_builtin"))
    for root in (shipped, REPO_ROOT):
        if (root / "benchmarks" / "numpy_loop.py").is_file():
            return root
    return None
