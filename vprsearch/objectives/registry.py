"""The registry of objective kinds and models: what a space's ``objective`` block may name.

A leaf that imports nothing heavy (no torch, no numpy), so that :mod:`vprsearch.space`
can validate an objective block through it without knowing any model or function
itself (docs/architecture.md, "Extension points").

* An **objective kind** is named by one key of the objective block, e.g.
  ``model: forestsnet`` (the VPR trial) or ``function: sphere`` (a benchmark
  function). It says which names that key accepts, which other fields it reads and
  how to check them, how to build the trial callable, and its optional end-of-run
  report on the best trial. :func:`register_objective_kind` adds one.
* A **model** is a name the ``model`` kind accepts. :func:`register_model` adds one,
  with the builder and config keys that :func:`vprsearch.vpr.build.build_model`
  uses for it; the two built-in models are built by ``vpr/build.py`` itself. A
  package may also register models from an entry point in the group
  ``vprsearch.models`` (loaded on the first unknown name).
* A block that names **no kind** (only ``score``, ``direction`` and optionally
  ``tiebreak``) is a *custom* objective: the space runs with the callable handed to
  ``Study(space, objective=fn)``.
* ``repeats: N`` (any kind, custom included; an integer >= 1, default 1): every
  trial runs its objective N times with N seeds and scores the mean
  (:mod:`vprsearch.study.repeats`).

The built-in kinds and models are registered by :mod:`vprsearch.objectives.builtin`,
which importing :mod:`vprsearch.objectives` (or this module) loads.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import VprsearchError

__all__ = [
    "COMMON_FIELDS",
    "CUSTOM_FIELDS",
    "ModelEntry",
    "ObjectiveKind",
    "ObjectiveSpecError",
    "check_objective",
    "kind_of",
    "load_plugins",
    "model_entry",
    "model_names",
    "objective_keys",
    "objective_kinds",
    "register_model",
    "register_objective_kind",
    "resolve",
]

COMMON_FIELDS = ("score", "direction", "repeats")  # every objective block may set these
CUSTOM_FIELDS = ("tiebreak",)  # what a custom (callable) objective may add
MODEL_ENTRY_POINTS = "vprsearch.models"
_BUILTIN_MODULE = "vprsearch.objectives.builtin"

#: a callable, or ``"package.module:attribute"`` imported at first use (keeps torch out)
Loader = Callable[..., Any] | str


class ObjectiveSpecError(ValueError, VprsearchError):
    """A bad field of an objective block: ``key`` (``objective.<field>``) and ``message``."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


def resolve(loader: Loader) -> Callable[..., Any]:
    """A :data:`Loader` as a callable (``"module:attribute"`` is imported now)."""
    if callable(loader):
        return loader
    module, _, attr = loader.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class ObjectiveKind:
    """One kind of objective, named in a space by ``objective.<key>: NAME``.

    ``names()``: the accepted names, in the order errors list them. ``fields``: the
    other objective fields this kind reads (beside :data:`COMMON_FIELDS`); a field of
    another kind is refused as "only for <that kind> objectives". ``check(obj)``:
    fills in defaults and checks the fields, raising :class:`ObjectiveSpecError`.
    ``build(space, seed, run_dir) -> objective``: a trial's callable.
    ``best_trial_report(space, trial_dir) -> dict | None``: metrics added to the best
    trial at the end of a run (None: no report). ``example``: the block as the
    "objective missing" error shows it; ``<names>`` stands for ``a|b|...``.
    """

    key: str
    names: Callable[[], Sequence[str]]
    build: Loader
    fields: tuple[str, ...] = ()
    check: Callable[[dict], None] | None = None
    best_trial_report: Loader | None = None
    example: str = ""

    def describe(self) -> str:
        """The ``example``, with ``<names>`` filled in."""
        if "<names>" not in self.example:
            return self.example
        return self.example.replace("<names>", "|".join(self.names()))


@dataclass(frozen=True)
class ModelEntry:
    """A model name the ``model`` kind accepts.

    ``builder(num_places=..., **config) -> torch.nn.Module`` and ``config_keys()``
    (config key -> default, None for a required key) are for models that are not
    built into ``vpr/build.py``; both may be ``"module:attribute"`` strings.
    """

    name: str
    builder: Loader | None = None
    config_keys: Loader | Mapping[str, Any] | None = None
    description: str = ""


_KINDS: dict[str, ObjectiveKind] = {}
_MODELS: dict[str, ModelEntry] = {}
_entry_points_loaded = False


def register_objective_kind(kind: ObjectiveKind) -> ObjectiveKind:
    """Add an objective kind under ``kind.key`` (a key may be registered once)."""
    if not kind.key or kind.key in COMMON_FIELDS + CUSTOM_FIELDS:
        raise ValueError(f"objective kind key must be a new field name, got {kind.key!r}")
    old = _KINDS.get(kind.key)
    if old is not None and old != kind:
        raise ValueError(f"objective kind {kind.key!r} is already registered")
    _KINDS[kind.key] = kind
    return kind


def register_model(
    name: str,
    builder: Loader | None = None,
    *,
    config_keys: Loader | Mapping[str, Any] | None = None,
    description: str = "",
) -> ModelEntry:
    """Let spaces name ``model: <name>``; see :class:`ModelEntry` for the arguments."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"model name must be a non-empty string without ':', got {name!r}")
    entry = ModelEntry(name, builder, config_keys, description)
    old = _MODELS.get(name)
    if old is not None and old != entry:
        raise ValueError(f"model {name!r} is already registered")
    _MODELS[name] = entry
    return entry


def _load_builtins() -> None:
    if not _KINDS:
        importlib.import_module(_BUILTIN_MODULE)


def load_plugins() -> None:
    """Import the ``vprsearch.models`` plugins once; each registers its models.

    Called only when a name is not registered yet, so a space of the built-in models
    imports no plugin (and no torch a plugin may import).
    """
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=MODEL_ENTRY_POINTS):
        try:
            obj = ep.load()
        except Exception as e:  # noqa: BLE001 - a broken plugin must not break the others
            import warnings

            warnings.warn(f"model plugin {ep.name!r} ({ep.value}) failed to load: {e}", stacklevel=2)
            continue
        if isinstance(obj, ModelEntry) and obj.name not in _MODELS:
            _MODELS[obj.name] = obj


def objective_kinds() -> dict[str, ObjectiveKind]:
    """Every registered kind by its key, in registration order (built-ins first)."""
    _load_builtins()
    return dict(_KINDS)


def model_names() -> tuple[str, ...]:
    """Every model name registered so far, in registration order (built-ins first)."""
    _load_builtins()
    return tuple(_MODELS)


def model_entry(name: str) -> ModelEntry:
    """The registered model ``name`` (ValueError listing the known ones otherwise)."""
    _load_builtins()
    if name not in _MODELS:
        load_plugins()
    if name not in _MODELS:
        raise ValueError(f"unknown model {name!r}; allowed: {list(_MODELS)}")
    return _MODELS[name]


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
        allowed = list(kind.names())
        if obj[kind.key] not in allowed:
            load_plugins()  # a name an installed package registers
            allowed = list(kind.names())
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
