"""Declarative optimizer options: one :class:`Option` (default, doc, check) per option.

An optimizer lists its options once, as ``option_spec = {"name": Option(default, doc,
check)}``; the base class derives ``option_defaults`` and ``option_docs`` from it
(what ``vprsearch optimizers -v`` prints) and runs every check on the options a run
uses, so that each bad value gets the same one-line error::

    optimizer 'roa': option n_agents must be an integer >= 4, got 2

A check is ``check(value, optimizer) -> None | str``: None when the value is fine,
else the rest of the sentence after ``option <name>`` ("must be ...", "applies to
...only"). It may read the optimizer's ``dim`` and ``options`` (every option is set
before any check runs). The helpers below build the common ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Check", "Option", "integer", "is_integer", "number", "one_of", "option_error", "per_dimension"]

Check = Callable[[Any, Any], "str | None"]


@dataclass(frozen=True)
class Option:
    """One option of an optimizer: its default, a one-line doc and an optional check."""

    default: Any
    doc: str
    check: Check | None = None


def option_error(optimizer_name: str, option: str, problem: str, value: Any) -> str:
    """The one-line message of a bad option value."""
    return f"optimizer {optimizer_name!r}: option {option} {problem}, got {value!r}"


def one_of(choices: Iterable[Any]) -> Check:
    """The value is one of ``choices``."""
    allowed = list(choices)

    def check(value: Any, _opt: Any) -> str | None:
        return None if value in allowed else f"must be one of {allowed}"

    return check


def is_integer(value: Any) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def integer(low: int, *, none: bool = False, high: int | None = None) -> Check:
    """An integer >= ``low`` (``high``: and <= it; ``none``: or null)."""

    def check(value: Any, _opt: Any) -> str | None:
        if value is None and none:
            return None
        if is_integer(value) and value >= low and (high is None or value <= high):
            return None
        what = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
        return f"must be {what}" + (" or null" if none else "")

    return check


def per_dimension(low: int, high: int, max_values: int, *, none: bool = False) -> Check:
    """An integer in [``low``, ``high``] (``none``: or null) whose product with the space's
    dimension stays within ``max_values``: the size of an array of one row per unit (a
    population of agents, say) and one column per dimension, bounded before it is made."""
    bounded = integer(low, none=none, high=high)

    def check(value: Any, opt: Any) -> str | None:
        problem = bounded(value, opt)
        if problem or value is None:
            return problem
        if value * opt.dim > max_values:
            return f"times the {opt.dim} dimensions must stay within {max_values:,} values"
        return None

    return check


def number(*, positive: bool = True, finite: bool = False, none: bool = False) -> Check:
    """A number > 0 (``finite``: and finite; ``none``: or null)."""

    def check(value: Any, _opt: Any) -> str | None:
        if value is None and none:
            return None
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if ok and finite:
            ok = math.isfinite(value)
        if ok and positive:
            ok = value > 0
        if ok:
            return None
        what = "a finite number" if finite else "a number"
        return f"must be {what}{' > 0' if positive else ''}" + (" or null" if none else "")

    return check
