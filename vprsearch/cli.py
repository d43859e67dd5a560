"""vprsearch: hyperparameter search for visual place recognition models (argparse only)."""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import signal
import socket
import sqlite3
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import VprsearchError

EXECUTORS = ("serial", "process", "dask")
DEFAULT_BUDGET = {"model": 12, "function": 200}
DEFAULT_OPTIMIZER = "roa"
SCHEDULER_TIMEOUT = 10.0  # s for an address to answer as a Dask scheduler


class UsageError(VprsearchError):
    """Bad input: printed as one line, exit code 2, nothing written."""


def parse_assignments(items: Sequence[str], flag: str) -> dict[str, Any]:
    """``key=value`` pairs; values parsed as YAML scalars (``3``, ``1e-3``, ``true``, ``[1,2]``)."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UsageError(f"{flag} {item!r}: expected key=value")
        try:
            out[key] = yaml.safe_load(raw) if raw else ""
        except yaml.YAMLError:
            out[key] = raw
    return out


def _load_space(path: str, sets: dict[str, Any], data: str | None, data_format: str | None):
    """The space file with ``--set`` and ``--data`` applied, every setting checked."""
    from .objectives.checks import ConfigError, check_settings, check_space
    from .space import FORMATS, Space, SpaceError

    try:
        raw = Space.from_yaml(path).to_dict()  # validates the file itself first
        check_settings(raw["objective"], raw["fixed"], f"{path}: fixed")
        check_settings(raw["objective"], sets, "--set")
    except (SpaceError, ConfigError) as e:
        raise UsageError(str(e)) from None
    for key, value in sets.items():  # --set pins a setting (a searched one too)
        raw["params"].pop(key, None)
        raw["fixed"][key] = value
    if not raw["params"]:
        raise UsageError(f"--set pinned every parameter of {path}: nothing left to search")
    if data is not None or data_format is not None:
        if data is None or data_format is None:
            raise UsageError("--data and --data-format go together")
        if data_format not in FORMATS:
            raise UsageError(f"--data-format {data_format!r}: allowed {list(FORMATS)}")
        if not Path(data).is_dir():
            raise UsageError(f"--data {data}: no such folder")
        # the space's own reading options (split, tolerance, ...) stay when the layout is the same
        keep = (
            {k: v for k, v in raw["data"].items() if k not in ("path", "format", "dataset")}
            if raw["data"].get("format") == data_format
            else {}
        )
        raw["data"] = {"path": str(Path(data).resolve()), "format": data_format, **keep}
    try:
        space = Space.from_dict(raw, source=path)
        check_space(space)
    except (SpaceError, ConfigError) as e:
        raise UsageError(str(e)) from None
    return space


def _check_scheduler(address: str) -> None:
    """Fail fast (and before writing anything) when ``address`` is not a live Dask scheduler."""
    from .executors import ExecutorError, probe_scheduler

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


def _device_flags(args: argparse.Namespace, meta: dict, space: Any) -> dict[str, Any]:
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
    space: Any,
    executor: str,
    workers: int,
    scheduler: str | None,
    run_dir: Path,
    from_meta: bool,
) -> Any:
    """The run's device plan, checked on this machine before anything is written."""
    from .study.devices import plan_study_devices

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


def _check_run_folder(run_dir: Path, resume: bool) -> None:
    """A run folder we can use: a folder (or nothing yet) that we may write into."""
    flag = "--resume" if resume else "--run-dir"
    if run_dir.exists() and not run_dir.is_dir():
        raise UsageError(f"{flag} {run_dir}: is a file, not a folder; give a folder")
    if resume and not run_dir.is_dir():
        raise UsageError(f"--resume {run_dir}: no such folder")
    if run_dir.is_dir():
        if not os.access(run_dir, os.W_OK | os.X_OK):
            raise UsageError(
                f"run folder {run_dir} is read-only; make it writable "
                f"(chmod u+w {run_dir}) or copy it elsewhere and resume the copy"
            )
        return
    parent = next((p for p in run_dir.absolute().parents if p.exists()), None)
    if parent is not None and not (parent.is_dir() and os.access(parent, os.W_OK | os.X_OK)):
        raise UsageError(
            f"--run-dir {run_dir}: cannot create it, {parent} is not a writable folder; choose another --run-dir"
        )


