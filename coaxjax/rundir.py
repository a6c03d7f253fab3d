"""Run directories (`--out DIR` of `coaxjax sweep` and `coaxjax tune`): one run at a time,
never overwritten by accident, damaged files detected.

Contract:
* `check_out(path, flag)`: DIR is a usable directory path (not "", not an existing file, no
  ancestor that is a file); raises ConfigError otherwise.
* `lock(DIR)`: context manager holding an exclusive `flock` on DIR/.coaxjax.lock for the whole
  run. A second run into DIR is refused with ConfigError naming DIR. The kernel drops the lock
  when the process dies (SIGKILL included), so a lock is never stale. On entry, the temporary
  files `.<name>.*.tmp` that an atomic write killed midway left behind (results.atomic_path)
  are removed: with the lock held no other writer can own them.
* `holds_run(DIR)`: whether DIR already holds outputs (anything but the lock file).
* `file_digest(path)`: sha256 of a file's bytes (fingerprints of input files, chunk checksums).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
from collections.abc import Iterator
from pathlib import Path

from coaxjax.validation import ConfigError

LOCK_NAME = ".coaxjax.lock"
TMP_PATTERN = ".*.tmp"  # results.atomic_path: mkstemp(prefix=f".{name}.", suffix=".tmp")


def check_out(path: str | Path, flag: str = "--out") -> Path:
    """`path` as an output directory; ConfigError(flag) if it is empty or names a file."""
    if str(path).strip() == "":
        raise ConfigError(flag, "", "must name a directory, got an empty path")
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists() and not p.is_dir():
            what = "exists and is not a directory" if p == path else f"is inside the file {p}"
            raise ConfigError(flag, "", f"{path} {what}")
    return path


def holds_run(out: Path) -> bool:
    """True when `out` exists and holds anything besides the lock file and stale .tmp files."""
    if not out.is_dir():
        return False
    return any(p.name != LOCK_NAME and not p.match(TMP_PATTERN) for p in out.iterdir())


def remove_stale_temporaries(out: Path) -> list[Path]:
    """Delete the `.<name>.*.tmp` files under `out` (call only with the lock held)."""
    removed = []
    for p in sorted(out.rglob(TMP_PATTERN)):
        if p.is_file() and p.name != LOCK_NAME:
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


@contextlib.contextmanager
def lock(out: Path, flag: str = "--out") -> Iterator[Path]:
    """Create `out`, hold an exclusive lock on it while the block runs, clean stale .tmp files.

    Raises ConfigError(flag) when another process holds the lock (a run in progress).
    """
    out = check_out(out, flag)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(flag, "", f"cannot create {out}: {err.strerror}") from None
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise ConfigError(
                flag,
                "",
                f"{out} is in use by another coaxjax run (pid {owner}); wait for it to end "
                "or choose another directory",
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        remove_stale_temporaries(out)
        yield out
    finally:
        os.close(fd)  # releases the flock


def file_digest(path: str | Path) -> str:
    """sha256 hex digest of the bytes of `path`."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
