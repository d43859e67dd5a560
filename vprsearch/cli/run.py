"""``vprsearch run`` once its plan is made: the flags that need no space, the device plan,
the workers and executor, the :class:`Study` over the run folder, the run itself (SIGTERM
and Ctrl-C stop it cleanly) and the report printed at its end."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sqlite3
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..journal.files import is_damage, sqlite_problem
from ..logs import LOGGER, console_level
from .common import UsageError, _os_message, _remove_if_empty
from .plan import RunPlan

if TYPE_CHECKING:
    from ..space.core import Space
    from ..study.core import Study
    from ..study.devices import DevicePlan
    from ..study.trial import Trial

_log = logging.getLogger(f"{LOGGER}.cli")


def _check_flags(args: argparse.Namespace) -> None:
    """Numbers that cannot be right, whatever the space: refused before anything else."""
    for flag, v in (
        ("--budget", args.budget),
        ("--workers", args.workers),
        ("--max-failures", args.max_failures),
        ("--threads", args.threads),
    ):
        if v is not None and v < 1:
            raise UsageError(f"{flag} must be >= 1, got {v}")
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed must be an integer >= 0, got {args.seed}")
    t = args.trial_timeout
    if t is not None and not (math.isfinite(t) and t > 0):
        raise UsageError(f"--trial-timeout must be a finite number of seconds > 0, got {t}")
    if args.scheduler and args.executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
    if args.trials_per_gpu is not None and args.trials_per_gpu < 1:
        raise UsageError(f"--trials-per-gpu must be >= 1, got {args.trials_per_gpu}")


def _device_flags(args: argparse.Namespace, meta: dict, space: Space) -> dict[str, Any]:
    """``--device/--precision/--deterministic/--trials-per-gpu``; on a resume, what the run
    was started with where a flag is not given. Runtime settings: not part of the space."""
    given = {
        "device": args.device,
        "precision": args.precision,
        "deterministic": args.deterministic,
        "trials_per_gpu": args.trials_per_gpu,
    }
    if "function" in space.objective:
        named = [f"--{k.replace('_', '-')}" for k, v in given.items() if v is not None]
        if named:
            raise UsageError(
                f"{', '.join(named)}: a benchmark-function space trains no model; these are for model spaces"
            )
        return {}
    saved = meta.get("runtime") or {}
    out = {k: v if v is not None else saved.get(k) for k, v in given.items()}
    out["trials_per_gpu"] = out["trials_per_gpu"] or 1
    return out


def _check_devices(
    flags: dict[str, Any],
    space: Space,
    executor: str,
    workers: int,
    scheduler: str | None,
    run_dir: Path,
    from_meta: bool,
) -> DevicePlan | None:
    """The run's device plan, checked on this machine before anything is written."""
    from ..study.devices import plan_study_devices

    try:
        return plan_study_devices(space, executor=executor, workers=workers, scheduler=scheduler, **flags)
    except ValueError as e:  # DeviceError, GpuPlanError: one line
        hint = (
            (
                f" (the run in {run_dir} was started with these settings; give --device/"
                f"--precision to run it on this machine)"
            )
            if from_meta
            else ""
        )
        raise UsageError(f"{e}{hint}") from None


def _workers_and_executor(args: argparse.Namespace, plan: RunPlan, device_flags: dict[str, Any]) -> tuple[int, str]:
    # model trials take tens of seconds: by default one worker process per core
    # (1 torch thread each); benchmark functions are faster in the driver itself
    default_workers = 1 if "function" in plan.space.objective else max(1, os.cpu_count() or 1)
    if device_flags and not args.workers and "workers" not in plan.meta and not args.scheduler:
        # a CUDA run: by default one worker per GPU slot, not one per core
        from ..study.devices import default_gpu_workers

        default_workers = default_gpu_workers(plan.space, device_flags, default_workers)
    workers = args.workers or plan.meta.get("workers", default_workers)
    # several workers without an executor named: local processes
    executor = args.executor or plan.meta.get("executor") or ("process" if workers > 1 else "serial")
    return workers, executor


def _open_study(
    args: argparse.Namespace, plan: RunPlan, workers: int, executor: str, device_flags: dict[str, Any]
) -> Study:
    """The :class:`Study` over the run folder (a folder made here is removed if it fails)."""
    from ..optimizers.base import OptimizerError
    from ..study.core import Study
    from ..study.trial import StudyError

    run_dir = plan.run_dir
    created = not run_dir.exists()
    try:
        return Study(
            plan.space,
            plan.optimizer,
            budget=plan.budget,
            seed=plan.seed,
            optimizer_options=plan.options,
            workers=workers,
            executor=executor,
            scheduler=args.scheduler,
            threads_per_worker=args.threads,
            trial_timeout=args.trial_timeout,
            max_failures=args.max_failures,
            run_dir=run_dir,
            resume=plan.resume,
            keep_models=args.keep_models,
            progress=_progress_mode(),
            finish_hooks=list(getattr(args, "track", None) or []),  # --track mlflow: the "mlflow" hook
            **device_flags,
        )
    except (OptimizerError, ValueError, StudyError, OSError, sqlite3.Error) as e:
        if created:
            _remove_if_empty(run_dir)
        if isinstance(e, sqlite3.Error) and is_damage(e):  # damage, never told as a full disk
            raise UsageError(sqlite_problem(run_dir / "journal.sqlite", e)) from None
        if isinstance(e, (OSError, sqlite3.Error)):
            raise UsageError(
                f"run folder {run_dir}: {_os_message(e)}; check that it is writable and has free space"
            ) from None
        raise UsageError(str(e)) from None


