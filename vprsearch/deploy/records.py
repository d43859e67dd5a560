"""A run folder's trial records, read from its ``leaderboard.json``, for the deploy code.

The deploy package (``vprsearch.deploy``) takes a *trial record* and never reads a run
folder: the leaderboard belongs to the search side, the model file to the VPR side, and
this module is where the two meet. ``read_trial_record(run_dir, trial)`` returns the
trial's leaderboard entry (``number``, ``params``, ``seed``, ``value``,
``tiebreak_value``, ``metrics``, ``status``, ``reason``, ...) with four keys added:

- ``model_file``: the path of its ``trials/<n>/model.vprs`` (checked to exist);
- ``run_dir``: the run folder, as given;
- ``run``: the leaderboard's ``run`` block (name, space, optimizer, score, ...), ``{}``
  when the leaderboard has none;
- ``is_best``: whether it is the leaderboard's best trial.

The run-folder forms of the deploy functions (``export_trial(run_dir, ...)``,
``evaluate_run_or_model(run_dir, ...)``, ``export_main``, ``evaluate_main``) live here too:
``vprsearch export`` / ``vprsearch evaluate`` call them, and ``vprsearch.deploy``
re-exports them so library code that passes a run folder works as it always has.
Every bad run folder is a :class:`~vprsearch.deploy.DeployError` naming it.

``load_run(run_dir)`` reads a run folder for analysis: a :class:`RunRecords` with the
leaderboard, its ``run`` block and best trial, ``rows()`` (one flat row per trial,
params and metrics as columns, in the leaderboard's units: :mod:`vprsearch.leaderboard.trials`),
``to_dataframe()`` (pandas, optional) and ``write(fmt, out)`` (csv, json, parquet). It
loads no model code; a bad folder is a :class:`~vprsearch.leaderboard.build.LeaderboardError`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..leaderboard.file import read_leaderboard
from ..leaderboard.trials import columns, to_dataframe, trial_rows, write_trials
from ..leaderboard.values import LeaderboardError

if TYPE_CHECKING:
    from .model import DeployedModel

# The deploy code (torch, opencv) is imported by the functions that use it, so that
# load_run reads a run's table without loading a model library.


def _read_leaderboard(run_dir: Path) -> dict:
    """The leaderboard of ``run_dir``, checked as far as a trial record needs it."""
    from .model import DeployError

    if not run_dir.is_dir():
        raise DeployError(f"run folder not found: {run_dir}")
    f = run_dir / "leaderboard.json"
    if not f.is_file():
        raise DeployError(f"{run_dir} has no leaderboard.json (not a vprsearch run folder?)")
    try:
        lb = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        raise DeployError(f"{f}: cannot read the leaderboard ({e})") from None
    if not isinstance(lb, dict) or not isinstance(lb.get("trials", []), list):
        raise DeployError(f"{f}: not a vprsearch leaderboard (expected an object with 'trials')")
    # what _find_trial reads: trial objects with an integer "number" (and "best" alike)
    entries = [("best", lb["best"])] if lb.get("best") is not None else []
    entries += [(f"trials[{i}]", t) for i, t in enumerate(lb.get("trials", []))]
    for where, t in entries:
        if not isinstance(t, dict) or isinstance(t.get("number"), bool) or not isinstance(t.get("number"), int):
            raise DeployError(
                f"{f}: {where} is not a trial object with an integer 'number' (not a vprsearch leaderboard?)"
            )
    if lb.get("run") is not None and not isinstance(lb["run"], dict):
        raise DeployError(f"{f}: 'run' is not an object (not a vprsearch leaderboard?)")
    return lb


def _find_trial(lb: dict, trial: str | int, run_dir: Path) -> dict:
    """The leaderboard entry of ``trial`` ("best" or a trial number)."""
    from .model import DeployError

    if trial is None or str(trial).strip().lower() == "best":
        best = lb.get("best")
        if not best:
            raise DeployError(f"run {run_dir} has no successful trial yet (leaderboard 'best' is null)")
        number = int(best["number"])
    else:
        try:
            number = int(str(trial).strip())
        except ValueError:
            raise DeployError(f"trial must be 'best' or a trial number, got {trial!r}") from None
    for t in lb.get("trials", []):
        if int(t.get("number", -1)) == number:
            return t
    if lb.get("best") and int(lb["best"].get("number", -1)) == number:
        return lb["best"]
    known = sorted(int(t["number"]) for t in lb.get("trials", []) if "number" in t)
    span = f"{known[0]}..{known[-1]}" if known else "none"
    raise DeployError(f"trial {number} is not in run {run_dir} (trials: {span})")


def resolve_trial_model(run_dir: str | os.PathLike, trial: str | int = "best") -> tuple[Path, dict, dict]:
    """(path of ``trials/<n>/model.vprs``, the trial's leaderboard entry, the leaderboard)."""
    from .model import DeployError

    run_dir = Path(run_dir)
    lb = _read_leaderboard(run_dir)
    entry = _find_trial(lb, trial, run_dir)
    n = int(entry["number"])
    f = run_dir / "trials" / str(n) / "model.vprs"
    if not f.is_file():
        status = entry.get("status")
        why = f" (status {status}: {entry.get('reason')})" if status not in (None, "ok") else ""
        raise DeployError(
            f"run {run_dir} kept no model for trial {n}{why}: {f} is missing; "
            f"models are kept only for runs started with --keep-models"
        )
    return f, entry, lb


def read_trial_record(run_dir: str | os.PathLike, trial: str | int = "best") -> dict[str, Any]:
    """The trial record of ``trial`` ("best" or a number) of a run folder (see the module doc)."""
    f, entry, lb = resolve_trial_model(run_dir, trial)
    best = lb.get("best")
    return {
        **entry,
        "model_file": str(f),
        "run_dir": str(Path(run_dir)),
        "run": lb.get("run") or {},
        "is_best": isinstance(best, dict) and bool(best) and int(best.get("number", -1)) == int(entry["number"]),
    }


def export_trial(
    run_dir: str | os.PathLike,
    trial: str | int = "best",
    out: str | os.PathLike = "model.vprs",
    device: str | None = None,
) -> dict:
    """:func:`~vprsearch.deploy.export_record` of ``trial`` of a run folder (same result)."""
    from .export import export_record
    from .model import check_device

    check_device(device)  # before the run folder is read: a bad --device is told first
    return export_record(read_trial_record(run_dir, trial), out, device=device)


def export_main(run_dir: str, trial: str, out: str, device: str | None = None) -> int:
    """``vprsearch export RUN_DIR [--trial best|N] --out FILE [--device D]``: print what was
    written, return 0."""
    from .export import print_export

    print_export(export_trial(run_dir, trial, out, device=device))
    return 0


def evaluate_run_or_model(
    model_or_path: DeployedModel | str | os.PathLike,
    data_path: str | os.PathLike | None,
    data_format: str,
    queries: str | Sequence[str] | None = None,
    database: str | None = None,
    tolerance: float | None = None,
    *,
    trial: str | int = "best",
    code: str | None = None,
    seed: int = 0,
    data_options: dict | None = None,
    device: str | None = None,
) -> dict:
    """:func:`vprsearch.deploy.evaluation.evaluate_model`, where ``model_or_path`` may also
    be a run folder: its ``trial`` (default the best) is evaluated."""
    from .evaluation import evaluate_model as _evaluate
    from .model import DeployedModel, check_device

    check_device(device)  # before the run folder is read, as for export
    target: DeployedModel | str | os.PathLike | dict = model_or_path
    if not isinstance(model_or_path, DeployedModel) and Path(model_or_path).is_dir():
        target = read_trial_record(model_or_path, trial)
    return _evaluate(
        target,
        data_path,
        data_format,
        queries,
        database,
        tolerance,
        code=code,
        seed=seed,
        data_options=data_options,
        device=device,
    )


def evaluate_main(
    target: str,
    trial: str,
    data: str,
    data_format: str,
    queries: str | None,
    database: str | None,
    tolerance: int | None,
    as_json: bool,
    json_out: str | None,
    device: str | None = None,
) -> int:
    """``vprsearch evaluate MODEL|RUN_DIR --data PATH --data-format F ...``: print, return 0.

    ``as_json`` without ``json_out``: print the JSON only; with ``json_out``: write it
    there and print the summary.
    """
    from .evaluation import print_evaluation

    res = evaluate_run_or_model(
        target, data, data_format, queries, database, tolerance, trial=trial or "best", device=device
    )
    print_evaluation(res, as_json, json_out)
    return 0


# ------------------------------------------------------------------ for analysis
@dataclass
class RunRecords:
    """A run folder's trials as a table (see :func:`load_run`)."""

    dir: Path
    leaderboard: dict

    @property
    def run(self) -> dict:
        """The leaderboard's ``run`` block: name, space, score, direction, optimizer, seed, ..."""
        return self.leaderboard["run"]

    @property
    def best(self) -> dict | None:
        """The best trial's leaderboard entry (None before any trial succeeded)."""
        return self.leaderboard.get("best")

    @property
    def trials(self) -> list[dict]:
        """The leaderboard's trial entries, in leaderboard order."""
        return self.leaderboard["trials"]

    def rows(self) -> list[dict[str, Any]]:
        """One flat row per trial, in trial-number order (:func:`vprsearch.leaderboard.trials.trial_rows`)."""
        return trial_rows(self.leaderboard)

    def columns(self) -> list[str]:
        """The rows' columns: the trial's fields, ``params.<name>``, ``metrics.<name>``."""
        return columns(self.rows())

    def to_dataframe(self) -> Any:
        """The rows as a ``pandas.DataFrame`` (pandas is imported here, and only here)."""
        return to_dataframe(self.rows())

    def write(self, fmt: str, out: str | os.PathLike | None = None) -> str | None:
        """The rows as csv, json or parquet, to ``out`` or (csv, json) returned as text."""
        return write_trials(self.rows(), fmt, out)


def load_run(run_dir: str | os.PathLike) -> RunRecords:
    """Read the run folder ``run_dir`` (its ``leaderboard.json``, shape-checked) for analysis."""
    path = Path(run_dir)
    if not path.is_dir():
        raise LeaderboardError(f"run folder not found: {path}")
    try:
        lb = read_leaderboard(path / "leaderboard.json")
    except FileNotFoundError:
        raise LeaderboardError(f"{path} has no leaderboard.json (not a vprsearch run folder?)") from None
    return RunRecords(path, lb)