def _refuse_with_resume(args: argparse.Namespace) -> None:
    """``--resume`` continues a run exactly as it started: flags that would change it are refused."""
    given = [
        flag
        for flag, on in (
            ("--seed", args.seed is not None),
            ("--optimizer", args.optimizer is not None),
            ("--opt", bool(args.opt)),
            ("--run-dir", args.run_dir is not None),
            ("--set", bool(args.set) and not args.space),
            ("--data", args.data is not None and not args.space),
            ("--data-format", args.data_format is not None and not args.space),
        )
        if on
    ]
    if given:
        raise UsageError(
            f"--resume {args.resume} continues the run as it was started; "
            f"{', '.join(given)} cannot change it (start a new run for that; "
            f"--budget N raises the budget)"
        )


@dataclass
class _RunPlan:
    """What ``vprsearch run`` starts or resumes, every setting checked."""

    space: Any
    run_dir: Path
    optimizer: str
    options: dict[str, Any]
    seed: int
    budget: int
    resume: bool
    meta: dict[str, Any]  # the journal's, {} for a new run


def _resumed_run(args: argparse.Namespace) -> _RunPlan:
    """``--resume RUN_DIR``: the run as it started (space, optimizer, seed), the budget
    raised by ``--budget``; a change is refused by the study's own check, worded here
    in terms of the flags."""
    from .study import StudyError, run_space
    from .study.run_folder import ResumeMismatch, check_resume

    _refuse_with_resume(args)
    run_dir = Path(args.resume)
    _check_run_folder(run_dir, resume=True)
    meta = _read_meta(run_dir)
    try:
        saved = run_space(run_dir, meta)
    except StudyError as e:
        raise UsageError(str(e)) from None
    given = (
        saved
        if not args.space
        else _load_space(args.space, parse_assignments(args.set, "--set"), args.data, args.data_format)
    )
    budget = meta["budget"] if args.budget is None else args.budget
    try:
        check_resume(run_dir, meta, given, meta["optimizer"], meta["seed"], budget, saved=saved)
    except ResumeMismatch as e:
        raise UsageError(_resume_refusal(e, args, run_dir)) from None
    if _apply_fidelity(saved, args).fingerprint() != saved.fingerprint():
        raise UsageError(
            f"--resume {run_dir} continues the run as it was started; "
            f"--fidelity cannot change it (start a new run for that)"
        )
    _check_saved_space(saved)
    return _RunPlan(saved, run_dir, meta["optimizer"], meta["optimizer_options"], meta["seed"], budget, True, meta)


def _resume_refusal(e: Any, args: argparse.Namespace, run_dir: Path) -> str:
    """The study's :class:`ResumeMismatch` in the flags' terms (``--space``, ``--budget``)."""
    if e.key == "space":
        diff = "; ".join(e.given.differences(e.saved)[:6])
        return f"cannot resume {run_dir}: {args.space} differs from the run's space ({diff})"
    if e.key == "budget":
        return (
            f"--budget {e.given}: the run in {run_dir} was started with budget {e.saved}; "
            f"a resume can raise it, not lower it"
        )
    return str(e)


def _new_run(args: argparse.Namespace) -> _RunPlan:
    """``--space FILE``: a new run, or the same command again over its run folder (carried on)."""
    from .study import default_run_dir
    from .study.run_folder import same_run

    if not args.space:
        raise UsageError("give --space FILE (or --resume RUN_DIR)")
    space = _apply_fidelity(
        _load_space(args.space, parse_assignments(args.set, "--set"), args.data, args.data_format), args
    )
    optimizer = args.optimizer or DEFAULT_OPTIMIZER
    seed = args.seed if args.seed is not None else 0
    options = parse_assignments(args.opt, "--opt")
    budget = args.budget or DEFAULT_BUDGET["function" if "function" in space.objective else "model"]
    run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(space, optimizer, seed)
    _check_run_folder(run_dir, resume=False)
    meta: dict[str, Any] = {}
    if (run_dir / "journal.sqlite").exists():
        meta = _read_meta(run_dir)
        if not same_run(meta, space, optimizer, options, seed, budget):
            raise UsageError(
                f"run folder {run_dir} exists and holds a different run; resume "
                f"it with --resume {run_dir} or choose another --run-dir"
            )
    elif run_dir.exists() and any(run_dir.iterdir()):
        raise UsageError(f"run folder {run_dir} exists and is not a vprsearch run")
    # the same command again over its journal: carry on
    return _RunPlan(space, run_dir, optimizer, options, seed, budget, bool(meta), meta)


