"""The built-in objective kinds, ``model`` and ``function``: their vocabulary, checks and registration.

Registered when the kind registry is first read (:mod:`vprsearch.registry.objectives`),
exactly as a package registers a kind of its own, so that a space file naming
``model: forestsnet`` or ``function: sphere`` is checked, and its defaults filled in,
below the space and without torch, numpy or scipy. What runs a trial is named by
loader strings and imported only when a trial is built or reported on: the VPR trial
and the benchmark functions are :mod:`vprsearch.objectives.builtin`'s. The model kind's
names are the model registry's (:mod:`vprsearch.registry.models`); the function kind's
are the benchmark table's, read through a loader when a space names a function.
"""

from __future__ import annotations

from typing import Any

from .models import model_names
from .objectives import ObjectiveKind, ObjectiveSpecError, register_objective_kind

__all__ = ["BCR_FLOORS", "BUILTIN_MODELS", "FUNCTION_VARIANTS", "SCORES"]

#: the models ``vpr/build.py`` builds itself, in the order errors list them
BUILTIN_MODELS = ("forestsnet", "capsnet")
#: what a model trial reports and a model space may rank by (``value``: a function's)
SCORES = (
    "bcr",
    "mae",
    "recall@1",
    "recall@5",
    "recall@10",
    "recall@20",
    "auc_pr",
    "extended_precision",
    "size_mib",
    "eta_m",
    "value",
)
#: objective.bcr_floor, the floor of BCR's loss (vprsearch.scores.bcr); absent means "noise"
BCR_FLOORS = ("noise", "resolution", "paper")
#: objective.variant of a benchmark function
FUNCTION_VARIANTS = ("origin", "shifted", "shifted_rotated", "asymmetric")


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


# -------------------------------------------------------------- benchmark functions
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


register_objective_kind(
    ObjectiveKind(
        key="model",
        names=model_names,
        build="vprsearch.objectives.builtin:build_model_objective",
        fields=("tiebreak", "bcr_eps", "bcr_floor"),
        check=_check_model,
        best_trial_report="vprsearch.objectives.builtin:model_test_report",
        example="{model: <names>, score: ..., direction: ...}",
    )
)
register_objective_kind(
    ObjectiveKind(
        key="function",
        names="vprsearch.objectives.builtin:function_names",
        build="vprsearch.objectives.builtin:build_function_objective",
        fields=("variant",),
        check=_check_function,
        example="{function: NAME, variant: ...}",
    )
)
