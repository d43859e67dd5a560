"""The objectives a space can name, and what the study asks of each kind.

A space's ``objective`` block names either a benchmark ``function``
(:mod:`vprsearch.objectives.functions`) or a ``model`` (the VPR trial,
:mod:`vprsearch.objectives.vpr`). The study imports this module only, never the
objectives themselves, so the dependencies point one way (study -> objectives) and
the heavy parts (torch) load only for the kind a run uses.

Two hooks per kind:

* :func:`default_objective` builds the callable that evaluates one trial;
* :func:`best_trial_hook` gives the optional end-of-run report on the best trial,
  ``report(space, trial_dir) -> dict | None``: metrics added to that trial (the VPR
  kind: its packed model on the test split, under ``"test"``). A custom objective
  provides its own by carrying a ``best_trial_report`` attribute.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["BestTrialReport", "best_trial_hook", "default_objective", "objective_kind"]

BestTrialReport = Callable[[Any, Path], "dict | None"]


def objective_kind(space: Any) -> str:
    """``"function"`` for a benchmark-function space, else ``"model"`` (a VPR model)."""
    return "function" if "function" in space.objective else "model"


def default_objective(space: Any, seed: int, run_dir: str | Path | None = None) -> Callable:
    """The objective a space names: a benchmark function, or the VPR trial."""
    if objective_kind(space) == "function":
        from .functions import function_objective

        return function_objective(space, seed)
    from .vpr import vpr_objective  # imports torch only for model spaces

    return vpr_objective(space, run_dir=run_dir)


def _vpr_test_report(space: Any, trial_dir: Path) -> dict | None:
    """A model trial's packed model on the TEST split, once (None without a packed model)."""
    if not (Path(trial_dir) / "model.vprs").is_file():
        return None
    from .vpr import test_metrics

    return {"test": test_metrics(space, trial_dir)}


def best_trial_hook(space: Any, objective: Callable | None = None) -> BestTrialReport | None:
    """The end-of-run report on the best trial, or None when there is none.

    ``objective``: a custom objective; its ``best_trial_report`` attribute, when it
    has one, wins. Otherwise the space's kind decides: model spaces report the test
    split, benchmark functions nothing.
    """
    own = getattr(objective, "best_trial_report", None)
    if callable(own):
        return own
    return _vpr_test_report if "model" in space.objective else None