def _workers_and_executor(args: argparse.Namespace, plan: _RunPlan, device_flags: dict[str, Any]) -> tuple[int, str]:
    # model trials take tens of seconds: by default one worker process per core
    # (1 torch thread each); benchmark functions are faster in the driver itself
    default_workers = 1 if "function" in plan.space.objective else max(1, os.cpu_count() or 1)
    if device_flags and not args.workers and "workers" not in plan.meta and not args.scheduler:
        # a CUDA run: by default one worker per GPU slot, not one per core
        from .study.devices import default_gpu_workers

        default_workers = default_gpu_workers(plan.space, device_flags, default_workers)
    workers = args.workers or plan.meta.get("workers", default_workers)
    # several workers without an executor named: local processes
    executor = args.executor or plan.meta.get("executor") or ("process" if workers > 1 else "serial")
    return workers, executor


def _open_study(
    args: argparse.Namespace, plan: _RunPlan, workers: int, executor: str, device_flags: dict[str, Any]
) -> Any:
    """The :class:`Study` over the run folder (a folder made here is removed if it fails)."""
    from .optimizers.base import OptimizerError
    from .study import Study, StudyError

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
            progress=not args.quiet and sys.stderr.isatty(),
            **device_flags,
        )
    except (OptimizerError, ValueError, StudyError, OSError, sqlite3.Error) as e:
        if created:
            _remove_if_empty(run_dir)
        if isinstance(e, (OSError, sqlite3.Error)):
            raise UsageError(
                f"run folder {run_dir}: {_os_message(e)}; check that it is writable and has free space"
            ) from None
        raise UsageError(str(e)) from None


def _cmd_run(args: argparse.Namespace) -> int:
    from .optimizers.base import OptimizerError, get_optimizer
    from .study import StudyError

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
    study = _open_study(args, plan, workers, executor, device_flags)
    run_dir = plan.run_dir
    if not args.quiet:
        print(
            f"vprsearch: {'resuming' if plan.resume else 'running'} {plan.space.name} with "
            f"{plan.optimizer}, budget {plan.budget}, seed {plan.seed}, {executor} x{workers}"
            f"{_plan_text(devices)} -> {run_dir}",
            file=sys.stderr,
        )
    if study.budget_extended_from is not None:
        print(
            f"vprsearch: budget raised from {study.budget_extended_from} to {plan.budget} new evaluations",
            file=sys.stderr,
        )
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
    except (OSError, sqlite3.Error) as e:
        raise UsageError(
            f"run folder {run_dir}: {_os_message(e)}; every finished trial is in "
            f"the journal: free space (or fix permissions), then resume with "
            f"--resume {run_dir}"
        ) from None
    return _report_run(study, best, run_dir)


def _report_run(study: Any, best: Any, run_dir: Path) -> int:
    """The end of ``vprsearch run``: counts, the best trial, the first failure; the exit code."""
    lb = run_dir / "leaderboard.json"
    counts = json.loads(lb.read_text())["counts"]
    print(
        f"{study.n_evaluations} trials ({counts['ok']} ok, {counts['failed']} failed, "
        f"{counts['timeout']} timed out, "
        f"{str(counts['pruned']) + ' pruned, ' if counts['pruned'] else ''}"
        f"{counts['repeats']} repeats) in {study.wall_seconds:.1f} s"
    )
    if best is not None:
        print(f"best {study.score_key} = {best.value:.6g} (trial {best.number}): {json.dumps(best.params)}")
    print(f"leaderboard: {lb}")
    failed = [t for t in study.history if t.status not in ("ok", "pruned") and t.repeat_of is None]
    if failed:
        first = failed[0]
        reason = ((first.reason or "").strip().splitlines() or ["no reason given"])[0]
        print(f"first failure: trial {first.number} {first.status}: {reason[:300]}")
    if study.stop_reason:
        print(f"vprsearch: stopped: {study.stop_reason}", file=sys.stderr)
        return 1
    return 0 if best is not None else 1


