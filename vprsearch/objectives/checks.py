"""What the driver can check about a space before a run folder exists.

Every check raises :class:`ConfigError` (a ``ValueError``) with one line that names
the key, flag or path and what is allowed, so ``vprsearch run`` can refuse bad
input before it writes anything instead of letting every trial fail with the
reason hidden in ``leaderboard.json``:

* **config keys** (``fixed:``, ``--set``, searched parameter names) of a model
  space against the keys the VPR objective reads. The allowed keys are *derived*
  from :mod:`vprsearch.objectives.vpr.trial` (``TRAIN_DEFAULTS``, ``EVAL_DEFAULTS``,
  ``DATA_DEFAULTS``) and :func:`vprsearch.vpr.build.config_keys`, never copied, so
  a key added there is allowed here at once;
* **values** against the type of the key's default (an int key takes an int, a
  bool key true/false, ...), and the model is built once from the fixed settings
  (on the model's defaults for the searched ones), which checks the values the
  model itself validates (binarizer names, widths, ...);
* **parameter types** of a benchmark-function space (its coordinates are linear
  floats; a categorical or int parameter, or any setting, is refused);
* **the data folder** of ``data: {path, format}``: it exists, is a readable
  folder, and holds images somewhere in its first levels (the readers' own
  :class:`~vprsearch.data.formats.readers.DataError` wording).

Model checks import torch (through the VPR objective); function checks do not.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..errors import VprsearchError
from ..limits import MAX_MODEL_PARAMS, gib, memory_limit

__all__ = ["ConfigError", "allowed_config_keys", "check_settings", "check_space", "check_data"]

# split_config (objectives/vpr/trial.py) keeps "threads" out of the model config: a
# per-trial torch thread count, read by run_trial.
_RUNTIME_KEYS = {"threads": None, "device": "auto", "precision": None, "deterministic": False}
# searched settings taken at their largest for the size estimate (the others at their middle)
_SIZE_KEYS = {
    "width",
    "depth",
    "descriptor_dim",
    "mixer_layers",
    "out_rows",
    "batch_size",
    "capsule_dim",
    "primary_dim",
    "primary_types",
    "primary_grid",
    "routing_iters",
}
_DATA_SCAN_DEPTH = 3  # folder levels searched for images (layouts nest at most 2 deep)


class ConfigError(ValueError, VprsearchError):
    """A setting, parameter or data folder the objective cannot use (one-line message)."""


def allowed_config_keys(model: str) -> dict[str, Any]:
    """Every config key a ``model`` trial reads, with its default (None: no default)."""
    from ..vpr.build import config_keys
    from .vpr.config import DATA_DEFAULTS, EVAL_DEFAULTS, RECORD_DEFAULTS, TRAIN_DEFAULTS

    return {
        **config_keys(model),
        **TRAIN_DEFAULTS,
        **EVAL_DEFAULTS,
        **DATA_DEFAULTS,
        **RECORD_DEFAULTS,
        **_RUNTIME_KEYS,
    }


def _type_ok(value: Any, default: Any) -> bool:
    """Whether ``value`` has the kind of the default (ints are fine for a float key)."""
    if default is None:
        return True
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, (list, tuple)):
        return isinstance(value, (list, tuple))
    return True


def _kind(default: Any) -> str:
    return {
        bool: "true or false",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "a list",
        tuple: "a list",
    }.get(type(default), type(default).__name__)


def check_settings(objective: dict, settings: dict[str, Any], where: str) -> None:
    """Check setting names and value types for a space's ``objective``.

    ``where`` prefixes each message: ``"--set"`` (the message then shows
    ``--set key=value``) or a key path such as ``"search_spaces/x.yaml: fixed"``.
    """

    def name(key: str, value: Any) -> str:
        return f"--set {key}={value}" if where == "--set" else f"{where}.{key}"

    _require_kind(objective, where.rpartition(": ")[0] or where)
    if "function" in objective:
        for key, value in settings.items():
            raise ConfigError(
                f"{name(key, value)}: a benchmark function "
                f"({objective['function']}) takes no settings; search or drop it"
            )
        return
    from .setting_rules import value_problem

    model = objective["model"]
    allowed = allowed_config_keys(model)
    for key, value in settings.items():
        if key not in allowed:
            raise ConfigError(f"{name(key, value)}: unknown setting for model {model}; allowed: {sorted(allowed)}")
        if not _type_ok(value, allowed[key]):
            raise ConfigError(
                f"{name(key, value)}: must be {_kind(allowed[key])} (like its "
                f"default {allowed[key]!r}), got {type(value).__name__} {value!r}"
            )
        problem = value_problem(key, value)
        if problem:
            raise ConfigError(f"{name(key, value)}: {problem}, got {value!r}")


def _require_kind(objective: dict, where: str) -> None:
    """Refuse a custom objective (one naming no kind): only Python can hand over its callable."""
    from ..registry.objectives import kind_of

    if kind_of(objective) is None:
        raise ConfigError(
            f"{where}: objective names no model or function; a space with only "
            f"a score and a direction runs from Python, as "
            f"Study(space, objective=callable)"
        )


def check_space(space: Any) -> None:
    """Check a resolved :class:`~vprsearch.space.core.Space` against its objective (see module doc)."""
    src = space.source
    _require_kind(space.objective, src)
    if "function" in space.objective:
        for p in space.params:
            if type(p).__name__ != "FloatParam" or p.log:
                raise ConfigError(
                    f"{src}: params.{p.name}: a benchmark function's coordinates "
                    f"are linear floats (type: float, no log); got "
                    f"{p.to_dict()}"
                )
        check_settings(space.objective, space.fixed, f"{src}: fixed")
        return
    from .setting_rules import value_problem
    from .vpr.config import DATA_DEFAULTS

    check_settings(space.objective, space.fixed, f"{src}: fixed")
    model = space.objective["model"]
    allowed = allowed_config_keys(model)
    for p in space.params:
        if p.name not in allowed:
            raise ConfigError(f"{src}: params.{p.name}: unknown setting for model {model}; allowed: {sorted(allowed)}")
        for v in _ends(p):  # every value a trial may get is checked where the range ends
            problem = value_problem(p.name, v)
            if problem:
                raise ConfigError(f"{src}: params.{p.name}: {problem}, got {v!r} ({p.to_dict()})")
    _check_build(space)
    _check_cache()
    if "path" in space.data:
        check_data(space.data, tuple(space.fixed.get("image_size", DATA_DEFAULTS["image_size"])))


def _ends(p: Any) -> list[Any]:
    """The values where a searched parameter's range ends: low and high, or every choice."""
    choices = getattr(p, "choices", None)
    return list(choices) if choices is not None else [p.low, p.high]


