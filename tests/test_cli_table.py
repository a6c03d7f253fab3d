"""The CLI's command table (`coaxjax.cli.COMMANDS`) builds the parser and the run functions'
keyword arguments: every subparser has exactly the flags of its groups, every keyword passed is
a parameter of the run function, and --resume is offered exactly where a run can be resumed.
No study runs here."""

from __future__ import annotations

import argparse
import inspect

import pytest

from coaxjax import cli


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    return dict(sub.choices)


def _options(parser: argparse.ArgumentParser) -> set[str]:
    """Option strings and positional dests of a subparser, without -h/--help."""
    names = set()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        names.update(action.option_strings or [action.dest])
    return names


def _namespace(command: cli.Command) -> argparse.Namespace:
    """A namespace holding every flag's default (the distributed flags off)."""
    values = {f.dest: f.options.get("default") for f in command.flags()}
    values.update(
        {f.dest: False for f in command.flags() if f.options.get("action") == "store_true"}
    )
    return argparse.Namespace(command=command.name, **values)


def test_the_table_names_every_subcommand_once():
    names = [c.name for c in cli.COMMANDS]
    assert len(names) == len(set(names))
    assert set(_subparsers()) == set(names)
    assert all(cli.OUT in c.groups for c in cli.COMMANDS)


@pytest.mark.parametrize("command", cli.COMMANDS, ids=lambda c: c.name)
def test_each_subparser_has_exactly_the_flags_of_its_groups(command):
    parser = _subparsers()[command.name]
    expected = [name for f in command.flags() for name in f.names]
    assert len(expected) == len(set(expected)), "a flag given twice"
    assert _options(parser) == set(expected)
    dests = {a.dest for a in parser._actions}
    assert {f.dest for f in command.flags()} <= dests  # Flag.dest agrees with argparse
    assert parser.description == command.help


@pytest.mark.parametrize("command", cli.COMMANDS, ids=lambda c: c.name)
def test_every_keyword_passed_is_a_parameter_of_the_run_function(command):
    kwargs = command.keywords(_namespace(command))
    params = inspect.signature(command.function()).parameters
    assert not set(kwargs) - set(params), f"{command.run} has no {set(kwargs) - set(params)}"
    required = {
        name
        for name, p in params.items()
        if p.default is inspect.Parameter.empty
        and p.kind not in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    }
    assert required <= set(kwargs), f"{command.run} needs {required - set(kwargs)}"


def test_keywords_that_differ_from_the_flags():
    bench = cli.BY_NAME["bench"].keywords(
        argparse.Namespace(
            out="o", realisations=None, duration=None, controller="lqr", no_baselines=True,
            realistic=False, json=True, overwrite=False, into=["x.md"],
        )
    )  # fmt: skip
    assert bench["controllers"] == "lqr" and bench["baselines"] is False
    assert bench["as_json"] is True and "into" not in bench and "no_baselines" not in bench
    rare = cli.BY_NAME["rare-event"].keywords(_namespace(cli.BY_NAME["rare-event"]))
    assert "events" in rare and "event" not in rare
    sweep = cli.BY_NAME["sweep"].keywords(_namespace(cli.BY_NAME["sweep"]))
    assert "sweep" in sweep and "group" in sweep and "distributed" not in sweep


def test_distributed_flags_need_distributed():
    sweep = cli.BY_NAME["sweep"]
    namespace = _namespace(sweep)
    namespace.coordinator = "host:1234"
    with pytest.raises(cli.UsageError, match="--coordinator needs --distributed"):
        sweep.keywords(namespace)


@pytest.mark.parametrize("command", cli.COMMANDS, ids=lambda c: c.name)
def test_resume_is_offered_exactly_by_resumable_commands(command):
    options = _options(_subparsers()[command.name])
    assert ("--resume" in options) == (command.kept is not None)
    if command.kept is not None:
        assert "--overwrite" in options


@pytest.mark.parametrize("command", cli.COMMANDS, ids=lambda c: c.name)
def test_interrupted_message(command, monkeypatch):
    import threading

    from coaxjax import results

    wrote = threading.Event()
    monkeypatch.setattr(results, "_WROTE", wrote)
    argv = [command.name, "--out", "out/x", "--overwrite"]
    namespace = argparse.Namespace(command=command.name, out="out/x")
    if command.kept is not None:  # stopped before the run's first file: nothing to resume
        message = cli._interrupted_message(namespace, argv)
        assert "before anything was written into out/x" in message and "--resume" not in message
    wrote.set()
    message = cli._interrupted_message(argparse.Namespace(command=command.name, out="out/x"), argv)
    if command.kept is None:
        assert message == cli.NOT_RESUMABLE
        return
    assert message.startswith(f"interrupted; the {command.kept} kept in out/x; continue with: ")
    assert message.endswith(f"coaxjax {command.name} --out out/x --resume")
    assert "--overwrite" not in message
    again = cli._interrupted_message(
        argparse.Namespace(command=command.name, out="out/x"), [*argv[:3], "--resume"]
    )
    assert again.count("--resume") == 1
