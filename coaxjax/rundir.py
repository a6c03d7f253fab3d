"""Run directories (`--out DIR` of `coaxjax sweep` and `coaxjax tune`): one run at a time,
never overwritten by accident, damaged files detected.

Contract:
* `check_out(path, flag)`: DIR is a usable directory path (not "", not an existing file, no
  ancestor that is a file); raises ConfigError otherwise.
* `make_out(path, flag)`: check_out, then DIR created; a DIR that cannot be created raises
  ConfigError (the commands without a lock, gust, simulate, paper and bench, call it before
  any work, as `lock` does).
* `lock(DIR)`: context manager holding an exclusive `flock` on DIR/.coaxjax.lock for the whole
  run. A second run into DIR is refused with ConfigError naming DIR. The kernel drops the lock
  when the process dies (SIGKILL included), so a lock is never stale. The lock file is opened
  without following a symbolic link and must be a regular file with one link: the pid written
  into it can never land in a file it points to. A run refused inside the block (ConfigError)
  removes the lock file it created (DIR itself stays: another command may be about to write
  into it).
* `remove_stale_temporaries(DIR)`: the temporary files `.<name>.<8 random>.tmp` that an atomic
  write killed midway left behind (results.atomic_path); a caller removes them with the lock
  held (no other writer can own them then) and only once it has decided to run, never before
  refusing a directory.
* `holds_run(DIR)`: whether DIR already holds files (anything but the lock file, stale
  temporaries and empty folders).
* `file_digest(path)`: sha256 of a file's bytes (fingerprints of input files, chunk checksums).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import re
import stat
from collections.abc import Iterator
from pathlib import Path

from coaxjax.validation import ConfigError

LOCK_NAME = ".coaxjax.lock"
TMP_PATTERN = ".*.coaxjax-*.tmp"  # results.atomic_path: ".<name>.coaxjax-<8 random>.tmp"
# the names mkstemp gives there (tempfile's 8 characters from [a-z0-9_]) after the tag: a
# user's own ".draft.tmp", "x.tmp" or ".notes.20240101.tmp" is not one of them
_TMP_NAME = re.compile(r"\..+\.coaxjax-[a-z0-9_]{8}\.tmp")


def is_temporary(path: Path) -> bool:
    """Whether `path`'s name is one that results.atomic_path gives its temporary files."""
    return _TMP_NAME.fullmatch(path.name) is not None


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


def make_out(path: str | Path, flag: str = "--out") -> Path:
    """`check_out(path)`, then create it (and its parents): a command calls this before any
    work, so that an output directory it cannot create is refused (ConfigError(flag): exit 2,
    nothing computed) rather than found after the computation."""
    out = check_out(path, flag)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(flag, "", f"cannot create {out}: {err.strerror}") from None
    return out


def holds_run(out: Path) -> bool:
    """True when `out` holds a file (anywhere below it) besides its lock file and stale .tmp
    files, or a symbolic link; empty folders (a run stopped before its first file) do not
    count."""
    if not out.is_dir():
        return False
    for root, dirs, files in os.walk(out):  # never follows a symbolic link
        here = Path(root)
        if any(not (here == out and f == LOCK_NAME) and not is_temporary(here / f) for f in files):
            return True
        if any((here / d).is_symlink() for d in dirs):
            return True
    return False


def remove_stale_temporaries(out: Path) -> list[Path]:
    """Delete atomic_path's temporary files under `out` (call only with the lock held, once
    the run is not refused)."""
    removed = []
    for p in sorted(out.rglob(TMP_PATTERN)):
        if is_temporary(p) and p.is_file() and not p.is_symlink():
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


LOCK_TRIES = 5  # opens of a lock file that a refused run removed at that moment


@contextlib.contextmanager
def lock(out: Path, flag: str = "--out") -> Iterator[Path]:
    """Create `out` and hold an exclusive lock on it while the block runs.

    Raises ConfigError(flag) when another process holds the lock (a run in progress), or when
    DIR/.coaxjax.lock is a symbolic link, not a regular file, or has other hard links. A
    ConfigError raised by the block (a refused run) removes the lock file when this run
    created it.
    """
    out = make_out(out, flag)
    path = out / LOCK_NAME
    for _ in range(LOCK_TRIES):
        fd, created = _open_lock(path, flag)
        if fd is None:  # removed between the create and the open by a refused run: again
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise ConfigError(
                flag,
                "",
                f"{out} is in use by another coaxjax run (pid {owner}); wait for it to end "
                "or choose another directory",
            ) from None
        if _same_file(fd, path):
            break
        os.close(fd)  # a refused run removed it between our open and flock: again
    else:
        raise ConfigError(flag, "", f"{out}: its lock file kept being removed by other coaxjax "
                          "runs while this one took it; try again")  # fmt: skip
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield out
        except ConfigError:  # refused: the lock file goes if it is ours (removed while held)
            if created:
                path.unlink(missing_ok=True)
            raise
    finally:
        os.close(fd)  # releases the flock


def _open_lock(path: Path, flag: str) -> tuple[int | None, bool]:
    """(fd, created) of the lock file, never through a symbolic link; (None, False) when it
    vanished between the exclusive create and the open. ConfigError(flag) when it is not a
    regular file of one link."""
    flags = os.O_RDWR | os.O_NOFOLLOW | os.O_NONBLOCK
    why = None
    created = True
    try:
        fd = os.open(path, flags | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        created = False
        try:
            fd = os.open(path, flags)
        except FileNotFoundError:  # removed by a refused run since the create: again
            return None, False
        except OSError as err:
            loop = err.errno == errno.ELOOP
            why = "is a symbolic link" if loop else f"cannot be opened: {err.strerror}"
    except OSError as err:  # not even created: DIR is not writable (read-only, /proc, ...)
        raise ConfigError(flag, "", f"cannot create the lock file {path}: {err.strerror}; "
                          "--out must be a directory coaxjax can write to") from None  # fmt: skip
    if why is None:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            os.close(fd)
            why = (
                "is not a regular file" if not stat.S_ISREG(st.st_mode) else "has other hard links"
            )
    if why is not None:
        raise ConfigError(flag, "", f"{path} {why}; coaxjax writes its lock only into a file of "
                          "its own: remove it")  # fmt: skip
    return fd, created


def _same_file(fd: int, path: Path) -> bool:
    """Whether `path` still names the open file `fd` (a lock on an unlinked file locks
    nothing)."""
    try:
        st = os.stat(path, follow_symlinks=False)
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)


def file_digest(path: str | Path) -> str:
    """sha256 hex digest of the bytes of `path`."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
