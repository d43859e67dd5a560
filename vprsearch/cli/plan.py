"""What ``vprsearch run`` starts or resumes: the space with the command line's ``--set``,
``--data`` and ``--fidelity`` applied, the run folder, and the checks of a resume against
the run as it was started (:class:`RunPlan`). Every refusal is a one-line
:class:`UsageError`, raised before anything is written."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..limits import path_problem
from .common import UsageError, _read_meta, parse_assignments

if TYPE_CHECKING:
    from ..space.core import Space

DEFAULT_BUDGET = {"model": 12, "function": 200}
DEFAULT_OPTIMIZER = "roa"


def _load_space(path: str, sets: dict[str, Any], data: str | None, data_format: str | None):
    """The space file with ``--set`` and ``--data`` applied, every setting checked."""
    from ..objectives.checks import ConfigError, check_settings, check_space
    from ..space.core import Space
    from ..space.file import FOLDER_FORMATS, SpaceError

    try:
        raw = Space.from_yaml(path).to_dict()  # validates the file itself first
        check_settings(raw["objective"], raw["fixed"], f"{path}: fixed")
        check_settings(raw["objective"], sets, "--set")
    except (SpaceError, ConfigError) as e:
        raise UsageError(str(e)) from None
    pinned = [key for key in sets if key in raw["params"]]
    for key, value in sets.items():  # --set pins a setting (a searched one too)
        raw["params"].pop(key, None)
        raw["fixed"][key] = value
    if not raw["params"]:
        _one_point(raw, pinned, path)
    if data is not None or data_format is not None:
        if data is None or data_format is None:
            raise UsageError("--data and --data-format go together")
        if "function" in raw["objective"]:
            raise UsageError(
                f"--data {data}: {path} is a benchmark-function space ({raw['objective']['function']}), "
                f"which reads no data; --data is for model spaces"
            )
        if data_format not in FOLDER_FORMATS:
            raise UsageError(f"--data-format {data_format!r}: allowed {list(FOLDER_FORMATS)}")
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


def _one_point(raw: dict, keys: list[str], path: str) -> None:
    """Every parameter pinned: the space of that one configuration, each pinned parameter a
    categorical with its one value (a space searches at least one parameter), so that the
    run is one trial with the same settings as a trial of the full space, and its
    leaderboard row and last line name the whole configuration."""
    for key in keys:
        value = raw["fixed"][key]
        if isinstance(value, (list, dict)) or value is None:
            raise UsageError(f"--set {key}={value}: a pinned parameter is a number, a string or true/false")
    for key in keys:
        raw["params"][key] = {"type": "categorical", "choices": [raw["fixed"].pop(key)]}


def one_configuration(space: Any) -> bool:
    """Whether the space holds exactly one configuration (every parameter has one value)."""
    return all(len(getattr(p, "choices", ())) == 1 for p in space.params)


def _check_run_folder(run_dir: Path, resume: bool) -> None:
    """A run folder we can use: a folder (or nothing yet) that we may write into."""
    flag = "--resume" if resume else "--run-dir"
    problem = path_problem(run_dir)
    if problem:
        raise UsageError(f"{flag} {str(run_dir)[:80]}...: {problem}; choose a shorter path")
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
class RunPlan:
    """What ``vprsearch run`` starts or resumes, every setting checked."""

    space: Space
    run_dir: Path
    optimizer: str
    options: dict[str, Any]
    seed: int
    budget: int
    resume: bool
    meta: dict[str, Any]  # the journal's, {} for a new run


def _resumed_run(args: argparse.Namespace) -> RunPlan:
    """``--resume RUN_DIR``: the run as it started (space, optimizer, seed), the budget
    raised by ``--budget``; a change is refused by the study's own check, worded here
    in terms of the flags."""
    from ..study.resume import ResumeMismatch, check_resume, run_space
    from ..study.trial import StudyError

    _refuse_with_resume(args)
    run_dir = Path(args.resume)
    _check_run_folder(run_dir, resume=True)
    meta = _read_meta(run_dir)
    _check_executor_workers(args, meta)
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
    return RunPlan(saved, run_dir, meta["optimizer"], meta["optimizer_options"], meta["seed"], budget, True, meta)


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


def _new_run(args: argparse.Namespace) -> RunPlan:
    """``--space FILE``: a new run, or the same command again over its run folder (carried on)."""
    from ..study.resume import default_run_dir, same_run

    if not args.space:
        raise UsageError("give --space FILE (or --resume RUN_DIR)")
    space = _apply_fidelity(
        _load_space(args.space, parse_assignments(args.set, "--set"), args.data, args.data_format), args
    )
    optimizer = args.optimizer or DEFAULT_OPTIMIZER
    seed = args.seed if args.seed is not None else 0
    options = parse_assignments(args.opt, "--opt")
    budget = args.budget or DEFAULT_BUDGET["function" if "function" in space.objective else "model"]
    if one_configuration(space):
        optimizer, budget = _one_trial(args, space)
    _check_executor_workers(args, {})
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
    return RunPlan(space, run_dir, optimizer, options, seed, budget, bool(meta), meta)


def _apply_fidelity(space: Any, args: argparse.Namespace) -> Any:
    """``--fidelity`` (with ``--min-epochs/--max-epochs/--eta``) over the space's fidelity
    block: ``none`` drops the block (the plain loop); a scheduler keeps the block's other
    keys, and without a block ``min_epochs`` is 1 and ``max_epochs`` the space's fixed
    ``epochs``. Checked as a space file's block is (one line naming the key)."""
    from ..space.core import Space
    from ..space.file import SpaceError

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
    from ..objectives.checks import ConfigError, check_space

    try:
        check_space(space)
    except ConfigError as e:
        raise UsageError(str(e)) from None


def _one_trial(args: argparse.Namespace, space: Any) -> tuple[str, int]:
    """A space of one configuration (every parameter pinned) runs as one trial of ``grid``;
    another optimizer or a larger budget would only ask that configuration again."""
    given = [
        flag
        for flag, on in (
            (f"--optimizer {args.optimizer}", args.optimizer not in (None, "grid")),
            (f"--budget {args.budget}", args.budget not in (None, 1)),
            ("--opt", bool(args.opt)),
        )
        if on
    ]
    if given:
        raise UsageError(
            f"{space.source}: every parameter is pinned, so the run is one trial of that configuration; "
            f"{', '.join(given)} cannot search it (drop {'them' if len(given) > 1 else 'it'}, or pin fewer parameters)"
        )
    if not getattr(args, "quiet", False):
        print("vprsearch: every parameter is pinned: one trial (optimizer grid, budget 1)", file=sys.stderr)
    return "grid", 1


def _check_executor_workers(args: argparse.Namespace, meta: dict) -> None:
    """``--executor serial`` runs one trial at a time: with ``--workers N > 1`` it is refused;
    on a resume of a run with several workers it continues with one, and says so."""
    if args.executor != "serial":
        return
    if args.workers is not None and args.workers > 1:
        raise UsageError(
            f"--executor serial runs one trial at a time; --workers {args.workers} needs --executor process or dask"
        )
    started = meta.get("workers", 1)
    if args.workers is None and isinstance(started, int) and started > 1:
        args.workers = 1
        if not getattr(args, "quiet", False):
            print(
                f"vprsearch: --executor serial: the run continues with 1 worker (it was started with {started})",
                file=sys.stderr,
            )
