"""Command-line interface: argument parsing and exit codes only.

Every command is one row of `COMMANDS`: its name and help, its run function (as a lazy
"module:function" path, imported only when the command runs, so that importing this module
imports no JAX or NumPy), its flag groups, and what an interrupted run keeps (`kept`; None for a
command that cannot be resumed). A `FlagGroup` is a tuple of `Flag`s (one `add_argument` call
each) plus `collect`, which turns the group's parsed values into keyword arguments of the run
function; groups shared by several commands (`OUT`, `RUN_DIR`, `SEED`, `GAINS`, ...) are
defined once. `build_parser` builds every subparser from the table, and `run_command` calls the
run function with the merged keyword arguments of the command's groups.

Exit status: 0 success, 2 bad input (one line on stderr naming the file, key or flag), 1 other.
Every command writes DIR/summary.json; the studies themselves live in their modules.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import operator
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from coaxjax import __version__
from coaxjax.laws import NAMES as LAW_NAMES
from coaxjax.validation import ConfigError

if TYPE_CHECKING:
    from coaxjax.distributed import ProcessGroup

DESCRIPTION = f"""\
coaxjax: JAX-vectorised Monte Carlo gust-robustness studies for the coaxial-rotor MAV of
"Path Following with Coaxial-Rotor MAV in the Presence of Wind Gusts". The 6-DOF model and the
roll/pitch controllers run as the lanes of one vectorised loop over thousands of gust
realisations (Dryden, von Karman, 1-cosine, ...), with statistics instead of one lucky run.
Controllers: {", ".join(LAW_NAMES)}."""
INTO_HELP = (
    "write the run's tables into the generated blocks of a Markdown file "
    "(<!-- begin RUN/FILE.md ... -->, RUN = the name of --out; docs/results.md); repeatable"
)
CONTROLLER_HELP = f"controller name ({', '.join(LAW_NAMES)}), comma-separated names or 'all'"

EPILOG = """\
Configs and sweeps: a bare name (paper, coax, smoke) is a built-in file shipped with the
package; anything else is a path relative to the current directory. Every command writes
DIR/summary.json next to its other outputs. Exit status: 0 success, 2 bad input (one line on
stderr naming the file, key or flag), 1 anything else. `coaxjax COMMAND --help` for the flags
of one command; README.md and docs/ for the method."""

NOT_RESUMABLE = "interrupted; nothing was left half-written (every file is replaced whole)"


class UsageError(Exception):
    """A bad flag or flag value (exit 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        raise UsageError(f"{self.prog}: {message}")


# ---------------------------------------------------------------------------- flag value types


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def _nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def _realisations(text: str) -> int:
    from coaxjax.validation import MAX_REALISATIONS, REALISATIONS_WHY

    value = _positive_int(text)
    if value > MAX_REALISATIONS:
        raise argparse.ArgumentTypeError(
            f"must be <= {MAX_REALISATIONS} ({REALISATIONS_WHY}), got {text!r}"
        )
    return value


def _seed(text: str) -> int:
    from coaxjax.validation import SEED_LIMIT, as_seed

    try:
        return as_seed(int(text), "--seed", "")
    except ValueError:  # int() of a non-integer, or ConfigError (a ValueError) of the range
        raise argparse.ArgumentTypeError(
            f"must be an integer 0 <= seed < 2^31 = {SEED_LIMIT}, got {text!r}"
        ) from None


def _out_dir(text: str) -> Path:
    from coaxjax.rundir import check_out

    try:
        return check_out(text)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(err.message) from None


def _float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _nonnegative_float(text: str) -> float:
    value = _float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


# ------------------------------------------------------------------------------ the table types


@dataclasses.dataclass(frozen=True)
class Flag:
    """One `add_argument` call (`names`, `options`) and how its value reaches the run function:
    as `keyword` (None: the flag's dest), through `convert` (None: as parsed)."""

    names: tuple[str, ...]
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict, hash=False)
    keyword: str | None = None
    convert: Callable[[Any], Any] | None = None

    @property
    def dest(self) -> str:
        """The namespace attribute argparse stores the value in."""
        return self.options.get("dest") or self.names[0].lstrip("-").replace("-", "_")

    def value(self, namespace: argparse.Namespace) -> Any:
        """The parsed value, converted for the run function."""
        value = getattr(namespace, self.dest)
        return value if self.convert is None else self.convert(value)


