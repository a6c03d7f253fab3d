"""Resumable tuning checkpoints and the per-iteration history columns.

Part of the `coaxjax.tune` package (its docstring and docs/tuning.md describe the method).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------

HISTORY_FIELDS = (
    "iteration",
    "eps",
    "learning_rate",
    "train_objective",
    "grad_norm",
    "train_failed",
    "nonfinite_grad",
    "heldout_objective",
    "realisation_steps",  # simulated by this iteration's training step (counted, not assumed)
)


def _gain_columns(gains: Any) -> list[str]:
    return [f"{f}_{ax}" for f in type(gains)._fields for ax in ("roll", "pitch")]


def _gain_values(gains: Any) -> list[float]:
    return [float(v) for f in type(gains)._fields for v in np.asarray(getattr(gains, f))]


def checkpoint_path(out: Path, controller: str) -> Path:
    return out / "checkpoints" / f"{controller}.npz"


def save_checkpoint(
    path: Path,
    fingerprint: str,
    iteration: int,
    theta,
    opt_state,
    j_ref: float,
    history: list[list[float]],
    columns: list[str],
    wall: float,
    result: dict | None = None,
) -> None:
    """Atomic npz of the full tuning state: theta, the optax state leaves, the iteration, the
    objective scale, the history rows and (when finished) the result."""
    from coaxjax import results

    arrays = {f"theta/{k}": np.asarray(v) for k, v in theta.items()}
    for i, leaf in enumerate(jax.tree.leaves(opt_state)):
        arrays[f"opt/{i:03d}"] = np.asarray(leaf)
    arrays |= {
        "fingerprint": np.array(fingerprint),
        "iteration": np.array(iteration),
        "j_ref": np.array(j_ref, np.float64),
        "history": np.asarray(history, np.float64).reshape(len(history), len(columns)),
        "columns": np.array(columns),
        "wall": np.array(wall),
        "result": np.array(json.dumps(result) if result is not None else ""),
    }
    results.write_npz(path, **arrays)


def load_checkpoint(path: Path, theta0, opt_state0) -> dict[str, Any]:
    """Inverse of save_checkpoint; the optax state is rebuilt on the tree of `opt_state0`."""

    def like(name: str, ref) -> jnp.ndarray:  # the stored array, of the shape it must have
        value = z[name]
        if np.shape(value) != np.shape(ref):
            raise ValueError(f"{name} has shape {np.shape(value)}, expected {np.shape(ref)}")
        return jnp.asarray(value, jnp.asarray(ref).dtype)

    with np.load(path) as z:
        theta = {k: like(f"theta/{k}", v) for k, v in theta0.items()}
        leaves0, tree = jax.tree.flatten(opt_state0)
        leaves = [like(f"opt/{i:03d}", l0) for i, l0 in enumerate(leaves0)]
        result = str(z["result"])
        return {
            "theta": theta,
            "opt_state": jax.tree.unflatten(tree, leaves),
            "iteration": int(z["iteration"]),
            "j_ref": float(z["j_ref"]),
            "history": [list(map(float, r)) for r in z["history"]],
            "wall": float(z["wall"]),
            "result": json.loads(result) if result else None,
        }


def checkpoint_fingerprint(path: Path) -> str | None:
    """The fingerprint stored in checkpoint `path` (None: no checkpoint). Every array is read,
    so a damaged file (zip CRC, truncation) raises ValueError here, before any work."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            for name in z.files:
                z[name]  # noqa: B018 - reading checks the member's CRC
            return str(z["fingerprint"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"damaged checkpoint ({type(err).__name__})") from None
