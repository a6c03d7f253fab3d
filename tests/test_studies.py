"""The run-directory driver (coaxjax.studies): one set of rules for every command's --out.

A toy study (no simulation) whose units write files through coaxjax.results, as the commands'
do: refusal before anything changes, --resume keeping the units whose files are unchanged,
--overwrite deleting only the replaced run's listed files and only once the new run is
complete, and nothing outside DIR ever written or deleted.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from coaxjax import results
from coaxjax.studies import MANIFEST, Study, open_run, read_manifest, run_study
from coaxjax.studies.driver import _digest
from coaxjax.validation import ConfigError


def _snapshot(root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.is_symlink()
    }


def toy(units=("a", "b"), request=None, computed=None, stop_at=None, extra=()):
    """A study writing DIR/<unit>/value.json per unit and DIR/table.txt (+ `extra` names)."""
    computed = [] if computed is None else computed

    def compute(unit, run):
        if unit == stop_at:
            raise KeyboardInterrupt
        computed.append(unit)
        results.write_json(run.out / unit / "value.json", {"unit": unit})
        return {"value": len(unit)}

    def finish(records, run):
        results.write_text(run.out / "table.txt", json.dumps(records, sort_keys=True))
        for name in extra:
            results.write_text(run.out / name, name)
        return {"command": "toy", "records": records}

    return Study("toy", request or {"n": 1}, units, compute, finish)


def test_a_run_lists_every_file_it_wrote_and_writes_summary_json_last(tmp_path):
    out = tmp_path / "d"
    summary = run_study(toy(), out)
    manifest, why = read_manifest(out)
    assert why is None and manifest["complete"] and manifest["superseded"] == {}
    assert set(manifest["files"]) == {"a/value.json", "b/value.json", "table.txt", "summary.json"}
    from coaxjax.rundir import file_digest

    assert all(file_digest(out / f) == d for f, d in manifest["files"].items())
    assert manifest["units"]["a"] == {"record": {"value": 1}, "files": ["a/value.json"]}
    assert json.loads((out / "summary.json").read_text()) == summary


def test_a_used_directory_is_refused_before_anything_changes(tmp_path):
    out = tmp_path / "d"
    run_study(toy(), out)
    before = _snapshot(out)
    with pytest.raises(ConfigError, match="already holds a run .coaxjax toy.*--resume.*overwrite"):
        run_study(toy(), out)
    with pytest.raises(ConfigError, match="not this toy run"):
        run_study(toy(request={"n": 2}), out, resume=True)  # other settings
    with pytest.raises(ConfigError, match="cannot be combined"):
        run_study(toy(), out, resume=True, overwrite=True)
    assert _snapshot(out) == before


@pytest.mark.parametrize("flags", [{}, {"resume": True}, {"overwrite": True}])
def test_a_directory_of_the_users_is_never_touched(flags, tmp_path):
    """Files but no manifest: not a coaxjax run; refused under every flag, the lock file it
    created removed, the user's files (a stray .tmp included) as they were."""
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "thesis.tex").write_text("\\begin{document}")
    (out / ".draft.tmp").write_text("x")
    with pytest.raises(ConfigError, match="holds files but no coaxjax run"):
        run_study(toy(), out, **flags)
    assert sorted(p.name for p in out.iterdir()) == [".draft.tmp", "thesis.tex"]


def test_resume_keeps_unchanged_units_and_recomputes_a_damaged_one(tmp_path):
    out = tmp_path / "d"
    with pytest.raises(KeyboardInterrupt):
        run_study(toy(units=("a", "b", "c"), stop_at="c"), out)
    assert not (out / "summary.json").exists() and not read_manifest(out)[0]["complete"]
    (out / "b" / "value.json").write_text("{damaged")
    computed = []
    summary = run_study(toy(units=("a", "b", "c"), computed=computed), out, resume=True)
    assert computed == ["b", "c"]  # a kept; b's file changed; c never finished
    assert len(summary["warnings"]) == 1
    assert str(out / "b" / "value.json") in summary["warnings"][0]
    assert "b computed again" in summary["warnings"][0]
    assert summary["records"] == {"a": {"value": 1}, "b": {"value": 1}, "c": {"value": 1}}
    assert json.loads((out / "summary.json").read_text())["warnings"] == summary["warnings"]


