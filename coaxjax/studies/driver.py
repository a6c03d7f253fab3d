"""The run-directory driver: one set of rules for every command that writes a run into --out.

A `Study` is one command's validated request (a JSON-able mapping of what it computes; its
sha256 is the run's fingerprint) and the units it is computed in (controllers, weights, ...):
`compute(unit, run)` computes one and returns its record (JSON-able), `finish(records, run)`
writes the outputs and returns the summary. `run_study` drives it inside `open_run`, which
owns DIR (docs/run_directories.md):

* the lock (`coaxjax.rundir.lock`: never through a symbolic link; a second run is refused);
* the refusal checks, all before anything is deleted or written: DIR holding a run needs
  `--resume` (the same command and fingerprint) or `--overwrite`; a DIR holding files but no
  run manifest is never continued, replaced or deleted from;
* the manifest DIR/run.json: command, fingerprint, request, `complete`, the sha256 of every
  file the run wrote (`files`, recorded by `coaxjax.results` as each write lands), the records
  of its finished units with their files (`units`), and the files of the run it replaces
  (`superseded`); written with the run's first file, so that a run refused or stopped before
  it writes anything leaves DIR as it was;
* `--overwrite`: the old files stay until the new run is complete, then the ones the new run
  did not rewrite are deleted (only those the old manifest lists); the old summary.json goes
  the moment the new run replaces one of the old run's files, so no `complete: true` summary
  ever sits beside a partly replaced run;
* `--resume`: a finished unit is kept when every file it wrote still has its recorded
  sha256, else it is computed again with a warning naming the file; a damaged manifest starts
  the run over, with a warning;
* stale temporaries (a write killed midway) are removed once the run goes ahead;
* summary.json, written last; then the run is marked complete.

Ctrl-C needs nothing here: every file is replaced whole, and the manifest is rewritten after
each file, so an interrupted run is continued by `--resume` from what it finished.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coaxjax.validation import ConfigError

MANIFEST = "run.json"
FORMAT = 1  # the manifest's layout


def fingerprint(command: str, request: Mapping[str, Any]) -> str:
    """16 hex digits of the sha256 of the command and its request (canonical JSON)."""
    text = json.dumps({"command": command, "request": request}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Study:
    """One command's run: what it computes and how, for `run_study`.

    command: the CLI command ("worst-case"); request: the validated settings (JSON-able;
    fingerprinted); units: the resumable pieces, computed in this order; compute(unit, run)
    -> the unit's record (JSON-able; its files are written through coaxjax.results, which
    lists them in the manifest); finish(records, run) -> the summary (writes the outputs).
    """

    command: str
    request: Mapping[str, Any]
    units: Sequence[str]
    compute: Callable[[str, Run], dict[str, Any]]
    finish: Callable[[dict[str, dict[str, Any]], Run], dict[str, Any]]


def run_study(study: Study, out: str | Path, *, resume: bool = False,
              overwrite: bool = False) -> dict[str, Any]:  # fmt: skip
    """Run (or continue) `study` into `out`; returns its summary (written as summary.json)."""
    with open_run(out, study.command, study.request, resume=resume, overwrite=overwrite) as run:
        records = {}
        for unit in study.units:
            kept = run.kept(unit)
            records[unit] = kept if kept is not None else run.compute(unit, study.compute)
        return run.complete(study.finish(records, run))


@dataclass
class Run:
    """An open run directory (made by `open_run`): records what the run writes."""

    out: Path
    command: str
    fingerprint: str
    continued: bool  # --resume of a run with this fingerprint
    manifest: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    unrecorded: tuple[str, ...] = ()  # folders (relative) whose files the study lists itself
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _unit_files: list[str] | None = None
    _saved: bool = False  # the manifest is on disk

    def _relative(self, path: Path) -> Path | None:
        """`path` relative to DIR (as written, links not followed), or None outside DIR."""
        try:
            return Path(os.path.abspath(path)).relative_to(os.path.abspath(self.out))
        except ValueError:
            return None

    def check(self, path: Path) -> None:
        """Before `path` is written (coaxjax.results): ConfigError where a folder on its way
        below DIR is a symbolic link (the file would land outside DIR); a warning where it
        replaces a file of the superseded run that was edited since it was written."""
        from coaxjax.rundir import file_digest

        rel = self._relative(path)
        if rel is None:  # outside DIR: not this run's
            return
        if Path(path).parent.resolve() != self.out.resolve() / rel.parent:
            raise ConfigError("--out", "", f"{self.out / rel.parent} is or holds a symbolic link: "
                              "coaxjax writes only inside DIR; remove the link")  # fmt: skip
        digest = self.manifest["superseded"].get(rel.as_posix())
        target = self.out / rel
        if target.is_dir() and not target.is_symlink():
            raise ConfigError("--out", "", f"{target} is a folder where coaxjax writes a file: "
                              "move it away, or choose another --out")  # fmt: skip
        if (
            digest is not None
            and rel.as_posix() not in self.manifest["files"]  # not yet rewritten by this run
            and target.is_file()
            and file_digest(target) != digest
        ):
            self.warnings.append(f"{target}: a file of the replaced run, edited since (its "
                                 "sha256 differs), replaced by this run's")  # fmt: skip

    def record(self, path: Path) -> None:
        """List `path` (just written) with its sha256; called by coaxjax.results."""
        from coaxjax.rundir import file_digest

        relative = self._relative(path)
        if relative is None:  # outside DIR: not this run's
            return
        rel = relative.as_posix()
        if rel == MANIFEST:
            return
        if any(rel.startswith(f"{d}/") for d in self.unrecorded):
            with self._lock:  # listed elsewhere, but DIR now holds this run: the manifest too
                if not self._saved:
                    self._save()
            return
        with self._lock:
            old = self.manifest["superseded"]
            if rel != "summary.json" and rel in old and "summary.json" in old:
                (self.out / "summary.json").unlink(missing_ok=True)  # the replaced run's
                del old["summary.json"]
            self.manifest["files"][rel] = file_digest(path)
            if self._unit_files is not None and rel not in self._unit_files:
                self._unit_files.append(rel)
            self._save()

    def _save(self) -> None:
        """Write the manifest with its own sha256 (atomically; the caller holds the lock)."""
        from coaxjax import results

        self.manifest["sha256"] = _digest(self.manifest)
        results.write_json(self.out / MANIFEST, self.manifest)
        self._saved = True

    def verified(self, rel: str) -> bool:
        """Whether DIR/rel is a file this run (or the one it continues) wrote, unchanged."""
        from coaxjax.rundir import file_digest

        digest = self.manifest["files"].get(rel)
        path = self.out / rel
        return digest is not None and path.is_file() and file_digest(path) == digest

    def kept(self, unit: str) -> dict[str, Any] | None:
        """The record of a finished unit of the run this one continues, or None (not finished,
        or one of its files changed or gone: then a warning names it)."""
        entry = self.manifest["units"].get(unit)
        if entry is None:
            return None
        bad = next((f for f in entry["files"] if not self.verified(f)), None)
        if bad is not None:
            self.warnings.append(f"{self.out / bad}: damaged or missing (not the bytes this "
                                 f"run wrote); {unit} computed again")  # fmt: skip
            with self._lock:
                del self.manifest["units"][unit]
            return None
        return entry["record"]

    def compute(self, unit: str, fn: Callable[[str, Run], dict[str, Any]]) -> dict[str, Any]:
        """fn(unit, self), its files and record listed as the unit's."""
        from coaxjax import results

        self._unit_files = []
        try:
            record = fn(unit, self)
        finally:
            files, self._unit_files = self._unit_files, None
        with self._lock:
            self.manifest["units"][unit] = {"record": results.jsonable(record), "files": files}
            self._save()
        return record

    def complete(self, summary: dict[str, Any]) -> dict[str, Any]:
        """Write summary.json (`warnings`: the run's, then the summary's own), then delete the
        superseded run's files that this one did not rewrite and mark the run complete. A
        summary with `complete: false` (a run stopped on purpose) is returned as it is."""
        from coaxjax import results

        if summary.get("complete", True) is False:
            return summary
        summary["warnings"] = [*self.warnings, *summary.get("warnings", [])]
        results.write_summary(self.out, summary)  # last of the run's files
        with self._lock:
            old = self.manifest["superseded"]
            edited = [r for r in sorted(set(old) - set(self.manifest["files"]))
                      if not _remove_listed(self.out, r, old[r])]  # fmt: skip
            self.manifest["superseded"] = {}
            self.manifest["complete"] = True
            self._save()
        if edited:
            why = "a file of the replaced run, edited since (its sha256 differs): left in place"
            summary["warnings"] += [f"{self.out / r}: {why}" for r in edited]
            results.write_summary(self.out, summary)
        return summary


