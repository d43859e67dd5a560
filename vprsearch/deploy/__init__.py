"""Deploy a trained descriptor model: export it from a trial record, load it, evaluate it on a new route.

Four modules, each with one job; every public name is re-exported here, so
``from vprsearch.deploy import ...`` works as it always has:

- ``model.py``: ``load_model(path)`` -> :class:`DeployedModel` (``encode``, ``codes``),
  the checks of a model file's metadata, ``check_device``, and :class:`DeployError`;
- ``export.py``: ``export_record(record, out)`` writes a trial's ``model.vprs`` as a
  deployable file with extended metadata (``deploy_metadata``), its weights
  byte-identical; ``print_export`` is what ``vprsearch export`` prints;
- ``eval_sets.py``: ``load_eval_set``, a whole folder as one retrieval problem, with one
  small option mapping per data format;
- ``evaluation.py``: ``evaluate_model`` of a model file or a trial record (Recall@1/5/10/20,
  AUC-PR, P@R, timings and storage on a whole folder; definitions in
  ``vprsearch.evaluate``), ``format_summary`` and ``print_evaluation``.

This package never reads a run folder: a trial is handed in as a *trial record*, which
``vprsearch.run_records`` reads from the run's leaderboard. The run-folder forms
``export_trial(run_dir, trial, out)``, ``resolve_trial_model``, ``export_main``,
``evaluate_main`` and ``evaluate_model`` (which also takes a run folder) are defined
there and served from here on first use, so callers that pass a run folder keep working
while no deploy module depends on the leaderboard.

Every bad input is a :class:`DeployError` (a ValueError) with a one-line message naming
the path / value and what is allowed; a model file is untrusted input (truncated, foreign,
edited or crafted headers are refused by ``vprsearch.vpr.size``, and the evaluation
settings in its metadata are checked before they are used).
"""

from __future__ import annotations

from typing import Any

from .eval_sets import DATA_FORMATS, WHOLE, load_eval_set
from .evaluation import RECALL_NS, format_summary, print_evaluation
from .export import deploy_metadata, export_record, print_export
from .model import DeployedModel, DeployError, check_device, load_model

# served lazily from vprsearch.run_records, which imports this package (an eager import
# here would be circular whenever run_records is imported first)
_RUN_FOLDER_FORMS = ("export_trial", "resolve_trial_model", "export_main", "evaluate_model", "evaluate_main")

__all__ = [
    "DeployError",
    "DeployedModel",
    "load_model",
    "check_device",
    "export_record",
    "export_trial",
    "resolve_trial_model",
    "load_eval_set",
    "evaluate_model",
    "export_main",
    "evaluate_main",
    "format_summary",
    "print_export",
    "print_evaluation",
    "DATA_FORMATS",
    "RECALL_NS",
    "deploy_metadata",
    "WHOLE",
]


def __getattr__(name: str) -> Any:
    """The run-folder forms, from :mod:`vprsearch.run_records` (see the module doc)."""
    if name in _RUN_FOLDER_FORMS:
        from .. import run_records

        return getattr(run_records, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
