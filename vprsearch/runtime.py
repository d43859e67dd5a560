"""A trial's runtime settings: where it runs, not what it is.

``vprsearch run --device/--precision/--deterministic`` (``Study(device=,
precision=, deterministic=)``) choose the machine a trial runs on, like
``--threads``: they are not part of the space, so they do not change its
fingerprint and a run started on one machine can be resumed on another. The
driver puts them in each task (``task["runtime"]``);
:func:`vprsearch.study.execute_trial` applies them around the objective call with
:func:`applied`, and the VPR objective reads :func:`current` over the space's own
``device``/``precision``/``deterministic`` settings (a runtime setting wins). A
custom objective may read :func:`current` too.

No torch here: the study and the workers' task code stay light.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

__all__ = ["RUNTIME_KEYS", "applied", "current"]

RUNTIME_KEYS = ("device", "precision", "deterministic")
_CURRENT: dict[str, Any] = {}


def current() -> dict[str, Any]:
    """The runtime settings of the trial running in this process ({} outside one)."""
    return dict(_CURRENT)


@contextmanager
def applied(settings: Mapping[str, Any] | None) -> Iterator[None]:
    """Make ``settings`` (keys of :data:`RUNTIME_KEYS`; None values left out) current
    for the ``with`` block, and restore what was current before."""
    unknown = sorted(set(settings or {}) - set(RUNTIME_KEYS))
    if unknown:
        raise ValueError(f"unknown runtime settings {unknown}; allowed: {list(RUNTIME_KEYS)}")
    saved = dict(_CURRENT)
    _CURRENT.update({k: v for k, v in (settings or {}).items() if v is not None})
    try:
        yield
    finally:
        _CURRENT.clear()
        _CURRENT.update(saved)
