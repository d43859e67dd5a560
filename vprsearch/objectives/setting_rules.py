"""The values a VPR trial's settings may take, checked before a run starts.

A trial refuses a bad recipe value itself (``train_recipe.Settings.check``,
``vpr_config.check_choices``), but only once it runs: every trial of the run then fails
with the same reason. :func:`value_problem` answers the same question up front, for a
``fixed:`` setting, a ``--set`` value and each end of a searched range (ints and floats
at ``low`` and ``high``, categoricals at every choice), with the rule written once per
key in :data:`RULES`:

* the recipe's names (``loss``, ``optimizer``, ``schedule``, ``input_norm``, ``code``,
  ``code_range``) against the tuples the trial itself accepts;
* counts and rates against their range (``epochs`` in [0, MAX_EPOCHS], ``batch_size`` in
  [2, 65536], ``lr`` in (0, 10], ``ema`` and ``two_stage`` in [0, 1), ...);
* ``image_size`` as ``[H, W]``, each side an integer in [8, MAX_IMAGE_SIDE] (8: the
  loader's smallest; MAX_IMAGE_SIDE: what a packed model file may declare);
* a model's integer sizes (``width``, ``depth``, ``descriptor_dim``, ...) within
  ``vpr/packed.CONFIG_BOUNDS``, the bounds its packed file is checked against, so a
  trial can never train a model that it cannot then write.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from ..data.norm import INPUT_NORMS
from ..limits import MAX_EPOCHS, cores
from ..vpr.codes import CODE_RANGES, CODES
from ..vpr.losses import LOSSES
from ..vpr.packed import CONFIG_BOUNDS, MAX_IMAGE_SIDE
from ..vpr.train.recipe import OPTIMIZERS, SCHEDULES

__all__ = ["MIN_IMAGE_SIDE", "RULES", "value_problem"]

MIN_IMAGE_SIDE = 8  # data/loader.load_data's smallest side
MAX_BATCH = 65_536

Rule = Callable[[Any], "str | None"]


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _int_in(lo: int, hi: int) -> Rule:
    def rule(v: Any) -> str | None:
        return None if _is_int(v) and lo <= v <= hi else f"must be an integer in [{lo}, {hi}]"

    return rule


def _number_in(lo: float, hi: float, *, open_low: bool = False, open_high: bool = False) -> Rule:
    left, right = "(" if open_low else "[", ")" if open_high else "]"

    def rule(v: Any) -> str | None:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        ok = ok and (v > lo if open_low else v >= lo) and (v < hi if open_high else v <= hi)
        return None if ok else f"must be a number in {left}{lo:g}, {hi:g}{right}"

    return rule


def _one_of(allowed: tuple[str, ...]) -> Rule:
    def rule(v: Any) -> str | None:
        return None if v in allowed else f"must be one of {', '.join(allowed)}"

    return rule


def _image_size(v: Any) -> str | None:
    sides = isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_int(s) for s in v)
    if sides and all(MIN_IMAGE_SIDE <= s <= MAX_IMAGE_SIDE for s in v):
        return None
    return f"must be [H, W], each side an integer in [{MIN_IMAGE_SIDE}, {MAX_IMAGE_SIDE}]"


def _threads(v: Any) -> str | None:
    if v is None:
        return None
    return None if _is_int(v) and 1 <= v <= cores() else f"must be an integer in [1, {cores()}] (this machine's cores)"


def _radius(v: Any) -> str | None:
    return None if v is None else _int_in(0, 1_000_000)(v)


RULES: dict[str, Rule] = {
    "loss": _one_of(LOSSES),
    "optimizer": _one_of(OPTIMIZERS),
    "schedule": _one_of(SCHEDULES),
    "input_norm": _one_of(INPUT_NORMS),
    "code": _one_of(CODES),
    "code_range": _one_of(CODE_RANGES),
    "epochs": _int_in(0, MAX_EPOCHS),
    "batch_size": _int_in(2, MAX_BATCH),
    "eval_batch_size": _int_in(1, MAX_BATCH),
    "images_per_place": _int_in(1, MAX_BATCH),
    "positive_radius": _radius,
    "lr": _number_in(0, 10, open_low=True),
    "weight_decay": _number_in(0, 10),
    "warmup_epochs": _number_in(0, MAX_EPOCHS),
    "ema": _number_in(0, 1, open_high=True),
    "two_stage": _number_in(0, 1, open_high=True),
    "distill_weight": _number_in(0, 1000),
    "minkowski_p": _number_in(0, 100, open_low=True),
    "image_size": _image_size,
    "threads": _threads,
    **{key: _int_in(lo, hi) for key, (lo, hi) in CONFIG_BOUNDS.items()},
}


def value_problem(key: str, value: Any) -> str | None:
    """None when ``value`` is allowed for setting ``key`` (a key without a rule: always), else
    the refusal's sentence (``must be an integer in [0, 10000]``, ``unknown value ...``)."""
    rule = RULES.get(key)
    return None if rule is None else rule(value)
