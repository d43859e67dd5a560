"""The one model registry: every name a space's ``model:`` may take, built-in or plugin alike.

A torch-free leaf (standard library and :mod:`vprsearch.errors` only), so that the objective
registry, the space's checks and the CLI can list and check model names without loading any
model code. Each :class:`ModelEntry` names a ``builder(num_places=..., **config) ->
torch.nn.Module`` and its ``config_keys`` (config key -> default, None for a required key),
both :data:`Loader` s: a callable, a mapping, or a ``"package.module:attribute"`` string
imported at first use. ForestsNet and CapsNet register here like any plugin; a package may
register more with :func:`register_model`, or from an entry point in the group
``vprsearch.models`` (loaded on the first unknown name). :func:`vprsearch.vpr.build.build_model`
builds every model through this table.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "MODEL_ENTRY_POINTS",
    "Loader",
    "ModelEntry",
    "load_plugins",
    "model_entry",
    "model_names",
    "register_model",
    "resolve",
]

MODEL_ENTRY_POINTS = "vprsearch.models"

#: a callable, or ``"package.module:attribute"`` imported at first use (keeps torch out)
Loader = Callable[..., Any] | str


def resolve(loader: Loader) -> Any:
    """A :data:`Loader` as the object it names (``"module:attribute"`` is imported now)."""
    if not isinstance(loader, str):
        return loader
    module, _, attr = loader.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class ModelEntry:
    """A model name the ``model`` kind accepts: ``builder(num_places=..., **config)`` and
    ``config_keys`` (a mapping, or a loader of one or of a function returning one)."""

    name: str
    builder: Loader | None = None
    config_keys: Loader | Mapping[str, Any] | None = None
    description: str = ""


_MODELS: dict[str, ModelEntry] = {}
_entry_points_loaded = False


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


def model_names() -> tuple[str, ...]:
    """Every model name registered so far, in registration order (built-ins first)."""
    return tuple(_MODELS)


def model_entry(name: str) -> ModelEntry:
    """The registered model ``name`` (ValueError listing the known ones otherwise)."""
    if name not in _MODELS:
        load_plugins()
    if name not in _MODELS:
        raise ValueError(f"unknown model {name!r}; allowed: {list(_MODELS)}")
    return _MODELS[name]


# the built-in models, registered as a plugin would register its own
register_model(
    "forestsnet",
    "vprsearch.vpr.forestsnet:build_forestsnet",
    config_keys="vprsearch.vpr.forestsnet:FORESTSNET_DEFAULTS",
    description="binary ResNet + Mixer Forests aggregator (ForestsNet)",
)
register_model(
    "capsnet",
    "vprsearch.vpr.capsnet:CapsNetDescriptor",
    config_keys="vprsearch.vpr.capsnet:capsnet_config_keys",
    description="the CapsNet descriptor (conv layers, primary capsules, dynamic routing)",
)
