"""Gains TOML files: loading, validation and writing.

Two formats are read (one line ConfigError naming the file and key on any problem):
  per-controller, configs/gains/<name>.toml:      [roll] kp = ...   [pitch] kp = ...
  multi-controller (what tuning writes):          [pd.roll] kp = ...  [pd.pitch] ...
                                                  [smc.roll] ...      [smc.pitch] ...
Every gain field of the controller must be given for both axes, as a finite number > 0.
Gains are returned as the controller's Gains NamedTuple with leaves of shape (2,) float32,
order (roll, pitch).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from coaxjax.resources import config_dir
from coaxjax.validation import ConfigError, as_float, check_keys, get_table, load_toml

AXES = ("roll", "pitch")


def gains_dir() -> Path:
    """configs/gains/ of the built-ins (package data once installed, see coaxjax.resources)."""
    return config_dir("gains")


def _parse_axes(table: Mapping[str, Any], gains_cls: type, source: Any, prefix: str) -> NamedTuple:
    """{roll: {...}, pitch: {...}} -> Gains with (2,) float32 leaves."""
    check_keys(table, AXES, source, prefix)
    fields = gains_cls._fields
    values = {f: [0.0, 0.0] for f in fields}
    for i, axis in enumerate(AXES):
        if axis not in table:
            raise ConfigError(source, prefix + axis, "missing table (need [roll] and [pitch])")
        sub = get_table(table, axis, source, prefix)
        check_keys(sub, fields, source, f"{prefix}{axis}.")
        for f in fields:
            key = f"{prefix}{axis}.{f}"
            if f not in sub:
                raise ConfigError(source, key, f"missing gain (need: {', '.join(fields)})")
            values[f][i] = as_float(sub[f], source, key, positive=True, float32=True)
    return gains_cls(**{f: jnp.asarray(values[f], jnp.float32) for f in fields})


def parse_gains(
    data: Mapping[str, Any],
    registry: Mapping[str, type],
    source: Any,
    controllers: Iterable[str] | None = None,
    default_name: str | None = None,
) -> dict[str, NamedTuple]:
    """Gains from an already-read TOML table (see module docstring for the formats).

    registry: controller name -> Gains class; controllers: names to return (None: all in the
    table); default_name: controller of a per-controller table (top-level [roll]/[pitch]).
    """
    wanted = None if controllers is None else list(controllers)
    for name in wanted or []:
        if name not in registry:
            raise ConfigError(source, name, f"unknown controller (allowed: {', '.join(registry)})")
    per_controller = any(axis in data for axis in AXES)
    if per_controller:
        name = wanted[0] if wanted and len(wanted) == 1 else default_name
        if name not in registry:
            raise ConfigError(
                source,
                "",
                "top-level [roll]/[pitch] tables need the file to be named <controller>.toml "
                f"(allowed: {', '.join(registry)}) or [<controller>.roll] tables",
            )
        table = {name: dict(data)}
    else:
        table = dict(data)
    check_keys(table, registry, source)
    out = {}
    for name in table:
        if wanted is not None and name not in wanted:
            continue
        sub = get_table(table, name, source)
        out[name] = _parse_axes(sub, registry[name], source, "" if per_controller else f"{name}.")
    for name in wanted or []:
        if name not in out:
            raise ConfigError(source, name, "no gains for this controller in the file")
    return out


def load_gains_file(
    path: str | Path, registry: Mapping[str, type], controllers: Iterable[str] | None = None
) -> dict[str, NamedTuple]:
    """Read a gains TOML (either format) -> {controller name: Gains}."""
    path = Path(path)
    data = load_toml(path)
    return parse_gains(data, registry, path, controllers, default_name=path.stem)


def gains_table(gains: NamedTuple) -> dict[str, dict[str, float]]:
    """Gains with (2,) leaves (or scalars, used for both axes) -> {roll: {...}, pitch: {...}}."""
    out: dict[str, dict[str, float]] = {axis: {} for axis in AXES}
    for field, value in zip(gains._fields, gains, strict=True):
        arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (2,))
        for i, axis in enumerate(AXES):
            out[axis][field] = float(arr[i])
    return out
