"""Generated blocks in Markdown files (coaxjax/report.py) and `--into` of paper and sweep."""

import os
from pathlib import Path

import pytest

from coaxjax import report
from coaxjax.cli import main
from coaxjax.validation import ConfigError

MD = (
    "# Sweep `t`\nintro\n\n## L2 error [deg]\n\n| a |\n|---|\n| 1 |\n\n"
    "## Failure onset [m/s]\n\nx\n"
)


def _block(name: str, body: str = "old") -> str:
    return f"{report.BEGIN.format(name=name)}\n{body}\n{report.END.format(name=name)}\n"


def test_blocks_are_the_file_and_each_section():
    b = report.blocks_of("run", "summary.md", MD)
    assert list(b) == ["run/summary.md", "run/summary.md#l2-error-deg",
                       "run/summary.md#failure-onset-m-s"]  # fmt: skip
    assert b["run/summary.md#failure-onset-m-s"] == "x"  # the body, without its heading
    assert b["run/summary.md#l2-error-deg"] == "| a |\n|---|\n| 1 |"
    assert b["run/summary.md"] == "**Sweep `t`**" + MD.strip("\n")[len("# Sweep `t`") :]


def test_splice_replaces_only_its_block():
    text = "intro\n" + _block("a/x.md") + "middle\n" + _block("b/x.md") + "outro\n"
    out = report.splice(text, "a/x.md", "new\ntext\n")
    assert out == "intro\n" + _block("a/x.md", "new\ntext") + "middle\n" + _block("b/x.md") + (
        "outro\n"
    )
    assert report.splice(out, "a/x.md", "old") == text  # idempotent round trip
    assert report.block_names(text) == ["a/x.md", "b/x.md"]
    with pytest.raises(ValueError, match="markers"):
        report.splice("no markers", "a/x.md", "x")
    with pytest.raises(ValueError, match="markers"):
        report.splice(_block("a/x.md") + _block("a/x.md"), "a/x.md", "x")


def test_check_into_refuses_a_file_without_a_block_of_the_run(tmp_path):
    f = tmp_path / "doc.md"
    with pytest.raises(ConfigError, match="cannot read"):
        report.check_into(f, "run")
    f.write_text("text\n" + _block("other/summary.md"))
    with pytest.raises(ConfigError, match="no block of run 'run'"):
        report.check_into(f, "run")
    f.write_text(report.BEGIN.format(name="run/summary.md") + "\nno end\n")
    with pytest.raises(ConfigError, match="markers"):
        report.check_into(f, "run")
    f.write_text(_block("run/summary.md"))
    assert report.check_into(f, "run") == f


def test_markers_in_fenced_code_are_examples_not_blocks():
    example = "```toml\n" + _block("run/x.md", "example") + "```\n"
    text = "intro\n" + example + _block("run/x.md") + "outro\n"
    assert report.block_names(text) == ["run/x.md"]  # the fenced one is not a block
    out = report.splice(text, "run/x.md", "new")
    assert out == "intro\n" + example + _block("run/x.md", "new") + "outro\n"


def test_nested_or_overlapping_blocks_are_refused(tmp_path):
    """A block inside another would be lost when the outer one is replaced: refused before a
    run, whichever run's blocks they are."""
    f = tmp_path / "doc.md"
    inner = _block("other/x.md")
    outer = report.BEGIN.format(name="run/x.md") + "\n" + inner + report.END.format(name="run/x.md")
    f.write_text(outer + "\n")
    with pytest.raises(ConfigError, match="overlap"):
        report.check_into(f, "run")