def _plan_text(plan: Any) -> str:
    """``, device cuda (GPUs 0,1), precision bf16`` for the start line ('' without a plan)."""
    if plan is None:
        return ""
    gpus = "" if plan.worker_gpus is None else f" (GPUs {','.join(dict.fromkeys(plan.worker_gpus))})"
    det = ", deterministic" if plan.deterministic else ""
    return f", device {plan.device}{gpus}, precision {plan.precision}{det}"


def _apply_fidelity(space: Any, args: argparse.Namespace) -> Any:
    """``--fidelity`` (with ``--min-epochs/--max-epochs/--eta``) over the space's fidelity
    block: ``none`` drops the block (the plain loop); a scheduler keeps the block's other
    keys, and without a block ``min_epochs`` is 1 and ``max_epochs`` the space's fixed
    ``epochs``. Checked as a space file's block is (one line naming the key)."""
    from .space import Space, SpaceError

    flags = {"min_epochs": args.min_epochs, "max_epochs": args.max_epochs, "eta": args.eta}
    given = [f"--{k.replace('_', '-')}" for k, v in flags.items() if v is not None]
    if args.fidelity is None or args.fidelity == "none":
        if given:
            raise UsageError(f"{', '.join(given)} needs --fidelity sha|asha|hyperband")
        if args.fidelity is None or space.fidelity is None:
            return space
    raw = space.to_dict()
    if args.fidelity == "none":
        raw.pop("fidelity")
    else:
        block = dict(raw.get("fidelity") or {})
        block["scheduler"] = args.fidelity
        if args.fidelity != "hyperband":
            block.pop("brackets", None)
        if args.fidelity != "sha":
            block.pop("n_configs", None)
        block.update({k: v for k, v in flags.items() if v is not None})
        if "max_epochs" not in block:
            epochs = space.fixed.get("epochs")
            if isinstance(epochs, bool) or not isinstance(epochs, int):
                raise UsageError(
                    f"--fidelity {args.fidelity}: give --max-epochs (the space has "
                    f"no fidelity block and no fixed epochs)"
                )
            block["max_epochs"] = epochs
        block.setdefault("min_epochs", 1)
        raw["fidelity"] = block
    try:
        return Space.from_dict(raw, source=space.source)
    except SpaceError as e:
        raise UsageError(str(e)) from None


def _check_saved_space(space: Any) -> None:
    """A resumed run's space, checked again (its data folder may be gone since)."""
    from .objectives.checks import ConfigError, check_space

    try:
        check_space(space)
    except ConfigError as e:
        raise UsageError(str(e)) from None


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


def _one_line(e: BaseException) -> str:
    """An error's message on one line (a multi-line one has its lines joined with "; ")."""
    text = str(e)
    if "\n" not in text:
        return text
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def _os_message(e: BaseException) -> str:
    """``OSError``/``sqlite3.Error`` as one short line."""
    if isinstance(e, OSError) and e.strerror:
        where = f" ({e.filename})" if e.filename else ""
        return f"{e.strerror}{where}"
    return " ".join(str(e).split()) or type(e).__name__


def _remove_if_empty(run_dir: Path) -> None:
    """Undo a run folder this command made, when nothing (but its lock) went into it."""
    from .study import LOCK_FILE

    try:
        left = [p for p in run_dir.iterdir() if p.name != LOCK_FILE]
        if not left:
            (run_dir / LOCK_FILE).unlink(missing_ok=True)
            run_dir.rmdir()
    except OSError:
        pass


def _read_meta(run_dir: Path) -> dict:
    """The journal's meta, read-only and validated (nothing is written to a foreign file)."""
    from .journal import JournalError, read_meta

    try:
        return read_meta(run_dir / "journal.sqlite")
    except JournalError as e:
        raise UsageError(str(e)) from None


