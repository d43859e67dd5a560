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

__all__ = ["Check", "Option", "integer", "is_integer", "number", "one_of", "option_error"]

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


def integer(low: int, *, none: bool = False) -> Check:
    """An integer >= ``low`` (``none``: or null)."""

    def check(value: Any, _opt: Any) -> str | None:
        if value is None and none:
            return None
        if is_integer(value) and value >= low:
            return None
        return f"must be an integer >= {low}" + (" or null" if none else "")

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