def flag(
    *names: str,
    keyword: str | None = None,
    convert: Callable[[Any], Any] | None = None,
    **options: Any,
) -> Flag:
    """`Flag` with the `add_argument` call's own spelling: flag("--seed", type=_seed, ...)."""
    return Flag(names, dict(options), keyword, convert)


@dataclasses.dataclass(frozen=True)
class FlagGroup:
    """Flags added together, and `collector`: namespace -> run-function keyword arguments
    (None: `{flag.keyword or flag.dest: value}` for every flag)."""

    name: str
    flags: tuple[Flag, ...]
    collector: Callable[[argparse.Namespace], dict[str, Any]] | None = None

    def collect(self, namespace: argparse.Namespace) -> dict[str, Any]:
        """The run function's keyword arguments from this group's parsed values."""
        if self.collector is not None:
            return self.collector(namespace)
        return {f.keyword or f.dest: f.value(namespace) for f in self.flags}

    def add_to(self, parser: argparse.ArgumentParser) -> None:
        """Add every flag of the group to `parser`."""
        for f in self.flags:
            parser.add_argument(*f.names, **f.options)


@dataclasses.dataclass(frozen=True)
class Command:
    """One subcommand: `run` is "module:function", imported only when the command runs;
    `kept` completes "interrupted; the ... kept in DIR" (None: the command cannot be
    resumed)."""

    name: str
    help: str
    run: str
    groups: tuple[FlagGroup, ...]
    kept: str | None = None

    def flags(self) -> tuple[Flag, ...]:
        """Every flag of the command, in the order they are added."""
        return tuple(f for g in self.groups for f in g.flags)

    def keywords(self, namespace: argparse.Namespace) -> dict[str, Any]:
        """The run function's keyword arguments: the merged `collect` of every group."""
        kwargs: dict[str, Any] = {}
        for g in self.groups:
            kwargs.update(g.collect(namespace))
        return kwargs

    def function(self) -> Callable[..., dict[str, Any]]:
        """Import and return the run function."""
        import importlib

        module, name = self.run.split(":")
        return getattr(importlib.import_module(module), name)


# ---------------------------------------------------------------------------- the flag groups


def _nothing(namespace: argparse.Namespace) -> dict[str, Any]:
    """No keyword arguments: flags that `main` handles itself."""
    return {}


def _process_group(a: argparse.Namespace) -> ProcessGroup:
    """--distributed [--coordinator --num-processes --process-id]: jax.distributed (before
    anything touches a device), else the one-process run (docs/distributed.md)."""
    from coaxjax import distributed

    flags = {"--coordinator": a.coordinator, "--num-processes": a.num_processes,
             "--process-id": a.process_id}  # fmt: skip
    if not a.distributed:
        given = [f for f, v in flags.items() if v is not None]
        if given:
            raise UsageError(f"{given[0]} needs --distributed")
        return distributed.SINGLE
    return distributed.initialize(a.coordinator, a.num_processes, a.process_id)


def _distributed(namespace: argparse.Namespace) -> dict[str, Any]:
    """`group=` of the run function: the process group, joined here, before the run function's
    module is imported (importing the studies already touches the backend)."""
    return {"group": _process_group(namespace)}


OVERWRITE = flag("--overwrite", action="store_true", help="replace the run already in --out")
RESUME = flag("--resume", action="store_true", help="continue an interrupted run in --out")
SEED_FLAG = flag("--seed", type=_seed, default=0, help="0 <= seed < 2^31")
GAINS_FLAG = flag("--gains", default=None, help="gains TOML (e.g. from coaxjax tune)")
CONTROLLER = flag("--controller", required=True, help=CONTROLLER_HELP)