def _load_leaderboard(run_dir: str) -> dict:
    """A run's leaderboard, its shape checked by the leaderboard's own reader (one-line errors)."""
    from .leaderboard import read_leaderboard

    path = Path(run_dir) / "leaderboard.json"
    if not path.is_file():
        raise UsageError(f"{path}: no leaderboard (is {run_dir} a vprsearch run folder?)")
    try:
        return read_leaderboard(path)
    except (ValueError, OSError) as e:  # LeaderboardError is a ValueError
        raise UsageError(str(e)) from None


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    from .leaderboard import format_table

    lb = _load_leaderboard(args.run_dir)
    print(json.dumps(lb, indent=1) if args.json else format_table(lb, top=args.top))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from .plots import plot_run

    for p in plot_run(_load_leaderboard(args.run_dir), Path(args.run_dir)):
        print(p)
    return 0


def _cmd_optimizers(args: argparse.Namespace) -> int:
    from .optimizers.base import available_optimizers

    for name, cls in available_optimizers().items():
        variant = name.partition(":")[2]
        print(f"{name:22s} {getattr(cls, 'variant_descriptions', {}).get(variant, cls.description)}")
        if args.verbose:
            for opt, default in cls.option_defaults.items():
                if opt != "algorithm":
                    print(f"{'':24s}{opt}={default!r}  {cls.option_docs.get(opt, '')}")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from .compare import compare_main

    return _value_errors(
        lambda: compare_main(
            args.run_dirs, args.out, args.target, args.rope, args.json, seed=args.seed, steps=args.steps
        )
    )


def _cmd_replay(args: argparse.Namespace) -> int:
    from .replay_cli import fidelity_replay_main, replay_main

    if args.fidelity is not None:
        if args.seeds < 1 or args.workers < 1 or (args.budget is not None and args.budget < 1):
            raise UsageError("--seeds, --workers and --budget must be >= 1")
        if args.pairs is not None or args.runs:
            raise UsageError("--pairs and --runs are not for replay --fidelity")
        names = None if args.optimizers is None else [n.strip() for n in args.optimizers.split(",") if n.strip()]
        return _value_errors(
            lambda: fidelity_replay_main(
                args.table,
                args.fidelity,
                names,
                args.seeds,
                args.budget,
                args.out,
                min_epochs=args.min_epochs,
                max_epochs=args.max_epochs,
                eta=args.eta,
                rope=args.rope,
                workers=args.workers,
                as_json=args.json,
            )
        )
    for flag, v in (("--min-epochs", args.min_epochs), ("--max-epochs", args.max_epochs), ("--eta", args.eta)):
        if v is not None:
            raise UsageError(f"{flag} needs --fidelity sha|asha|hyperband")
    if args.budget is None:
        raise UsageError("replay needs --budget N (evaluations per replay)")
    if args.seeds < 1 or args.budget < 1:
        raise UsageError("--seeds and --budget must be >= 1")
    names = [n.strip() for n in (args.optimizers or "all").split(",") if n.strip()]
    pairs = None if args.pairs is None else [p for p in args.pairs.split(",") if p.strip()]
    return _value_errors(
        lambda: replay_main(
            args.table,
            names,
            args.seeds,
            args.budget,
            args.out,
            rope=args.rope,
            pairs=pairs,
            runs=args.runs,
            as_json=args.json,
        )
    )


def _cmd_table(args: argparse.Namespace) -> int:
    from .replay_cli import table_main

    return _value_errors(table_main, args.run_dirs, args.out, "vprsearch " + shlex.join(sys.argv[1:]))


def _cmd_export(args: argparse.Namespace) -> int:
    # the run folder is read here (run_records), the deploy code gets the trial record
    from .run_records import export_main

    return _value_errors(export_main, args.run_dir, args.trial, args.out, args.device)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .run_records import evaluate_main

    json_out = args.json if isinstance(args.json, str) else None
    return _value_errors(
        evaluate_main,
        args.target,
        args.trial,
        args.data,
        args.data_format,
        args.queries,
        args.database,
        args.tolerance,
        args.json is not None,
        json_out,
        args.device,
    )


