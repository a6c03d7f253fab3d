"""The replay files of `coaxjax worst-case`: a scenario TOML per controller that `coaxjax
simulate --config` flies to the reported `worst_metric` (docs/stress.md, "Replay").

The file is the searched scenario's document with its `[gust]` table replaced by the worst gust
(1-cosine: intervals collapsed to the worst values; turbulence: `noise_file`, the worst xi
beside the TOML), the intensity as a number and the resolved mean wind written out, so the
replay does not depend on presets or on where it is run from.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from coaxjax.config import Scenario
from coaxjax.validation import load_toml


def replay_document(scenario: Scenario, controller: str, gust: dict[str, Any]) -> dict:
    """The scenario TOML (as a dict) of the source scenario with `[gust]` = `gust` (its
    `model`, `intensity` [m/s] as a number, `drag` and the worst gust's keys), vehicle and gains
    files as absolute paths, and the scenario's resolved mean wind at the flight altitude."""
    data = load_toml(scenario.source) if scenario.source != "<defaults>" else {}
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    sc = dict(data.get("scenario", {}))
    sc["name"] = f"worst_{controller}"
    sc["description"] = (
        f"worst {gust['model']} gust for {controller} found by coaxjax worst-case in "
        f"{scenario.name}"
    )
    for k in ("vehicle", "gains"):
        if k in sc and Path(str(sc[k])).exists():
            sc[k] = str(Path(str(sc[k])).resolve())
    if scenario.gains:
        sc["gains"] = str(Path(scenario.gains).resolve())
    data["scenario"] = sc
    data["gust"] = gust
    if scenario.wind is not None and math.hypot(*scenario.mean_wind) > 0.0:
        data["wind"] = {
            "speed": math.hypot(*scenario.mean_wind),
            "reference": "altitude",
            "direction": scenario.wind.direction,
            "reason": f"the mean wind of {scenario.source} at the flight altitude",
        }
    return data


def turbulence_replay_toml(scenario: Scenario, controller: str, noise_file: str) -> dict:
    """The replay document of one turbulence realisation: the scenario's turbulence model, its
    options as resolved (airspeed and axis included, so the filters are the searched ones) and
    `noise_file` (a path relative to the TOML) holding its xi."""
    gust: dict[str, Any] = {
        "model": scenario.gust,
        "intensity": float(scenario.intensity),
        "drag": scenario.gust_drag,
    }
    for k, v in scenario.gust_options:
        gust[k] = list(v) if isinstance(v, tuple) else v
    gust["noise_file"] = noise_file
    return replay_document(scenario, controller, gust)
