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

from collections.abc import Mapping
from typing import Any

__all__ = ["RUNTIME_KEYS", "applied", "current"]

RUNTIME_KEYS = ("device", "precision", "deterministic")
_CURRENT: dict[str, Any] = {}


def current() -> dict[str, Any]:
    """The runtime settings of the trial running in this process ({} outside one)."""
    return dict(_CURRENT)


class applied:  # noqa: N801 - used like the context-manager function it replaces
    """Make ``settings`` (keys of :data:`RUNTIME_KEYS`; None values left out) current
    for the ``with`` block, and restore what was current before.

    A class rather than a ``@contextmanager`` generator: the driver enters it once
    per trial, and with no settings (the CPU default) it does nothing at all.
    """

    __slots__ = ("_settings", "_saved")

    def __init__(self, settings: Mapping[str, Any] | None) -> None:
        if settings:
            unknown = sorted(set(settings) - set(RUNTIME_KEYS))
            if unknown:
                raise ValueError(f"unknown runtime settings {unknown}; allowed: {list(RUNTIME_KEYS)}")
        self._settings = settings
        self._saved: dict[str, Any] | None = None

    def __enter__(self) -> None:
        if self._settings:
            self._saved = dict(_CURRENT)
            _CURRENT.update({k: v for k, v in self._settings.items() if v is not None})

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            _CURRENT.clear()
            _CURRENT.update(self._saved)
            self._saved = None
