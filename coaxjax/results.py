"""Result files: every write is atomic (temporary file + os.replace), so an interrupted command
never leaves a half-written or corrupted file, and an existing file is replaced only whole.

Every finished write is reported to the recorder of the context it runs in (`recording`): the
run directory's driver (coaxjax.studies) lists there, with its sha256, each file its run wrote.
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import io
import json
import math
import os
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

TMP_TAG = "coaxjax-"  # in every temporary's name (rundir.is_temporary)
_WROTE = threading.Event()  # set by the first file this process puts in place


def wrote_any() -> bool:
    """Whether this process has written a file through atomic_path (the CLI's Ctrl-C line:
    a run stopped before its first file has nothing to resume)."""
    return _WROTE.is_set()


# (check, record): called with the path of every file atomic_path is about to write, and has
# just put in place (studies.open_run)
_RECORDER: contextvars.ContextVar[tuple[Callable[[Path], None], Callable[[Path], None]] | None]
_RECORDER = contextvars.ContextVar("coaxjax_results_recorder", default=None)


@contextlib.contextmanager
def recording(check: Callable[[Path], None], record: Callable[[Path], None]) -> Iterator[None]:
    """While the block runs (in this context and the worker threads it starts through
    coaxjax.worker), `check(path)` is called before each file is written here (it may refuse
    the write by raising) and `record(path)` after it is in place."""
    token = _RECORDER.set((check, record))
    try:
        yield
    finally:
        _RECORDER.reset(token)


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path next to `path`; on success it replaces `path` atomically (and
    reports it to the active recorder, `recording`)."""
    path = Path(path)
    hooks = _RECORDER.get()
    if hooks is not None:
        hooks[0](path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # ".<name>.coaxjax-<8 random>.tmp": a name no user file has (rundir.is_temporary)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{TMP_TAG}", suffix=".tmp")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; results are ordinary files
    try:
        yield Path(tmp)
        os.replace(tmp, path)
        _WROTE.set()
        if hooks is not None:
            hooks[1](path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    return write_bytes(path, text.encode())


def jsonable(obj: Any) -> Any:
    """obj with every mapping, sequence, array and scalar as plain JSON values: keys as str,
    tuples and arrays as lists, NumPy scalars as Python numbers, NaN and inf as None, paths as
    str (what write_json writes, and what a run manifest records)."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray | np.generic) or hasattr(obj, "__array__"):
        arr = np.asarray(obj)
        return jsonable(arr.tolist()) if arr.ndim else jsonable(arr.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None  # JSON has no NaN/inf: written as null
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: str | Path, obj: Any) -> Path:
    """JSON with numpy/JAX arrays as lists and non-finite floats as null."""
    return write_text(path, json.dumps(jsonable(obj), indent=2, sort_keys=False) + "\n")


def write_summary(out_dir: str | Path, summary: Mapping[str, Any]) -> Path:
    """`DIR/summary.json`, the machine-readable result every command writes."""
    return write_json(Path(out_dir) / "summary.json", summary)


def write_npz(path: str | Path, **arrays: Any) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()})
    return Path(path)


def write_csv(path: str | Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow(row)
    return write_text(path, buf.getvalue())


def write_toml(path: str | Path, data: Mapping[str, Any]) -> Path:
    return write_text(path, tomli_w.dumps(jsonable(data)))


def markdown_table(
    header: Sequence[str], rows: Iterable[Sequence[Any]], fmt: str = "{:.4g}"
) -> str:
    """A GitHub Markdown table; floats formatted with `fmt`."""

    def cell(v: Any) -> str:
        return fmt.format(v) if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def save_figure(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    """Save a matplotlib figure atomically (format from the suffix) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip("."), bbox_inches="tight")
    plt.close(fig)
    return path
