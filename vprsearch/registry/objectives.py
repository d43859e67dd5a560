"""The registry of objective kinds and models: what a space's ``objective`` block may name.

Below the space and torch-free (no numpy either), so that :mod:`vprsearch.space.file`
checks an objective block through it without knowing any model or function itself,
and without importing anything above it (docs/architecture.md, "Extension points").

* An **objective kind** is named by one key of the objective block, e.g.
  ``model: forestsnet`` (the VPR trial) or ``function: sphere`` (a benchmark
  function). It says which names that key accepts, which other fields it reads and
  how to check them, how to build the trial callable, and its optional end-of-run
  report on the best trial. :func:`register_objective_kind` adds one.
* A **model** is a name the ``model`` kind accepts: the model registry,
  :mod:`vprsearch.registry.models` (torch-free), where ForestsNet, CapsNet and plugins
  register alike; this module reads it.
* A block that names **no kind** (only ``score``, ``direction`` and optionally
  ``tiebreak``) is a *custom* objective: the space runs with the callable handed to
  ``Study(space, objective=fn)``.
* ``repeats: N`` (any kind, custom included; an integer >= 1, default 1): every
  trial runs its objective N times with N seeds and scores the mean
  (:mod:`vprsearch.study.repeats`).

The built-in kinds are registered by :mod:`vprsearch.registry.builtin`, which
the first read of this registry loads; what they run is named by loader strings
(:mod:`vprsearch.objectives.builtin`), imported when a trial is built.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import VprsearchError
from .models import Loader, load_plugins, resolve

__all__ = [
    "COMMON_FIELDS",
    "CUSTOM_FIELDS",
    "ObjectiveKind",
    "ObjectiveSpecError",
    "check_objective",
    "kind_of",
    "objective_keys",
    "objective_kinds",
    "register_objective_kind",
]

COMMON_FIELDS = ("score", "direction", "repeats")  # every objective block may set these
CUSTOM_FIELDS = ("tiebreak",)  # what a custom (callable) objective may add
_BUILTIN_MODULE = "vprsearch.registry.builtin"


class ObjectiveSpecError(ValueError, VprsearchError):
    """A bad field of an objective block: ``key`` (``objective.<field>``) and ``message``."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


@dataclass(frozen=True)
class ObjectiveKind:
    """One kind of objective, named in a space by ``objective.<key>: NAME``.

    ``names``: a :data:`Loader` of a function returning the accepted names, in the
    order errors list them (:meth:`accepted` calls it). ``fields``: the
    other objective fields this kind reads (beside :data:`COMMON_FIELDS`); a field of
    another kind is refused as "only for <that kind> objectives". ``check(obj)``:
    fills in defaults and checks the fields, raising :class:`ObjectiveSpecError`.
    ``build(space, seed, run_dir) -> objective``: a trial's callable.
    ``best_trial_report(space, trial_dir) -> dict | None``: metrics added to the best
    trial at the end of a run (None: no report). ``example``: the block as the
    "objective missing" error shows it; ``<names>`` stands for ``a|b|...``.
    """

    key: str
    names: Loader
    build: Loader
    fields: tuple[str, ...] = ()
    check: Callable[[dict], None] | None = None
    best_trial_report: Loader | None = None
    example: str = ""

    def accepted(self) -> list[str]:
        """The names this kind accepts now (``names`` resolved and called)."""
        names: Callable[[], Sequence[str]] = resolve(self.names)
        return list(names())

    def describe(self) -> str:
        """The ``example``, with ``<names>`` filled in."""
        if "<names>" not in self.example:
            return self.example
        return self.example.replace("<names>", "|".join(self.accepted()))


_KINDS: dict[str, ObjectiveKind] = {}
_builtins_loaded = False


