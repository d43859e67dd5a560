"""What the built-in objective kinds run: the VPR trial, its test-split report, the benchmark functions.

The kinds themselves (names, fields, checks, defaults) are registered below the space,
in :mod:`vprsearch.registry.builtin`, which names these functions by loader strings
(``"vprsearch.objectives.builtin:build_model_objective"``): they are imported when a
trial is built, reported on, or (``function_names``) when a space names a function.
Nothing here imports torch, numpy or scipy at module level: the objectives, the
function table and the test-split report are imported when first used.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["build_function_objective", "build_model_objective", "function_names", "model_test_report"]


# ------------------------------------------------------------------ the VPR model
def build_model_objective(space: Any, seed: int, run_dir: str | Path | None = None) -> Any:
    """The ``model`` kind's trial callable: the VPR trial on the space."""
    from .vpr.trial import vpr_objective  # imports torch only for model spaces

    return vpr_objective(space, run_dir=run_dir)


def model_test_report(space: Any, trial_dir: Path) -> dict | None:
    """A model trial's packed model on the TEST split, once (None without a packed model)."""
    if not (Path(trial_dir) / "model.vprs").is_file():
        return None
    from .vpr.fit import test_metrics

    return {"test": test_metrics(space, trial_dir)}


# -------------------------------------------------------------- benchmark functions
def function_names() -> list[str]:
    """The ``function`` kind's names: the benchmark table's, sorted."""
    from .functions import FUNCTIONS  # numpy and scipy; no torch

    return sorted(FUNCTIONS)


def build_function_objective(space: Any, seed: int, run_dir: str | Path | None = None) -> Any:
    """The ``function`` kind's trial callable: the space's benchmark function."""
    from .functions import function_objective

    return function_objective(space, seed)