def _remove_listed(out: Path, rel: str, digest: str) -> bool:
    """Delete DIR/rel, a file the manifest lists with sha256 `digest`, and the folders that
    leaves empty, up to DIR; never a folder, a symbolic link, a file outside DIR or one whose
    bytes changed since the run wrote it (False: left in place)."""
    from coaxjax.rundir import file_digest

    path = out / rel
    try:
        path.resolve(strict=False).parent.relative_to(out.resolve())
    except ValueError:
        return True  # not below DIR: nothing of this run's to delete
    if path.is_symlink() or not path.is_file():
        return True  # gone, or no longer the file the run wrote
    if file_digest(path) != digest:
        return False
    path.unlink()
    for parent in path.parents:
        if parent == out or not parent.is_dir() or parent.is_symlink() or any(parent.iterdir()):
            break
        parent.rmdir()
    return True


def _digest(manifest: Mapping[str, Any]) -> str:
    """sha256 of the manifest's content (canonical JSON, without its own `sha256`): an edited
    or half-written manifest does not match it."""
    body = {k: v for k, v in manifest.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def read_manifest(out: Path) -> tuple[dict[str, Any] | None, str | None]:
    """(manifest, None) from DIR/run.json; (None, None) where there is none; (None, why)
    where it cannot be read or is not a manifest of this format."""
    path = out / MANIFEST
    if not path.exists() and not path.is_symlink():
        return None, None
    if path.is_symlink() or not path.is_file():
        return None, "is a symbolic link or not a file"
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        return None, f"cannot be read ({type(err).__name__})"
    keys = {"format", "command", "fingerprint", "request", "complete", "files", "units",
            "superseded"}  # fmt: skip
    if (
        not isinstance(data, dict)
        or not keys <= set(data)
        or data["format"] != FORMAT
        or not all(isinstance(data[k], dict) for k in ("files", "units", "superseded"))
        or not all(
            isinstance(u, dict)
            and isinstance(u.get("files"), list)
            and all(isinstance(f, str) for f in u["files"])
            and isinstance(u.get("record"), dict)
            for u in data["units"].values()
        )
    ):
        return None, "is not a coaxjax run manifest of this version"
    if data.get("sha256") != _digest(data):
        return None, "does not match its own sha256 (edited or damaged)"
    return data, None


def describe(manifest: Mapping[str, Any]) -> str:
    """'coaxjax sweep, fingerprint F, complete' for messages."""
    state = "complete" if manifest.get("complete") else "not complete"
    return f"coaxjax {manifest['command']}, fingerprint {manifest['fingerprint']}, {state}"


@contextlib.contextmanager
def open_run(
    out: str | Path,
    command: str,
    request: Mapping[str, Any],
    *,
    resume: bool = False,
    overwrite: bool = False,
    unrecorded: tuple[str, ...] = (),
    resumable: bool = True,
) -> Iterator[Run]:
    """Lock `out`, decide (or refuse, ConfigError, before anything is deleted) what happens to
    what it holds, and yield the `Run` that records this run's files (module docstring).

    `unrecorded`: folders of DIR whose files the study keeps its own manifest of (the sweep's
    chunk caches); their files are not listed in run.json. `resumable`: whether the command
    offers --resume (paper and bench do not; their messages do not suggest it).
    """
    from coaxjax import results, rundir

    if resume and overwrite:
        raise ConfigError("--overwrite", "", "cannot be combined with --resume (one continues "
                          "the run in --out, the other replaces it)")  # fmt: skip
    fp = fingerprint(command, request)
    with rundir.lock(rundir.check_out(out)) as out:
        previous, damaged = read_manifest(out)
        warnings: list[str] = []
        continued = _decide(out, command, fp, previous, damaged, resume, overwrite, warnings,
                            resumable)  # fmt: skip
        rundir.remove_stale_temporaries(out)  # of a killed write; only once the run goes ahead
        manifest: dict[str, Any] = {
            "format": FORMAT,
            "command": command,
            "fingerprint": fp,
            "request": results.jsonable(request),
            "complete": False,
            "files": {},
            "units": {},
            "superseded": {},
        }
        if continued:
            manifest |= {k: previous[k] for k in ("files", "units", "superseded")}
        elif previous is not None:  # replaced: its files (and those it replaced) go at the end
            manifest["superseded"] = previous["superseded"] | previous["files"]
        # written with the run's first file (Run.record): a run refused or stopped before it
        # writes anything leaves DIR as it was
        run = Run(out, command, fp, continued, manifest, warnings, unrecorded)
        with results.recording(run.check, run.record):
            yield run


def _linked_folder(out: Path) -> Path | None:
    """The first symbolic link below DIR that is not a link to a regular file (a link to a
    folder, or a dangling one, which a run could make a folder through), or None."""
    for root, dirs, files in os.walk(out):  # never follows a symbolic link
        for name in [*dirs, *files]:
            path = Path(root) / name
            if path.is_symlink() and not path.is_file():
                return path
    return None


def _decide(out: Path, command: str, fp: str, previous: dict | None, damaged: str | None,
            resume: bool, overwrite: bool, warnings: list[str],
            resumable: bool = True) -> bool:  # fmt: skip
    """Whether this run continues the one in `out`; ConfigError where it may not run."""
    from coaxjax import rundir

    linked = _linked_folder(out)
    if linked is not None:
        why = "is a symbolic link to a folder (or to nothing)"
        raise ConfigError("--out", "", f"{linked} {why}: coaxjax writes and deletes only "
                          "inside DIR; remove the link")  # fmt: skip
    if not rundir.holds_run(out):
        return False
    path = out / MANIFEST
    if previous is None and damaged is None:
        verb = "continued" if resume else "replaced" if overwrite else "touched"
        raise ConfigError("--out", "", f"{out} holds files but no coaxjax run ({path} is "
                          f"missing): nothing in it is {verb}; choose another --out")  # fmt: skip
    if not (resume or overwrite):
        what = describe(previous) if previous is not None else f"{path} {damaged}"
        how = "continue it with --resume, replace it" if resumable else "replace it"
        raise ConfigError("--out", "", f"{out} already holds a run ({what}); {how} with "
                          "--overwrite, or choose another directory")  # fmt: skip
    if previous is not None:  # a folder now where the run listed a file: a write would fail
        for rel in sorted({**previous["files"], **previous["superseded"]}):
            if (out / rel).is_dir() and not (out / rel).is_symlink():
                raise ConfigError("--out", "", f"{out / rel} is a folder where the run in "
                                  "DIR wrote a file: move it away, or choose another "
                                  "--out")  # fmt: skip
    if damaged is not None:
        warnings.append(f"{path} {damaged}: the run starts over (the files it listed stay "
                        "in DIR, unknown to this run)")  # fmt: skip
        return False
    if overwrite:
        return False
    if previous["command"] != command or previous["fingerprint"] != fp:
        raise ConfigError("--resume", "", f"{out} holds another run ({describe(previous)}), "
                          f"not this {command} run (fingerprint {fp}: other settings or edited "
                          "input files); use --overwrite or another --out")  # fmt: skip
    return True
