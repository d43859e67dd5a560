"""vprsearch: hyperparameter search for visual place recognition models (argparse only).

The ``vprsearch`` command: :func:`main` parses the sub-command, runs its handler and
turns every :class:`~vprsearch.errors.VprsearchError` into one line on stderr and exit
code 2. The package has one module per job:

- ``parser.py``: the sub-commands' arguments, one function each;
- ``plan.py``: what ``run`` starts or resumes (space, flags, run folder), checked;
- ``run.py``: the rest of ``run``: devices, workers, the study, its end report;
- ``commands.py``: every other sub-command;
- ``common.py``: :class:`UsageError`, ``KEY=VALUE`` flags, one-line messages, readers.

``_cmd_run`` and the Dask scheduler probe stay here, with the handlers bound in
:func:`build_parser`, so that the names a caller (or a test) replaces on this module are
the ones the command uses.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import warnings
from collections.abc import Sequence

from .._version import __version__
from ..errors import VprsearchError
from ..logs import LEVELS, console, run_log, stage
from . import parser as _parser
from .commands import (
    _cmd_compare as _cmd_compare,
    _cmd_evaluate as _cmd_evaluate,
    _cmd_export as _cmd_export,
    _cmd_leaderboard as _cmd_leaderboard,
    _cmd_optimizers as _cmd_optimizers,
    _cmd_plot as _cmd_plot,
    _cmd_replay as _cmd_replay,
    _cmd_report as _cmd_report,
    _cmd_spaces as _cmd_spaces,
    _cmd_surrogate as _cmd_surrogate,
    _cmd_table as _cmd_table,
    _cmd_trials as _cmd_trials,
)
from .common import UsageError as UsageError, _one_line, parse_assignments as parse_assignments
from .plan import (
    DEFAULT_BUDGET as DEFAULT_BUDGET,
    DEFAULT_OPTIMIZER as DEFAULT_OPTIMIZER,
    _load_space as _load_space,
    _new_run,
    _resumed_run,
)
from .run import (
    _announce,
    _check_devices,
    _check_flags,
    _device_flags,
    _open_study,
    _plan_text,
    _run_study,
    _workers_and_executor,
)
from .train import train_args

SCHEDULER_TIMEOUT = 10.0  # s for an address to answer as a Dask scheduler


def _check_scheduler(address: str) -> None:
    """Fail fast (and before writing anything) when ``address`` is not a live Dask scheduler."""
    from ..executors.base import ExecutorError
    from ..executors.dask_probe import probe_scheduler

    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    try:  # a closed port is told at once, without starting a Dask client
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=5):
            pass
    except (OSError, ValueError) as e:
        raise UsageError(f"cannot reach Dask scheduler at {address}: {e}") from None
    try:
        probe_scheduler(address, timeout=SCHEDULER_TIMEOUT)
    except ExecutorError as e:
        raise UsageError(str(e)) from None


def _cmd_run(args: argparse.Namespace) -> int:
    """``vprsearch run``: every setting checked before the run folder is made, then the study."""
    from ..optimizers.base import OptimizerError, get_optimizer

    _check_flags(args)
    plan = _resumed_run(args) if args.resume is not None else _new_run(args)
    try:
        get_optimizer(plan.optimizer)
    except OptimizerError as e:
        raise UsageError(str(e)) from None
    if args.executor == "dask" and args.scheduler:
        _check_scheduler(args.scheduler)  # before the run folder is made
    device_flags = _device_flags(args, plan.meta, plan.space)
    workers, executor = _workers_and_executor(args, plan, device_flags)
    devices = None
    if device_flags:
        from_meta = bool(plan.meta.get("runtime")) and args.device is None and args.precision is None
        devices = _check_devices(device_flags, plan.space, executor, workers, args.scheduler, plan.run_dir, from_meta)
    with warnings.catch_warnings(record=True) as early:  # before run.log can exist
        study = _open_study(args, plan, workers, executor, device_flags)
    with run_log(plan.run_dir):  # the start line, the warnings and the summary in run.log too
        _announce(args, plan, study, f"{executor} x{workers}{_plan_text(devices)}")
        for w in early:  # e.g. a grid larger than its budget, told when the optimizer was made
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        return _run_study(study, plan.run_dir)


EXAMPLES = """examples:
  vprsearch run --space functions/sphere --optimizer random --budget 50   # 10-d Sphere, seconds
  vprsearch run --space search_spaces/forestsnet.yaml --budget 12 --workers 2
  vprsearch run --resume runs/forestsnet-roa-s0-20261213-101500 --budget 24
  vprsearch leaderboard runs/forestsnet-roa-s0-20261213-101500 --top 5
  vprsearch compare runs/sphere-random-s0-20261213-101500 runs/sphere-roa-s0-20261213-101700
  vprsearch optimizers -v