def test_overwrite_keeps_the_old_run_until_the_new_one_is_complete(tmp_path):
    out = tmp_path / "d"
    run_study(toy(units=("a", "b"), extra=("old_figure.png",)), out)
    (out / "notes.txt").write_text("mine")  # the user's, in DIR
    old = _snapshot(out)
    # interrupted before it wrote anything: DIR as it was, the old run's manifest included
    with pytest.raises(KeyboardInterrupt):
        run_study(toy(units=("x", "a"), request={"n": 2}, stop_at="x"), out, overwrite=True)
    assert _snapshot(out) == old
    # interrupted after replacing a/value.json: the old summary.json is gone with it
    with pytest.raises(KeyboardInterrupt):
        run_study(toy(units=("a", "x"), request={"n": 2}, stop_at="x"), out, overwrite=True)
    assert not (out / "summary.json").exists()
    assert (out / "old_figure.png").exists() and (out / "b" / "value.json").exists()
    # finished by --resume: the old run's files it did not rewrite go, the user's stay
    summary = run_study(toy(units=("a", "x"), request={"n": 2}), out, resume=True)
    assert summary["records"] == {"a": {"value": 1}, "x": {"value": 1}}
    names = set(_snapshot(out))
    assert names == {"a/value.json", "x/value.json", "table.txt", "summary.json", "notes.txt",
                     MANIFEST, ".coaxjax.lock"}  # fmt: skip
    assert not (out / "b").exists()  # the folder it left empty
    assert read_manifest(out)[0]["superseded"] == {}


def test_a_damaged_manifest_starts_the_run_over_with_a_warning(tmp_path):
    out = tmp_path / "d"
    run_study(toy(), out)
    (out / MANIFEST).write_text("\x00garbage")
    with pytest.raises(ConfigError, match="already holds a run"):
        run_study(toy(), out)
    computed = []
    summary = run_study(toy(computed=computed), out, resume=True)
    assert computed == ["a", "b"]
    assert "run.json" in summary["warnings"][0] and "starts over" in summary["warnings"][0]
    assert read_manifest(out)[0]["complete"]


def test_nothing_outside_dir_is_deleted_or_listed(tmp_path):
    """A manifest naming paths outside DIR: the replacing run deletes none of them, and a
    file written outside DIR during a run is not listed."""
    out = tmp_path / "d"
    (tmp_path / "victim.txt").write_text("keep")
    run_study(toy(), out)
    manifest = read_manifest(out)[0]
    manifest["files"] |= {"../victim.txt": "0", str(tmp_path / "victim.txt"): "0"}
    manifest["sha256"] = _digest(manifest)  # as if the tool had listed them
    results.write_json(out / MANIFEST, manifest)
    with open_run(out, "toy", {"n": 3}, overwrite=True) as run:
        results.write_text(tmp_path / "beside.txt", "x")  # outside DIR: not this run's
        run.complete({"command": "toy"})
    assert (tmp_path / "victim.txt").read_text() == "keep"
    assert "../beside.txt" not in read_manifest(out)[0]["files"]
    assert not (out / "a").exists()  # the replaced run's own files did go


def test_a_symbolic_link_to_a_folder_in_dir_is_refused_and_never_written_through(tmp_path):
    """DIR/a swapped for a link out of DIR: refused before anything changes (every flag); a
    link made while the run goes on stops the write that would pass through it."""
    out = tmp_path / "d"
    outside = tmp_path / "elsewhere"
    run_study(toy(), out)
    (out / "a").rename(outside)
    (out / "a").symlink_to(outside, target_is_directory=True)
    before = (outside / "value.json").read_bytes()
    for flags in ({}, {"resume": True}, {"overwrite": True}):
        with pytest.raises(ConfigError, match="symbolic link to a folder"):
            run_study(toy(request={"n": 2}), out, **flags)
    assert (outside / "value.json").read_bytes() == before
    (out / "a").unlink()

    def compute(unit, run):
        if unit == "b":
            (run.out / "b").mkdir(exist_ok=True)
            (run.out / "b" / "deep").symlink_to(outside, target_is_directory=True)
            results.write_text(run.out / "b" / "deep" / "value.json", "through the link")
        return {}

    with pytest.raises(ConfigError, match="symbolic link"):
        run_study(Study("toy", {"n": 4}, ("a", "b"), compute, lambda r, run: {}), out,
                  overwrite=True)  # fmt: skip
    assert (outside / "value.json").read_bytes() == before


def test_files_written_by_a_worker_thread_are_listed(tmp_path):
    """A unit computed in coaxjax.worker's thread (worst-case writes there) records its files:
    the worker runs in a copy of the caller's context."""
    from coaxjax.worker import call_interruptibly

    out = tmp_path / "d"
    with open_run(out, "toy", {"n": 1}) as run:
        call_interruptibly(results.write_text, out / "from_worker.txt", "x")
        run.complete({"command": "toy"})
    assert "from_worker.txt" in read_manifest(out)[0]["files"]


def test_the_lock_file_of_a_refused_run_goes_and_a_symlinked_manifest_is_not_followed(tmp_path):
    out = tmp_path / "d"
    run_study(toy(), out)
    victim = tmp_path / "victim.json"
    victim.write_text("{}")
    (out / MANIFEST).unlink()
    os.symlink(victim, out / MANIFEST)
    summary = run_study(toy(), out, overwrite=True)  # a damaged manifest: starts over
    assert "symbolic link" in summary["warnings"][0]
    assert victim.read_text() == "{}" and not (out / MANIFEST).is_symlink()