OUT = FlagGroup("out", (flag("--out", type=_out_dir, required=True, help="output directory"),))
RUN_DIR = FlagGroup("run-dir", (RESUME, OVERWRITE))
OVERWRITE_ONLY = FlagGroup("overwrite", (OVERWRITE,))
SEED = FlagGroup("seed", (SEED_FLAG,))
GAINS = FlagGroup("gains", (GAINS_FLAG,))
SCENARIO = FlagGroup(
    "scenario",
    (
        flag("--config", default="paper", help="scenario TOML (path or configs name)"),
        flag("--duration", type=_positive_float, default=None, help="flight time [s]"),
        flag("--burn-in", type=_nonnegative_float, default=None, help="burn-in [s]"),
    ),
)
INTO = FlagGroup(
    "into",
    (flag("--into", action="append", default=None, metavar="FILE.md", help=INTO_HELP),),
    collector=_nothing,  # main writes the tables after the run
)
DISTRIBUTED = FlagGroup(
    "distributed",
    (
        flag(
            "--distributed",
            action="store_true",
            help="one process of a multi-process run (jax.distributed; SLURM and Open MPI are "
            "detected, else give the three flags below); every process runs its share of the "
            "chunks into the shared --out, process 0 assembles (docs/distributed.md)",
        ),
        flag(
            "--coordinator",
            default=None,
            metavar="HOST:PORT",
            help="address of process 0's coordination service",
        ),
        flag("--num-processes", type=_positive_int, default=None, metavar="N"),
        flag("--process-id", type=_nonnegative_int, default=None, metavar="I"),
    ),
    collector=_distributed,
)

GUST = FlagGroup(
    "gust",
    (
        flag("--model", required=True, help="gust model name (dryden, von_karman, ...)"),
        flag("--intensity", default="light", help="number [m/s] or preset name"),
        flag("--airspeed", type=_nonnegative_float, default=None, help="m/s"),
        flag(
            "--mean-wind",
            type=_nonnegative_float,
            default=None,
            metavar="SPEED",
            help="mean wind at the flight altitude [m/s], along +x: added to the turbulence and "
            "its air-relative speed (Taylor) unless --airspeed is given",
        ),
        flag("--altitude", type=_positive_float, default=None, help="m"),
        flag("--duration", type=_positive_float, required=True, help="s"),
        flag("--dt", type=_positive_float, required=True, help="s"),
    ),
)
SIMULATE = FlagGroup(
    "simulate",
    (
        flag("--config", default="paper", help="scenario TOML (path or configs/scenarios name)"),
        flag("--controller", default="all", help=CONTROLLER_HELP),
        flag("--gust", default=None, help="override the scenario's gust model"),
        flag("--intensity", default=None, help="override the gust intensity (number|preset)"),
    ),
)
PAPER = FlagGroup(
    "paper",
    (
        flag("--realisations", type=_realisations, default=100),
        flag("--config", default="paper", help="scenario TOML"),
    ),
)
SWEEP = FlagGroup(
    "sweep",
    (
        flag("sweep", type=Path, help="sweep definition TOML (sweeps/*.toml)"),
        flag("--realisations", type=_realisations, default=None, help="override per cell"),
        flag("--chunk-size", type=_positive_int, default=None, help="realisations per chunk"),
    ),
)
TUNE = FlagGroup(
    "tune",
    (
        CONTROLLER,
        flag("--config", default=None, help="tuning TOML (configs/tuning/*.toml)"),
        flag("--iterations", type=_positive_int, default=None),
        flag("--realisations", type=_realisations, default=None),
        flag(
            "--pareto",
            type=_positive_int,
            default=None,
            metavar="K",
            help="error-effort fronts: tune each controller at K effort weights ([pareto] table)",
        ),
    ),
)
WORST_CASE = FlagGroup(
    "worst-case",
    (
        CONTROLLER,
        flag("--gust", required=True, help="one_minus_cosine | dryden"),
        flag(
            "--config",
            default=None,
            help="scenario TOML (default worst_case_realistic, or worst_case_turbulence for "
            "dryden)",
        ),
        flag("--gains", default=None, help="gains TOML replacing the scenario's (e.g. tune)"),
        flag(
            "--exceedance",
            type=_positive_float,
            default=0.01,
            help="dryden: target probability p of the design point (inverse FORM: the metric is "
            "maximised on ||xi|| = beta = Phi^-1(1 - p))",
        ),
        flag("--budget", type=_positive_int, default=1000, help="simulations per controller"),
        flag(
            "--metric",
            default="l2_error_roll",
            help="metric key to maximise (or max_attitude_error); failure_margin is minimised",
        ),
    ),
)
BENCH = FlagGroup(
    "bench",
    (
        flag("--realisations", type=_realisations, nargs="+", default=None),
        flag("--duration", type=_positive_float, default=None, help="simulated s per run"),
        flag("--controller", default="all", help=CONTROLLER_HELP, keyword="controllers"),
        flag(
            "--no-baselines",
            action="store_true",
            help="time only the JAX path",
            keyword="baselines",
            convert=operator.not_,
        ),
        flag(
            "--realistic",
            action="store_true",
            help="also time the realistic loop (scenario paper_realistic) in the same run",
        ),
        flag(
            "--json",
            action="store_true",
            help="print summary.json instead of the table",
            keyword="as_json",
        ),
    ),
)
RARE_EVENT = FlagGroup(
    "rare-event",
    (
        CONTROLLER,
        flag("--intensity", required=True, help="gust intensity (number [m/s] or preset)"),
        flag(
            "--event",
            action="append",
            required=True,
            help="'METRIC > VALUE' or 'METRIC < VALUE' (failures always count) and/or 'failed'",
            keyword="events",
        ),
        flag("--method", choices=("subset", "cross_entropy"), default="subset"),
        flag(
            "--budget",
            type=_positive_int,
            default=50_000,
            help="most simulations per controller (default 50000)",
        ),
        flag(
            "--samples-per-level",
            type=_positive_int,
            default=2000,
            help="samples per subset level / cross-entropy step (multiple of 10)",
        ),
    ),
)
ENVELOPE = FlagGroup(
    "envelope",
    (
        CONTROLLER,
        flag(
            "--limit",
            required=True,
            help="'METRIC <= VALUE' or 'METRIC >= VALUE' a realisation must meet (and not fail)",
        ),
        flag("--probability", type=_positive_float, default=0.95, help="q in (0, 1)"),
        flag(
            "--method",
            choices=("search", "subset"),
            default="search",
            help="search: N fixed realisations; subset: subset simulation of the tolerance's tail",
        ),
        flag("--realisations", type=_realisations, default=1000, help="search: N"),
        flag(
            "--samples-per-level",
            type=_positive_int,
            default=1000,
            help="subset: samples per level (multiple of 10)",
        ),
        flag(
            "--max-intensity",
            type=_positive_float,
            default=None,
            help="top of the search [m/s] (default: the Taylor limit V / (3 r_u))",
        ),
        flag("--steps", type=_positive_int, default=12, help="bisection steps"),
    ),
)

