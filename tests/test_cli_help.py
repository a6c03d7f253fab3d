"""`coaxjax --help` describes the tool and every command; `coaxjax --version`."""

from __future__ import annotations

import coaxjax
from coaxjax.cli import build_parser, main


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"coaxjax {coaxjax.__version__}"


def test_top_level_help_describes_the_tool_and_lists_every_command(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert "Monte Carlo gust-robustness studies" in text
    assert "argument parsing and exit codes only" not in text  # not the module docstring
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) >= {"gust", "simulate", "paper", "sweep", "tune", "bench"}
    for name, parser in sub.choices.items():
        assert name in text and parser.description in text, name
    assert "Exit status" in text