def register_objective_kind(kind: ObjectiveKind) -> ObjectiveKind:
    """Add an objective kind under ``kind.key`` (a key may be registered once)."""
    if not kind.key or kind.key in COMMON_FIELDS + CUSTOM_FIELDS:
        raise ValueError(f"objective kind key must be a new field name, got {kind.key!r}")
    _load_builtins()  # the built-ins first, whoever registers first
    old = _KINDS.get(kind.key)
    if old is not None and old != kind:
        raise ValueError(f"objective kind {kind.key!r} is already registered")
    _KINDS[kind.key] = kind
    return kind


def _load_builtins() -> None:
    """Register the built-in kinds once, before any other (a flag, not an empty table:
    a package may register its kind before anything reads the table)."""
    global _builtins_loaded
    if not _builtins_loaded:
        _builtins_loaded = True  # first: the built-in module's own registrations come back here
        importlib.import_module(_BUILTIN_MODULE)


def objective_kinds() -> dict[str, ObjectiveKind]:
    """Every registered kind by its key, in registration order (built-ins first)."""
    _load_builtins()
    return dict(_KINDS)


def kind_of(objective: Mapping[str, Any]) -> ObjectiveKind | None:
    """The kind an objective block names, or None for a custom objective."""
    for key, kind in objective_kinds().items():
        if key in objective:
            return kind
    return None


def objective_keys() -> tuple[str, ...]:
    """Every field an objective block may hold: the kinds' keys, then the fields."""
    kinds = objective_kinds().values()
    out = [k.key for k in kinds]
    for name in (*COMMON_FIELDS, *CUSTOM_FIELDS, *(f for k in kinds for f in k.fields)):
        if name not in out:
            out.append(name)
    return tuple(out)


def check_objective(obj: dict) -> ObjectiveKind | None:
    """Check an objective block's kind, name and fields, filling in defaults (in place).

    Returns the kind (None: custom). The direction itself is the space's to check.
    Raises :class:`ObjectiveSpecError`.
    """
    kinds = objective_kinds()
    named = [k for k in kinds.values() if k.key in obj]
    if len(named) > 1:
        keys = " and ".join(repr(k.key) for k in named)
        raise ObjectiveSpecError(
            "objective", f"names {keys}; give one of them (or none, for a custom objective callable)"
        )
    kind = named[0] if named else None
    if kind is not None:
        allowed = kind.accepted()
        if obj[kind.key] not in allowed:
            load_plugins()  # a name an installed package registers
            allowed = kind.accepted()
        if obj[kind.key] not in allowed:
            raise ObjectiveSpecError(
                f"objective.{kind.key}", f"unknown {kind.key} {obj[kind.key]!r}; allowed: {allowed}"
            )
    own = kind.fields if kind is not None else CUSTOM_FIELDS
    for name in obj:
        if name in COMMON_FIELDS or name in own or (kind is not None and name == kind.key):
            continue
        owner = next((k.key for k in kinds.values() if name in k.fields), "other")
        raise ObjectiveSpecError(f"objective.{name}", f"only for {owner} objectives")
    _check_repeats(obj)
    if kind is None:
        _check_custom(obj)
    elif kind.check is not None:
        kind.check(obj)
    return kind


def _check_repeats(obj: dict) -> None:
    """``repeats``: an integer >= 1 (a bool, a float or a string is refused).

    No default is written into the block, and an explicit ``repeats: 1`` is dropped:
    both mean one run per trial, as before the key existed, so the space's
    fingerprint (run folders, resumes, replay tables) stays what it was.
    """
    if "repeats" not in obj:
        return
    n = obj["repeats"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ObjectiveSpecError(
            "objective.repeats",
            f"must be an integer >= 1 (the runs per trial, each with its own seed; default 1), got {n!r}",
        )
    if n == 1:
        del obj["repeats"]


def _check_custom(obj: dict) -> None:
    """A custom objective: any score name (default ``value``), minimised by default."""
    obj.setdefault("score", "value")
    obj.setdefault("direction", "minimize")
    for name in ("score", *CUSTOM_FIELDS):
        if name in obj and (not isinstance(obj[name], str) or not obj[name]):
            raise ObjectiveSpecError(
                f"objective.{name}", f"must be the name of a metric the objective returns, got {obj[name]!r}"
            )