# ----------------------------------------------------------------------------- the commands

COMMANDS: tuple[Command, ...] = (
    Command(
        "gust",
        "generate one gust record, its PSD and the analytic PSD",
        "coaxjax.gusts.record:run_gust",
        (OUT, GUST, SEED),
    ),
    Command(
        "simulate",
        "one closed-loop realisation per controller, with figures",
        "coaxjax.simulate:run_simulate",
        (OUT, SIMULATE, SEED, GAINS),
    ),
    Command(
        "paper",
        "the paper's Tables 1-2 and Figures 2-21, nominal and Monte Carlo",
        "coaxjax.paper:run_paper",
        (OUT, PAPER, GAINS, OVERWRITE_ONLY, INTO),
    ),
    Command(
        "sweep",
        "Monte Carlo sweep over controllers, gust intensities, gain sets",
        "coaxjax.sweep:run_sweep",
        (OUT, SWEEP, RUN_DIR, INTO, DISTRIBUTED),
        kept="finished chunks are",
    ),
    Command(
        "tune",
        "tune controller gains with optax against the L2 cost",
        "coaxjax.tune:run_tune",
        (OUT, TUNE, RUN_DIR),
        kept="last checkpoints are",
    ),
    Command(
        "worst-case",
        "worst gust per controller: gradient search against random search",
        "coaxjax.worst_case:run_worst_case",
        (OUT, WORST_CASE, SEED, RUN_DIR, INTO),
        kept="finished controllers are",
    ),
    Command(
        "bench",
        "throughput of the JAX path against NumPy and Numba baselines",
        "coaxjax.bench:run_bench",
        (OUT, BENCH, OVERWRITE_ONLY, INTO),
    ),
    Command(
        "rare-event",
        "probability of a rare event (subset simulation, cross-entropy)",
        "coaxjax.rare_study:run_rare_event",
        (OUT, RARE_EVENT, SCENARIO, SEED, GAINS, RUN_DIR),
        kept="finished controllers are",
    ),
    Command(
        "envelope",
        "gust-tolerance envelope by search on the intensity, with a CI",
        "coaxjax.rare_study:run_envelope",
        (OUT, ENVELOPE, SCENARIO, SEED, GAINS, RUN_DIR),
        kept="finished controllers are",
    ),
)
BY_NAME: Mapping[str, Command] = {c.name: c for c in COMMANDS}