def _largest(p: Any) -> Any:
    """A searched parameter's largest value (numeric choices), for the size estimate."""
    numbers = [v for v in _ends(p) if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return max(numbers) if numbers else p.decode(0.5)


def _check_build(space: Any) -> None:
    """Build the model once on ``meta`` (no memory) from the fixed settings, each searched size
    at its largest (others at the middle of their range), and hold its parameters and a
    training step's memory to the limits (``model_estimate.py``)."""
    from .vpr.config import split_config

    model = space.objective["model"]
    searched = {p.name: (_largest(p) if p.name in _SIZE_KEYS else p.decode(0.5)) for p in space.params}
    train, _, data, model_cfg = split_config(model, {**space.fixed, **searched})
    fixed = {k: v for k, v in space.fixed.items() if k in model_cfg}
    try:
        est = _estimate(model, model_cfg, tuple(data["image_size"]))
    except (ValueError, TypeError, KeyError) as e:
        msg = " ".join(str(e).split())[:300]
        raise ConfigError(
            f"{space.source}: fixed settings {fixed} do not build a {model}: {type(e).__name__}: {msg}"
        ) from None
    if est is None:
        return
    at = {k: v for k, v in {**fixed, **searched}.items() if k in _SIZE_KEYS and k in {**model_cfg, **train}}
    if est.params > MAX_MODEL_PARAMS:
        raise ConfigError(
            f"{space.source}: settings {at} (searched ones at their largest) make a {model} of {est.params:,} parameters, "
            f"above the limit of {MAX_MODEL_PARAMS:,}"
        )
    need, limit = est.train_bytes(train["batch_size"]), memory_limit()
    if limit is not None and need > limit:
        raise ConfigError(
            f"{space.source}: settings {at} (searched ones at their largest) need about {gib(need)} to train "
            f"a {model}, above the limit of {gib(limit)} (half this machine's memory)"
        )


def _estimate(model: str, model_cfg: dict, image_size: tuple) -> Any:
    """The meta-device estimate; None when the model has an operation without a meta kernel
    (then built for real, as before: the size bounds of ``setting_rules`` hold it small)."""
    from ..vpr.build import build_model
    from .model_estimate import estimate_model

    try:
        return estimate_model(model, model_cfg, image_size)
    except (NotImplementedError, RuntimeError):
        build_model(model, model_cfg, num_places=4)
        return None


def _check_cache() -> None:
    """``$VPRSEARCH_CACHE`` (or ``~/.cache/vprsearch``) must be a folder, or creatable."""
    from ..data.synthetic import cache_root

    root = cache_root()
    flag = "VPRSEARCH_CACHE" if os.environ.get("VPRSEARCH_CACHE") else "the cache folder"
    if root.exists() and not root.is_dir():
        raise ConfigError(f"{flag} {root}: is a file, not a folder; point VPRSEARCH_CACHE at a folder")
    parent = next((p for p in [root, *root.parents] if p.exists()), None)
    if parent is not None and not (parent.is_dir() and os.access(parent, os.W_OK | os.X_OK)):
        raise ConfigError(f"{flag} {root}: cannot be created ({parent} is not a writable folder)")


def check_data(spec: dict, image_size: tuple = (64, 64)) -> None:
    """A ``data: {path, format}`` folder exists, is readable and has images, and its reader
    accepts it at a decoded size within the memory limit (``data_checks.read_check``)."""
    from ..data.formats.base import IMAGE_EXTENSIONS, DataError
    from ..data.loader import _check_spec  # the loader's own check of the spec's keys

    try:
        _check_spec(dict(spec))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    root = Path(spec["path"])
    if not root.is_dir():
        raise ConfigError(str(DataError(f"folder not found: {root} (give --data a dataset folder)")))
    if not os.access(root, os.R_OK | os.X_OK):
        raise ConfigError(f"{root}: data folder is not readable (check its permissions)")
    errors: list[str] = []
    for folder, dirs, files in os.walk(root, onerror=lambda e: errors.append(str(e))):
        if any(Path(f).suffix.lower() in IMAGE_EXTENSIONS for f in files):
            break
        if len(Path(folder).relative_to(root).parts) >= _DATA_SCAN_DEPTH:
            dirs.clear()
    else:
        why = f" ({errors[0]})" if errors else ""
        raise ConfigError(
            str(DataError(f"no images ({', '.join(IMAGE_EXTENSIONS)}) in folder {root} or its sub-folders{why}"))
        )
    if errors:  # an unreadable sub-folder: its images would be missing from the data set
        raise ConfigError(f"{root}: part of the data folder cannot be read: {errors[0]}")
    from .data_checks import read_check

    problem = read_check(spec, image_size)
    if problem:
        raise ConfigError(problem)