every sub-command takes --quiet and --log-level; `vprsearch COMMAND --help` for its flags"""


def _global_flags(p: argparse.ArgumentParser, top: bool) -> None:
    """``--quiet`` and ``--log-level``, before or after the sub-command (a sub-command's
    copy has no default, so it never undoes the one given before it)."""
    kw = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument("--quiet", action="store_true", help="no progress (warnings, errors and the summary stay)", **kw)
    p.add_argument(
        "--log-level",
        choices=tuple(LEVELS),
        type=str.lower,
        help="what stderr shows: debug, info (default: progress, start lines), warning or error; "
        "a run's run.log is at info (debug with debug)",
        **({"default": "info"} if top else kw),
    )


def build_parser() -> argparse.ArgumentParser:
    """The ``vprsearch`` parser, each sub-command's handler bound as ``func``."""
    p = argparse.ArgumentParser(
        prog="vprsearch",
        description=__doc__.splitlines()[0],
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"vprsearch {__version__}")
    _global_flags(p, top=True)
    sub = p.add_subparsers(dest="command", required=True)
    # the handlers are read from this module's namespace when the parser is built
    for add, func in (
        (_parser.add_run, _cmd_run),
        (_parser.add_train, lambda args: _cmd_run(train_args(args))),  # one trial of run
        (_parser.add_leaderboard, _cmd_leaderboard),
        (_parser.add_plot, _cmd_plot),
        (_parser.add_optimizers, _cmd_optimizers),
        (_parser.add_spaces, _cmd_spaces),
        (_parser.add_compare, _cmd_compare),
        (_parser.add_replay, _cmd_replay),
        (_parser.add_table, _cmd_table),
        (_parser.add_surrogate, _cmd_surrogate),
        (_parser.add_export, _cmd_export),
        (_parser.add_evaluate, _cmd_evaluate),
        (_parser.add_report, _cmd_report),
        (_parser.add_trials, _cmd_trials),
    ):
        sp = add(sub)
        _global_flags(sp, top=False)
        sp.set_defaults(func=func)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """The ``vprsearch`` command: the handler's exit code; 2 for any vprsearch error, 130
    for Ctrl-C outside a run, 141 (128 + SIGPIPE, as a shell tool killed by it) when
    the reader of stdout went away (``vprsearch leaderboard RUN --json | head``)."""
    try:
        args = build_parser().parse_args(argv)
        with console(args.log_level, args.quiet):
            text = _stage_text(args)
            if text is None:
                return int(args.func(args) or 0)
            with stage(text):  # a start and an end line around a long analysis
                return int(args.func(args) or 0)
    except VprsearchError as e:  # UsageError and every other vprsearch error: one line
        print(f"vprsearch: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vprsearch: interrupted; resume with --resume RUN_DIR", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _stdout_to_devnull()
        return 141


def _stage_text(args: argparse.Namespace) -> str | None:
    """What ``compare``, ``replay`` and ``table`` say when they start (None: another command).
    A replay also logs a line per finished optimizer and seed (the study's last line)."""
    if args.command == "compare":
        return (
            f"compare of {len(args.run_dirs)} runs: reading them, then the Bayesian models (emcee, {args.steps} steps)"
        )
    if args.command == "replay":
        what = f"{args.fidelity} against full fidelity" if args.fidelity else args.optimizers or "all optimizers"
        on = f"the surrogate {args.surrogate}" if getattr(args, "surrogate", None) else args.table
        return f"replay of {what} x {args.seeds} seeds on {on}"
    if args.command == "table":
        return f"table of {len(args.run_dirs)} runs -> {args.out}"
    return None


def _stdout_to_devnull() -> None:
    """After a broken pipe: stdout onto /dev/null, so that the interpreter's last flush of
    what is still buffered does not end in a second traceback (Python's ``signal`` docs)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no real file descriptor (a test's capture): nothing to flush
        pass