def run_command(command: Command, namespace: argparse.Namespace) -> dict[str, Any]:
    """Run `command` on its parsed flags and return its summary. Every group is collected
    before the run function is imported (the distributed group joins jax.distributed, which
    must come before anything touches a device)."""
    kwargs = command.keywords(namespace)
    return command.function()(**kwargs)


def build_parser() -> argparse.ArgumentParser:
    """The `coaxjax` parser: one subparser per row of `COMMANDS`, each with the flags of its
    groups and `handler` (namespace -> summary) as a default."""
    parser = _Parser(
        prog="coaxjax",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"coaxjax {__version__}")
    sub = parser.add_subparsers(
        dest="command", required=True, parser_class=_Parser, title="commands", metavar="COMMAND"
    )
    for command in COMMANDS:
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        for group in command.groups:
            group.add_to(p)
        p.set_defaults(handler=_handler(command))
    return parser


def _handler(command: Command) -> Callable[[argparse.Namespace], dict[str, Any]]:
    """namespace -> summary of `command` (the `handler` default of its subparser)."""
    return functools.partial(run_command, command)


def configure_jax() -> None:
    """Runtime defaults of the CLI (not of the library):

    * one CPU device per core, unless XLA_FLAGS already sets a host device count: the sweep
      shards realisations over devices, and XLA runs one device's loop on one core (measured
      x1.7 on two cores, docs/performance.md); results do not depend on the device count;
    * the persistent compilation cache, in $JAX_COMPILATION_CACHE_DIR or ~/.cache/coaxjax.
    """
    import os

    import jax

    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        # the cores this process may run on (taskset, SLURM --cpus-per-task), not the machine's
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        try:
            jax.config.update("jax_num_cpu_devices", cores or os.cpu_count() or 1)
        except RuntimeError:  # backend already initialised (library use, tests): keep it
            pass
    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(
        os.path.expanduser("~"), ".cache", "coaxjax", "jax"
    )
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _interrupted_message(args: argparse.Namespace, argv: Sequence[str] | None) -> str:
    """What an interrupted command kept (its `kept`), and the command line that continues it:
    the same words without --overwrite, with --resume."""
    import shlex

    from coaxjax import results

    kept = BY_NAME[args.command].kept
    if kept is None:
        return NOT_RESUMABLE
    if not results.wrote_any():  # stopped before the run's first file: nothing to continue
        return (f"interrupted before anything was written into {args.out} (it is as it was); "
                "run the same command again")  # fmt: skip
    words = [w for w in (sys.argv[1:] if argv is None else argv) if w != "--overwrite"]
    if "--resume" not in words:
        words.append("--resume")
    return f"interrupted; the {kept} kept in {args.out}; continue with: " + shlex.join(
        ["coaxjax", *words]
    )


def console_main() -> None:
    """The `coaxjax` console script and `python -m coaxjax`: Ctrl-C (`handle_ctrl_c`), the
    CLI's runtime defaults (`configure_jax`), then `main` on sys.argv, then exit with its
    status."""
    handle_ctrl_c()
    try:
        configure_jax()  # imports JAX: a second or two in which Ctrl-C may arrive
    except KeyboardInterrupt:
        words = sys.argv[1:]
        command = words[0] if words and not words[0].startswith("-") else "start-up"
        print(f"coaxjax {command}: interrupted before the command started; nothing was written",
              file=sys.stderr)  # fmt: skip
        sys.exit(130)
    sys.exit(main())


