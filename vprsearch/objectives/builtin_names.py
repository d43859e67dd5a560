"""The vocabulary of the built-in objective kinds: model names, scores, floors, variants.

A leaf (no imports), shared by :mod:`vprsearch.objectives.builtin`, which registers
the kinds, and by the deprecated aliases ``vprsearch.space.core.SCORES`` and the like.
"""

from __future__ import annotations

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