def _progress_mode() -> bool | str:
    """What the study shows on stderr: the tqdm bar on a terminal, a line per trial in a
    log (a file, a pipe, CI), nothing when the console is above INFO (``--quiet``)."""
    if console_level() > logging.INFO:
        return False
    return "bar" if sys.stderr.isatty() else "lines"


def _announce(args: argparse.Namespace, plan: RunPlan, study: Study, where: str) -> None:
    """The start line (INFO: not with ``--quiet``) and, on a resume that raised it, the
    new budget (WARNING: shown with ``--quiet`` too); both in run.log."""
    _log.info(
        "%s %s with %s, budget %s, seed %s, %s -> %s",
        "resuming" if plan.resume else "running",
        plan.space.name,
        plan.optimizer,
        plan.budget,
        plan.seed,
        where,
        plan.run_dir,
    )
    if study.budget_extended_from is not None:
        _log.warning("budget raised from %s to %s new evaluations", study.budget_extended_from, plan.budget)


def _run_study(study: Study, run_dir: Path) -> int:
    """Run the study to its end; a stop (Ctrl-C, SIGTERM, a full disk) is told with how to
    resume. The exit code: 130 / 143 for an interrupt / SIGTERM, else :func:`_report_run`'s."""
    from ..study.trial import StudyError

    try:
        with _sigterm_as_interrupt():
            best = study.run()
    except KeyboardInterrupt as e:
        name = "SIGTERM" if isinstance(e, _Terminated) else "interrupted"
        print(
            f"vprsearch: {name}: stopped cleanly; leaderboard: {run_dir / 'leaderboard.json'}; "
            f"resume with --resume {run_dir}",
            file=sys.stderr,
        )
        return 143 if isinstance(e, _Terminated) else 130
    except StudyError as e:
        raise UsageError(str(e)) from None
    except sqlite3.Error as e:
        if not is_damage(e):
            raise UsageError(_full_disk_line(e, run_dir)) from None
        raise UsageError(f"{sqlite_problem(run_dir / 'journal.sqlite', e)} (the run stopped)") from None
    except OSError as e:
        raise UsageError(_full_disk_line(e, run_dir)) from None
    return _report_run(study, best, run_dir)


def _full_disk_line(e: BaseException, run_dir: Path) -> str:
    """A write that failed at run time (a full disk, a permission): what to do, and that nothing is lost."""
    return (
        f"run folder {run_dir}: {_os_message(e)}; every finished trial is in "
        f"the journal: free space (or fix permissions), then resume with "
        f"--resume {run_dir}"
    )


def _report_run(study: Study, best: Trial | None, run_dir: Path) -> int:
    """The end of ``vprsearch run``: counts, the best trial, the first failure; the exit code."""
    lb = run_dir / "leaderboard.json"
    counts = json.loads(lb.read_text())["counts"]
    _say(_counts_line(counts, study.wall_seconds))
    if best is not None:
        _say(f"best {study.score_key} = {best.value:.6g} (trial {best.number}): {json.dumps(best.params)}")
    _say(f"leaderboard: {lb}")
    failed = [t for t in study.history if t.status not in ("ok", "pruned") and t.repeat_of is None]
    if failed:
        first = failed[0]
        reason = ((first.reason or "").strip().splitlines() or ["no reason given"])[0]
        _say(f"first failure: trial {first.number} {first.status}: {reason[:300]}")
    if study.stop_reason:
        print(f"vprsearch: stopped: {study.stop_reason}", file=sys.stderr)
        return 1
    return 0 if best is not None else 1


def _counts_line(counts: dict, seconds: float) -> str:
    """``304 trials (296 ok, 4 failed, 0 timed out, 4 repeats; 300 evaluations) in 12.3 s``.

    Trials are counted as the leaderboard and the plots count them: every trial number,
    a repeat included (a configuration asked again, answered from the journal, costing
    no evaluation); the evaluations are the trials less the repeats, what the budget counts.
    """
    pruned = f"{counts['pruned']} pruned, " if counts.get("pruned") else ""
    running = f", {counts['running']} still running" if counts.get("running") else ""
    return (
        f"{counts['trials']} trials ({counts['ok']} ok, {counts['failed']} failed, {counts['timeout']} timed out, "
        f"{pruned}{counts['repeats']} repeats; {counts['trials'] - counts['repeats']} evaluations{running}) "
        f"in {seconds:.1f} s"
    )


def _say(line: str) -> None:
    """A line of the summary: on stdout, and in run.log (not twice on the console)."""
    print(line)
    _log.info("%s", line, extra={"console": False})


def _plan_text(plan: DevicePlan | None) -> str:
    """``, device cuda (GPUs 0,1), precision bf16`` for the start line ('' without a plan)."""
    if plan is None:
        return ""
    gpus = "" if plan.worker_gpus is None else f" (GPUs {','.join(dict.fromkeys(plan.worker_gpus))})"
    det = ", deterministic" if plan.deterministic else ""
    return f", device {plan.device}{gpus}, precision {plan.precision}{det}"


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where SIGINT raises KeyboardInterrupt: the same clean stop."""


class _sigterm_as_interrupt:  # noqa: N801 - used as a `with` statement
    """While active, SIGTERM (kill, systemd, Slurm, Kubernetes) stops the run like Ctrl-C."""

    def __enter__(self) -> None:
        def handler(signum: int, frame: Any) -> None:
            raise _Terminated()

        self._old = signal.signal(signal.SIGTERM, handler)

    def __exit__(self, *exc: Any) -> None:
        signal.signal(signal.SIGTERM, self._old)
