"""The one check of a count (a budget, a number of workers, threads or seeds): an integer >= 1.

Each layer that takes a budget or a number of workers from its caller (the study, the
optimizer base class, the executors, the replays) checks it here, so a count means the
same everywhere and is refused in the same words: ``<name> must be an integer >= 1, got
<value>``. The layer raises its own error type with the message; the CLI checks its
flags before any of them, in the flags' own words.
"""

from __future__ import annotations

import numpy as np

__all__ = ["count_error"]


def count_error(name: str, value: object, *, numpy_ints: bool = False) -> str | None:
    """None when ``value`` is an integer >= 1 (``numpy_ints``: a numpy integer too), else
    the one-line refusal naming ``name``."""
    types: tuple[type, ...] = (int, np.integer) if numpy_ints else (int,)
    if isinstance(value, types) and value >= 1:  # type: ignore[operator]
        return None
    return f"{name} must be an integer >= 1, got {value!r}"