def _value_errors(fn: Any, *a: Any) -> int:
    try:
        return int(fn(*a) or 0)
    except ValueError as e:
        raise UsageError(str(e)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vprsearch", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run (or resume) a search over a space file")
    r.add_argument("--space", help="search space YAML file")
    r.add_argument("--optimizer", help="optimizer name (see `vprsearch optimizers`; default roa)")
    r.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE", help="optimizer option, repeatable")
    r.add_argument("--budget", type=int, help="new evaluations (default 12 for model spaces, 200 for function spaces)")
    r.add_argument("--seed", type=int, help="run seed, an integer >= 0 (default 0)")
    r.add_argument(
        "--workers", type=int, help="trials in parallel (default: one per core for model spaces, 1 for function spaces)"
    )
    r.add_argument(
        "--executor", choices=EXECUTORS, help="where trials run (default: serial, or process when --workers > 1)"
    )
    r.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT (default: a LocalCluster on 127.0.0.1)")
    r.add_argument("--threads", type=int, help="torch threads per worker (default cores/workers)")
    r.add_argument(
        "--device",
        help="where trials train: auto (CUDA when present), cpu, cuda, "
        "cuda:N or mps; a runtime setting, not part of the space (default: the "
        "space's, else auto)",
    )
    r.add_argument("--precision", help="32 (default), bf16 or 16-mixed (CUDA only)")
    r.add_argument(
        "--deterministic",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="deterministic CUDA kernels (slower; the CPU always is; a resume keeps "
        "the run's unless --no-deterministic)",
    )
    r.add_argument(
        "--trials-per-gpu", type=int, help="workers sharing one GPU on a CUDA run (default 1: one trial per GPU)"
    )
    r.add_argument("--trial-timeout", type=float, help="seconds before a trial is stopped")
    r.add_argument(
        "--max-failures", type=int, default=10, help="stop after this many trials in a row fail (default 10)"
    )
    r.add_argument("--data", help="a dataset folder (replaces the space's data)")
    r.add_argument("--data-format", help="its layout: sequence, vprbench, utm or places")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="fix a setting (or pin a searched parameter), repeatable",
    )
    r.add_argument("--run-dir", help="run folder (default runs/<space>-<optimizer>-s<seed>-<time>)")
    r.add_argument(
        "--resume", metavar="RUN_DIR", help="resume the run in this folder (with --budget N: raise its budget to N)"
    )
    r.add_argument(
        "--fidelity",
        choices=("sha", "asha", "hyperband", "none"),
        help="multi-fidelity scheduler with epochs as the fidelity (overrides the "
        "space's fidelity block; none: every trial trains its full epochs)",
    )
    r.add_argument(
        "--min-epochs", type=int, help="with --fidelity: the lowest rung (default: the space's fidelity block, else 1)"
    )
    r.add_argument(
        "--max-epochs",
        type=int,
        help="with --fidelity: max fidelity (default: the space's fidelity block, else its fixed epochs)",
    )
    r.add_argument("--eta", type=int, help="with --fidelity: reduction factor (default 3)")
    r.add_argument("--keep-models", default="5", help="packed models to keep: best, all, none or a count (default 5)")
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.set_defaults(func=_cmd_run)

    lb = sub.add_parser("leaderboard", help="show a run's leaderboard")
    lb.add_argument("run_dir")
    lb.add_argument("--top", type=int, default=10)
    lb.add_argument("--json", action="store_true", help="print the leaderboard JSON")
    lb.set_defaults(func=_cmd_leaderboard)

    pl = sub.add_parser("plot", help="(re)draw a run's plots into RUN_DIR/plots")
    pl.add_argument("run_dir")
    pl.set_defaults(func=_cmd_plot)

    o = sub.add_parser("optimizers", help="list installed optimizers")
    o.add_argument("-v", "--verbose", action="store_true", help="show options")
    o.set_defaults(func=_cmd_optimizers)

    c = sub.add_parser("compare", help="compare optimizers over runs of one space")
    c.add_argument("run_dirs", nargs="+")
    c.add_argument("--out", help="output folder for comparison.json/.md and PNGs")
    c.add_argument("--target", type=float, help="score to reach (default: best seen minus 1%% of the range)")
    c.add_argument("--rope", type=float, help="region of practical equivalence (default 0.5%% of the range)")
    c.add_argument("--json", action="store_true", help="print comparison.json")
    c.add_argument("--steps", type=int, default=3000, help="emcee steps per chain (default 3000)")
    c.add_argument("--seed", type=int, default=0, help="seed of the samplers (default 0)")
    c.set_defaults(func=_cmd_compare)

    rp = sub.add_parser("replay", help="replay optimizers against a full-grid run used as a table")
    rp.add_argument("--table", required=True, help="a full-grid run folder or a table JSON")
    rp.add_argument(
        "--optimizers",
        help="comma-separated NAME[@key=value...], or all (default all; with --fidelity: roa,random,sobol)",
    )
    rp.add_argument("--seeds", type=int, default=30)
    rp.add_argument(
        "--budget",
        type=int,
        help="evaluations per replay (required); with "
        "--fidelity: epochs per replay (default configurations x max epochs)",
    )
    rp.add_argument(
        "--fidelity",
        choices=("sha", "asha", "hyperband"),
        help="replay this scheduler against full fidelity on a table of per-epoch curves, in epoch units",
    )
    rp.add_argument("--min-epochs", type=int, help="with --fidelity: the lowest rung (default 1)")
    rp.add_argument("--max-epochs", type=int, help="with --fidelity: max fidelity (default the curves' length)")
    rp.add_argument("--eta", type=int, help="with --fidelity: reduction factor (default 3)")
    rp.add_argument("--workers", type=int, default=1, help="with --fidelity: simulated parallel workers (default 1)")
    rp.add_argument("--out", help="folder for the replay report (default runs/replay-<time>)")
    rp.add_argument(
        "--rope",
        type=float,
        help="ROPE on regret (default: the table's noise "
        "tolerance); with --fidelity: relative ROPE on epochs (default 0.1)",
    )
    rp.add_argument("--pairs", help="comma-separated A/B pairs for BEST (default: ROA/grid/random variants)")
    rp.add_argument("--runs", action="store_true", help="also write run folders under OUT/runs for compare")
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(func=_cmd_replay)

    t = sub.add_parser("table", help="write the replay table of finished grid runs (seeds grouped per config)")
    t.add_argument("run_dirs", nargs="+")
    t.add_argument("--out", required=True, help="table JSON, e.g. search_spaces/tables/NAME.json")
    t.set_defaults(func=_cmd_table)

    e = sub.add_parser("export", help="write a trial's deployable packed model")
    e.add_argument("run_dir")
    e.add_argument("--trial", default="best", help="best or a trial number")
    e.add_argument("--out", required=True)
    e.add_argument(
        "--device",
        help="also load the written file back and encode two images on "
        "this device (auto, cpu, cuda, cuda:N, mps) to check it runs there",
    )
    e.set_defaults(func=_cmd_export)

    ev = sub.add_parser("evaluate", help="evaluate a model file or run on a dataset folder")
    ev.add_argument("target", metavar="FILE_OR_RUN_DIR")
    ev.add_argument("--trial", default="best")
    ev.add_argument("--data", required=True)
    ev.add_argument("--data-format", required=True, help="synthetic, sequence, vprbench, utm or places")
    ev.add_argument("--queries", help="query condition/folder name")
    ev.add_argument("--database", help="database condition/folder name")
    ev.add_argument("--tolerance", type=int, help="frames of tolerance (sequence)")
    ev.add_argument(
        "--device",
        help="encode the images on this device: auto, cpu, cuda, "
        "cuda:N or mps (faiss searches on the host; default: the CPU)",
    )
    ev.add_argument(
        "--json",
        nargs="?",
        const=True,
        default=None,
        metavar="FILE",
        help="print the figures as JSON (or write them to FILE)",
    )
    ev.set_defaults(func=_cmd_evaluate)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except VprsearchError as e:  # UsageError and every other vprsearch error: one line
        print(f"vprsearch: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vprsearch: interrupted; resume with --resume RUN_DIR", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
