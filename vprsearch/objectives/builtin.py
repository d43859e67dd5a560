"""The built-in objective kinds and models, registered when vprsearch.objectives loads.

Two kinds: ``model`` (the VPR trial, :mod:`vprsearch.objectives.vpr.trial`, with the models
``forestsnet`` and ``capsnet`` that ``vpr/build.py`` builds) and ``function`` (the
benchmark functions of :mod:`vprsearch.objectives.functions`). Nothing here imports
torch, numpy or scipy: the objectives, the function table and the test-split report
are imported when first used.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..vpr.registry import model_names
from .builtin_names import BCR_FLOORS, FUNCTION_VARIANTS, SCORES
from .registry import ObjectiveKind, ObjectiveSpecError, register_objective_kind

__all__ = []


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# ------------------------------------------------------------------ the VPR model
def _check_model(obj: dict) -> None:
    """Defaults and checks of a model objective (score, tiebreak, bcr_eps, bcr_floor)."""
    obj.setdefault("score", "bcr")
    obj.setdefault("direction", "minimize" if obj["score"] in ("size_mib", "eta_m") else "maximize")
    obj.setdefault("tiebreak", "recall@1")
    for k in ("score", "tiebreak"):
        if obj[k] not in SCORES or obj[k] == "value":
            raise ObjectiveSpecError(
                f"objective.{k}", f"unknown score {obj[k]!r}; allowed: {[s for s in SCORES if s != 'value']}"
            )
    eps = obj.setdefault("bcr_eps", 1e-3)
    if not _is_number(eps) or eps <= 0:
        raise ObjectiveSpecError("objective.bcr_eps", f"must be a number > 0, got {eps!r}")
    # No default is written into the dict (absent = "noise"): a default here would
    # change the fingerprint of every saved space (run folders, replay tables).
    if "bcr_floor" in obj and obj["bcr_floor"] not in BCR_FLOORS:
        raise ObjectiveSpecError(
            "objective.bcr_floor", f"unknown floor {obj['bcr_floor']!r}; allowed: {list(BCR_FLOORS)} (default noise)"
        )


def _model_objective(space: Any, seed: int, run_dir: str | Path | None = None) -> Any:
    from .vpr.trial import vpr_objective  # imports torch only for model spaces

    return vpr_objective(space, run_dir=run_dir)


def _vpr_test_report(space: Any, trial_dir: Path) -> dict | None:
    """A model trial's packed model on the TEST split, once (None without a packed model)."""
    if not (Path(trial_dir) / "model.vprs").is_file():
        return None
    from .vpr.fit import test_metrics

    return {"test": test_metrics(space, trial_dir)}


# -------------------------------------------------------------- benchmark functions
def _function_names() -> list[str]:
    from .functions import FUNCTIONS  # numpy and scipy; no torch

    return sorted(FUNCTIONS)


def _check_function(obj: dict) -> None:
    """Defaults and checks of a function objective (variant; the single score ``value``)."""
    obj.setdefault("variant", "origin")
    if obj["variant"] not in FUNCTION_VARIANTS:
        raise ObjectiveSpecError(
            "objective.variant", f"unknown variant {obj['variant']!r}; allowed: {list(FUNCTION_VARIANTS)}"
        )
    obj.setdefault("score", "value")
    obj.setdefault("direction", "minimize")
    if obj["score"] != "value":
        raise ObjectiveSpecError("objective.score", "a function objective has the single score 'value'")


def _function_objective(space: Any, seed: int, run_dir: str | Path | None = None) -> Any:
    from .functions import function_objective

    return function_objective(space, seed)


register_objective_kind(
    ObjectiveKind(
        key="model",
        names=model_names,
        build=_model_objective,
        fields=("tiebreak", "bcr_eps", "bcr_floor"),
        check=_check_model,
        best_trial_report=_vpr_test_report,
        example="{model: <names>, score: ..., direction: ...}",
    )
)
register_objective_kind(
    ObjectiveKind(
        key="function",
        names=_function_names,
        build=_function_objective,
        fields=("variant",),
        check=_check_function,
        example="{function: NAME, variant: ...}",
    )
)
