"""Deploy a trained descriptor model: export it from a run, load it, evaluate it on a new route.

Four modules, each with one job; every public name is re-exported here, so
``from vprsearch.deploy import ...`` works as it always has:

- ``model.py``: ``load_model(path)`` -> :class:`DeployedModel` (``encode``, ``codes``),
  the checks of a model file's metadata, and :class:`DeployError`;
- ``export.py``: ``export_trial(run_dir, trial, out)`` writes a trial's ``model.vprs``
  as a deployable file with extended metadata (``deploy_metadata``), its weights
  byte-identical; ``resolve_trial_model`` finds a trial's file in a run folder;
  ``export_main`` is ``vprsearch export``;
- ``eval_sets.py``: ``load_eval_set``, a whole folder as one retrieval problem, with one
  small option mapping per data format;
- ``evaluation.py``: ``evaluate_model`` (Recall@1/5/10/20, AUC-PR, P@R, timings and
  storage on a whole folder; definitions in ``vprsearch.evaluate``), ``format_summary``
  and ``evaluate_main`` (``vprsearch evaluate``).

Every bad input is a :class:`DeployError` (a ValueError) with a one-line message naming
the path / value and what is allowed; a model file is untrusted input (truncated, foreign,
edited or crafted headers are refused by ``vprsearch.vpr.size``, and the evaluation
settings in its metadata are checked before they are used).
"""

from __future__ import annotations

from .eval_sets import DATA_FORMATS, WHOLE, load_eval_set
from .evaluation import RECALL_NS, evaluate_main, evaluate_model, format_summary
from .export import deploy_metadata, export_main, export_trial, resolve_trial_model
from .model import DeployedModel, DeployError, load_model

__all__ = [
    "DeployError",
    "DeployedModel",
    "load_model",
    "export_trial",
    "resolve_trial_model",
    "load_eval_set",
    "evaluate_model",
    "export_main",
    "evaluate_main",
    "format_summary",
    "DATA_FORMATS",
    "RECALL_NS",
    "deploy_metadata",
    "WHOLE",
]
