"""The objectives a space can name, and what the study asks of each kind.

A space's ``objective`` block names an *objective kind* by one of its keys:
``function`` (a benchmark function, :mod:`vprsearch.objectives.functions`), ``model``
(the VPR trial, :mod:`vprsearch.objectives.vpr.trial`), or any kind a package registers
(:mod:`vprsearch.registry.objectives`); a block naming none is a custom objective,
run with the callable given to ``Study(space, objective=fn)``. The built-in kinds and
models are registered below the space (:mod:`vprsearch.registry.builtin`), without torch;
what they run is :mod:`vprsearch.objectives.builtin`'s.
The study imports this module only, never the objectives themselves, so the
dependencies point one way (study -> objectives) and the heavy parts (torch) load
only for the kind a run uses.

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

from ..registry.models import register_model, resolve
from ..registry.objectives import ObjectiveSpecError, kind_of, register_objective_kind

__all__ = [
    "BestTrialReport",
    "best_trial_hook",
    "default_objective",
    "objective_kind",
    "register_model",
    "register_objective_kind",
]

BestTrialReport = Callable[[Any, Path], "dict | None"]


def objective_kind(space: Any) -> str:
    """The key of the kind a space names (``"function"``, ``"model"``, ...), or ``"custom"``."""
    kind = kind_of(space.objective)
    return "custom" if kind is None else kind.key


def default_objective(space: Any, seed: int, run_dir: str | Path | None = None) -> Callable:
    """The objective a space names: a benchmark function, the VPR trial, or a registered kind.

    A custom objective (a space naming no kind) has none: give ``Study`` the callable.
    """
    kind = kind_of(space.objective)
    if kind is None:
        raise ObjectiveSpecError(
            "objective",
            f"space {space.name!r} names no objective kind "
            f"(model, function, ...): run it with its callable, "
            f"Study(space, objective=fn)",
        )
    return resolve(kind.build)(space, seed, run_dir)


def best_trial_hook(space: Any, objective: Callable | None = None) -> BestTrialReport | None:
    """The end-of-run report on the best trial, or None when there is none.

    ``objective``: a custom objective; its ``best_trial_report`` attribute, when it
    has one, wins. Otherwise the space's kind decides: model spaces report the test
    split, benchmark functions nothing.
    """
    own = getattr(objective, "best_trial_report", None)
    if callable(own):
        return own
    kind = kind_of(space.objective)
    if kind is None or kind.best_trial_report is None:
        return None
    return resolve(kind.best_trial_report)