def test_write_into_keeps_line_endings_mode_and_symlink(tmp_path, monkeypatch):
    """The file is rewritten in place: CRLF stays CRLF, its permission bits stay, a symlink
    stays a symlink to the rewritten target; a read-only file is refused before a run."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "t.md").write_text("# T\nrow 1\nrow 2\n")
    target = tmp_path / "doc.md"
    target.write_bytes(("intro\r\n" + _block("run/t.md")).replace("\n", "\r\n").replace(
        "\r\r", "\r").encode())  # fmt: skip
    target.chmod(0o640)
    link = tmp_path / "link.md"
    link.symlink_to(target)
    assert report.write_into(link, run, ["t.md"]) == ["run/t.md"]
    assert link.is_symlink() and link.resolve() == target.resolve()
    data = target.read_bytes().decode()
    assert "**T**\r\nrow 1\r\nrow 2\r\n" in data and "\n" not in data.replace("\r\n", "")
    assert (target.stat().st_mode & 0o777) == 0o640
    # a file the user may not write (os.access decides: root may write a 0o440 file)
    monkeypatch.setattr(report.os, "access", lambda p, mode: mode != os.W_OK)
    with pytest.raises(ConfigError, match="not writable"):
        report.check_into(target, "run")


@pytest.mark.parametrize("command", ["paper", "sweep"])
def test_into_without_a_block_exits_2_before_computing(tmp_path, capsys, command):
    doc = tmp_path / "doc.md"
    doc.write_text("# notes\n" + _block("other/table1.md"))
    before = doc.read_bytes()
    out = tmp_path / "run"
    args = ["paper"] if command == "paper" else ["sweep", "smoke"]
    assert main([*args, "--out", str(out), "--into", str(doc)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--into" in err[0] and "no block of run 'run'" in err[0]
    assert not out.exists() and doc.read_bytes() == before


def test_sweep_into_writes_the_runs_blocks(sweep_run, tmp_path, capsys):
    """`coaxjax sweep ... --into doc.md` replaces the run's blocks by its summary.md and its
    sections, and leaves other runs' blocks and the text around them as they were."""
    sweep_file, out = sweep_run
    run = out.name
    doc = tmp_path / "doc.md"
    keep = _block("other/summary.md", "kept")
    doc.write_text(
        "# Results\n" + _block(f"{run}/summary.md#failure-onset-m-s") + "between\n" + keep
    )
    doc2 = tmp_path / "doc2.md"  # --into repeats: every file gets the run's blocks
    doc2.write_text(_block(f"{run}/summary.md"))
    argv = ["sweep", str(sweep_file), "--out", str(out), "--resume"]
    assert main([*argv, "--into", str(doc), "--into", str(doc2)]) == 0
    whole = report.blocks_of(run, "summary.md", (out / "summary.md").read_text())
    assert doc2.read_text() == _block(f"{run}/summary.md", whole[f"{run}/summary.md"])
    text = doc.read_text()
    section = report.blocks_of(run, "summary.md", (out / "summary.md").read_text())
    assert report.splice(text, f"{run}/summary.md#failure-onset-m-s", "old") == (
        "# Results\n" + _block(f"{run}/summary.md#failure-onset-m-s") + "between\n" + keep
    )
    assert section[f"{run}/summary.md#failure-onset-m-s"] in text
    assert "| pd |" in text and "kept" in text
    # a block naming a section the run does not write: exit 2, the file untouched
    doc.write_text(_block(f"{run}/summary.md#no-such-section"))
    before = doc.read_bytes()
    assert main(["sweep", str(sweep_file), "--out", str(out), "--resume", "--into", str(doc)]) == 2
    assert "no-such-section" in capsys.readouterr().err and doc.read_bytes() == before


@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory):
    """A finished two-cell sweep (its --resume recomputes nothing)."""
    d = tmp_path_factory.mktemp("into")
    sweep_file = d / "t.toml"
    sweep_file.write_text(
        (Path(__file__).parents[1] / "sweeps" / "smoke.toml")
        .read_text()
        .replace('controllers = "all"', 'controllers = ["pd"]')
        .replace('intensities = [0.0, "light", 0.9]', 'intensities = [0.0, "light"]')
        .replace("realisations = 8", "realisations = 4")
        .replace("duration = 3.0", "duration = 0.5")
    )
    out = d / "run"
    assert main(["sweep", str(sweep_file), "--out", str(out)]) == 0
    return sweep_file, out