def handle_ctrl_c() -> None:
    """SIGINT raises KeyboardInterrupt in this process, whatever disposition it inherited.

    Python installs that handler only when SIGINT is not ignored at start-up, and a process
    started by one that ignores SIGINT inherits the ignoring (POSIX exec). A job started in
    the background by a non-interactive shell ignores SIGINT and SIGQUIT (POSIX Shell Command
    Language 2.11; `nohup` adds SIGHUP), and so does everything below it: a test suite or a
    batch script launched that way, its workers, and every `coaxjax` they start, which would
    then swallow Ctrl-C (and `kill -INT`) and run on for minutes.
    The commands' contract is that Ctrl-C stops them at once with exit 130 and the line that
    continues them (docs/run_directories.md), so the CLI sets the handler itself. The handler
    also records the interrupt (`worker.INTERRUPTED`): a KeyboardInterrupt raised while the
    main thread runs a garbage-collector callback (JAX's) is printed as "Exception ignored"
    and lost, and the record lets the waits and `main` stop all the same; that lost exception
    is not printed either (`sys.unraisablehook`), so Ctrl-C still ends with one line.
    """
    import signal

    from coaxjax import worker

    def on_sigint(signum: int, frame: Any) -> None:
        worker.INTERRUPTED.set()
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)
    default_hook = sys.unraisablehook

    def unraisable(info: Any) -> None:  # the lost KeyboardInterrupt: recorded, not printed
        if isinstance(info.exc_value, KeyboardInterrupt):
            worker.INTERRUPTED.set()
            return
        default_hook(info)

    sys.unraisablehook = unraisable


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command (argv without the program name; None: sys.argv[1:]) and return its exit
    status. It leaves the process's JAX configuration as it finds it (in-process callers,
    tests); the console script sets the CLI's runtime defaults first (`console_main`)."""
    try:
        args, extra = build_parser().parse_known_args(argv)
        if extra:  # named with the command they were given to: the subcommand, or coaxjax's own
            given = list(sys.argv[1:] if argv is None else argv)
            head = given[: given.index(args.command)] if args.command in given else []
            who = "coaxjax" if any(e in head for e in extra) else f"coaxjax {args.command}"
            raise UsageError(f"{who}: unrecognized arguments: {' '.join(extra)}")
    except UsageError as err:
        print(str(err), file=sys.stderr)
        return 2
    except SystemExit as err:  # --help
        return int(err.code or 0)
    from coaxjax import worker

    try:
        into = getattr(args, "into", None) or []
        if into:  # checked before anything is computed (coaxjax.report)
            from coaxjax import report

            for f in into:
                report.check_into(f, report.run_name(args.out))
        summary = args.handler(args)
        if worker.INTERRUPTED.is_set():  # a Ctrl-C that a gc callback swallowed (handle_ctrl_c)
            raise KeyboardInterrupt
        if into and (not summary.get("complete", True) or "files" not in summary):
            # a stopped run, or a process of a distributed sweep other than the one that
            # writes the results: nothing to write into FILE yet
            summary.setdefault("warnings", []).append(
                f"--into {', '.join(into)} left as it was: this process wrote no results"
            )
            into = []
        for f in into:
            names = report.write_into(f, args.out, list(summary.get("files", [])))
            # stderr: stdout stays the command's own output (bench --json prints JSON there)
            print(f"coaxjax {args.command}: wrote {', '.join(names)} into {f}", file=sys.stderr)
    except (ConfigError, UsageError) as err:
        print(f"coaxjax {args.command}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"coaxjax {args.command}: {_interrupted_message(args, argv)}", file=sys.stderr)
        if worker.busy():  # an abandoned XLA computation: do not wait for it at shutdown
            import os

            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)
        return 130
    except Exception as err:  # noqa: BLE001 - exit 1 with one line; COAXJAX_DEBUG=1 re-raises
        import os

        if os.environ.get("COAXJAX_DEBUG"):
            raise
        print(f"coaxjax {args.command}: error: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    for line in summary.get("warnings", []) if isinstance(summary, dict) else []:
        print(f"coaxjax {args.command}: warning: {line}", file=sys.stderr)
    message = summary.get("message") if isinstance(summary, dict) else None
    print(message or f"coaxjax {args.command}: wrote {args.out}/summary.json")
    return 0


if __name__ == "__main__":
    console_main()