def test_a_run_stopped_before_its_first_file_leaves_dir_as_it_was(tmp_path):
    """No manifest is written before the run's first file: a run refused inside the lock or
    stopped before it wrote anything (an empty unit folder at most) leaves DIR reusable."""
    out = tmp_path / "d"

    def compute(unit, run):
        (run.out / unit).mkdir(exist_ok=True)  # a unit folder, then Ctrl-C before a file
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(Study("toy", {"n": 1}, ("a",), compute, lambda r, run: {}), out)
    assert not (out / MANIFEST).exists()
    run_study(toy(units=("b",)), out)  # no flag needed: DIR holds no file of a run
    with pytest.raises(KeyboardInterrupt):
        run_study(Study("toy", {"n": 1}, ("a",), compute, lambda r, run: {}), out, resume=True)
    assert read_manifest(out)[0]["complete"]  # the finished run's manifest, untouched


def test_a_file_of_the_replaced_run_edited_since_is_left_in_place(tmp_path):
    out = tmp_path / "d"
    run_study(toy(units=("a", "b")), out)
    (out / "b" / "value.json").write_text("my notes")  # the user's now
    summary = run_study(toy(units=("a",), request={"n": 2}), out, overwrite=True)
    assert (out / "b" / "value.json").read_text() == "my notes"
    assert str(out / "b" / "value.json") in summary["warnings"][0]
    assert "edited since" in summary["warnings"][0]
    assert json.loads((out / "summary.json").read_text())["warnings"] == summary["warnings"]


@pytest.mark.parametrize(
    "edit",
    [
        lambda m: m["units"]["a"].update(record={}),  # a record the study never made
        lambda m: m["units"]["a"].update(files=[1]),
        lambda m: m["files"].update({"../victim.txt": "0"}),
    ],
)
def test_a_manifest_edited_by_hand_is_damaged(edit, tmp_path):
    """The manifest carries its own sha256: an edited one is not trusted (a warning, and the
    run starts over), whatever the edit, so no unit is kept from a forged record."""
    out = tmp_path / "d"
    run_study(toy(), out)
    manifest = json.loads((out / MANIFEST).read_text())
    edit(manifest)
    (out / MANIFEST).write_text(json.dumps(manifest))
    assert read_manifest(out)[0] is None
    computed = []
    summary = run_study(toy(computed=computed), out, resume=True)
    assert computed == ["a", "b"] and "run.json" in summary["warnings"][0]


def test_messages_offer_only_the_flags_the_command_has(tmp_path):
    out = tmp_path / "d"
    with open_run(out, "bench", {"n": 1}, resumable=False) as run:
        run.complete({"command": "bench"})
    with pytest.raises(ConfigError) as err:
        with open_run(out, "bench", {"n": 1}, resumable=False):
            pass
    assert "--overwrite" in str(err.value) and "--resume" not in str(err.value)


@pytest.mark.skipif(not Path("/proc/1").is_dir(), reason="Linux /proc")
def test_a_directory_where_no_lock_file_can_be_made_is_named_as_such():
    from coaxjax import rundir

    with pytest.raises(ConfigError, match="cannot create the lock file.*can write to"):
        with rundir.lock(Path("/proc/1")):
            pass


def test_a_dangling_link_or_a_folder_where_a_file_was_is_refused_up_front(tmp_path):
    out = tmp_path / "d"
    run_study(toy(), out)
    (out / "a").rename(tmp_path / "moved")
    (out / "a").symlink_to(tmp_path / "nowhere")  # dangling: a run could mkdir through it
    with pytest.raises(ConfigError, match="symbolic link to a folder .or to nothing"):
        run_study(toy(request={"n": 2}), out, overwrite=True)
    (out / "a").unlink()
    (out / "table.txt").unlink()
    (out / "table.txt").mkdir()  # a folder where the run wrote a file
    before = _snapshot(out)
    for flags in ({"resume": True}, {"overwrite": True}):
        with pytest.raises(ConfigError, match="is a folder where the run in DIR wrote a file"):
            run_study(toy(), out, **flags)
    assert _snapshot(out) == before


def test_a_file_the_run_rewrites_is_not_taken_for_a_users_edit(tmp_path):
    """A checkpoint-like file written many times by the replacing run: no 'edited since'."""
    out = tmp_path / "d"
    run_study(toy(), out)

    def compute(unit, run):
        for k in range(3):
            results.write_json(run.out / unit / "value.json", {"k": k})
        return {}

    summary = run_study(Study("toy", {"n": 2}, ("a", "b"), compute, lambda r, run: {}), out,
                        overwrite=True)  # fmt: skip
    assert summary["warnings"] == []
