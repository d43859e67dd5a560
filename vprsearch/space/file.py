"""The space file's schema: its keys, the checks of each block, and :class:`SpaceError`.

:func:`read_space_file` reads a file's text as strict YAML (:mod:`vprsearch.space.yaml_loader`);
:func:`parse_space` checks a space mapping block by block and returns the fields of a
:class:`~vprsearch.space.core.Space`. Every problem is one :class:`SpaceError` line that
names the file, the key path and what is allowed.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import yaml

from ..errors import VprsearchError
from ..limits import MAX_CHOICES, MAX_PARAMS, MAX_SPACE_FILE_BYTES, MAX_SPACE_NAME_CHARS
from ..registry.objectives import ObjectiveSpecError, check_objective, objective_keys, objective_kinds
from .params import CategoricalParam, FloatParam, IntParam, Param, _is_number
from .shipped import space_path
from .yaml_loader import load_yaml

__all__ = ["FOLDER_FORMATS", "DIRECTIONS", "REFERENCE_MODES", "SpaceError", "parse_space", "read_space_file"]

# data.format (and --data-format): the folder layouts data/formats reads
FOLDER_FORMATS = ("sequence", "vprbench", "utm", "places")
DIRECTIONS = ("minimize", "maximize")

_TOP_KEYS = ("name", "description", "objective", "data", "fixed", "reference", "params", "grid", "fidelity")
# reference.mode: how the full-precision twin's recipe is chosen; absent means "sweep".
REFERENCE_MODES = ("sweep", "same_as_trial", "fixed")
_GRID_KEYS = ("points",)
_FLOAT_KEYS = ("type", "low", "high", "log", "size")
_INT_KEYS = ("type", "low", "high", "log", "step")
_CAT_KEYS = ("type", "choices")


class SpaceError(ValueError, VprsearchError):
    """A mistake in a search space: names the file, the key path and what is allowed."""

    def __init__(self, source: str, key: str, message: str):
        self.source, self.key = source, key
        where = f"{source}: {key}: " if key else f"{source}: "
        super().__init__(where + message)


def _check_keys(source: str, path: str, d: dict, allowed: tuple) -> None:
    for k in d:
        if k not in allowed:
            where = f"{path}.{k}" if path else str(k)
            raise SpaceError(source, where, f"unknown key; allowed keys are {list(allowed)}")


def _mapping(source: str, key: str, v: Any) -> dict:
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise SpaceError(source, key, f"must be a mapping, got {type(v).__name__} {v!r}")
    return v


def _parse_params(source: str, raw: Any) -> list[Param]:
    if not isinstance(raw, dict) or not raw:
        raise SpaceError(
            source, "params", "must be a non-empty mapping of parameter names to {type: float|int|categorical, ...}"
        )
    params: list[Param] = []
    for name, spec in raw.items():
        if len(params) >= MAX_PARAMS:
            raise SpaceError(source, "params", f"more than {MAX_PARAMS} parameters (the limit of a space's dimensions)")
        key = f"params.{name}"
        if not isinstance(name, str) or not name.isidentifier():
            raise SpaceError(source, key, "a parameter name must be an identifier (letters, digits, underscores)")
        if not isinstance(spec, dict):
            raise SpaceError(source, key, f"must be a mapping like {{type: float, low: 0, high: 1}}, got {spec!r}")
        kind = spec.get("type")
        if kind == "float":
            params.extend(_parse_float(source, key, name, spec))
        elif kind == "int":
            params.append(_parse_int(source, key, name, spec))
        elif kind == "categorical":
            params.append(_parse_categorical(source, key, name, spec))
        else:
            raise SpaceError(source, f"{key}.type", f"must be one of ['float', 'int', 'categorical'], got {kind!r}")
    if len(params) > MAX_PARAMS:
        raise SpaceError(source, "params", f"{len(params)} parameters, above the limit of {MAX_PARAMS} dimensions")
    names = [p.name for p in params]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SpaceError(
            source, "params", f"parameter names {dup} appear twice (a 'size' vector expands to name0, name1, ...)"
        )
    return params


def _bounds(source: str, key: str, spec: dict, integer: bool) -> tuple:
    for b in ("low", "high"):
        if b not in spec:
            raise SpaceError(source, f"{key}.{b}", "missing (a numeric parameter needs low and high)")
        v = spec[b]
        ok = (isinstance(v, int) and not isinstance(v, bool)) if integer else _is_number(v)
        if not ok or (not integer and not math.isfinite(v)):
            kind = "an integer" if integer else "a finite number"
            raise SpaceError(source, f"{key}.{b}", f"must be {kind}, got {v!r}{_yaml11_hint(v)}")
    low, high = spec["low"], spec["high"]
    if low >= high:
        raise SpaceError(source, f"{key}.low", f"low must be < high, got low={low!r} high={high!r}")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise SpaceError(source, f"{key}.log", f"must be true or false, got {log!r}")
    if log and low <= 0:
        raise SpaceError(source, f"{key}.low", f"log: true needs low > 0, got {low!r}")
    return low, high, log


def _yaml11_hint(v: Any) -> str:
    """Why a number came out a string: YAML 1.1 (PyYAML) reads ``1e5`` and ``-1.0e5`` as text
    (its floats need a point in the mantissa and a sign in the exponent)."""
    try:
        f = float(v) if isinstance(v, str) else math.nan
    except ValueError:
        return ""
    if not math.isfinite(f):
        return ""
    return f" (YAML 1.1 reads {v} as a string; write {f:.1e} or {f!r})"


def _parse_float(source: str, key: str, name: str, spec: dict) -> list[FloatParam]:
    _check_keys(source, key, spec, _FLOAT_KEYS)
    low, high, log = _bounds(source, key, spec, integer=False)
    size = spec.get("size")
    if size is None:
        return [FloatParam(name, float(low), float(high), log)]
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise SpaceError(source, f"{key}.size", f"must be an integer >= 1, got {size!r}")
    if size > MAX_PARAMS:
        raise SpaceError(source, f"{key}.size", f"{size} is above the limit of {MAX_PARAMS} dimensions")
    return [FloatParam(f"{name}{i}", float(low), float(high), log) for i in range(size)]


def _parse_int(source: str, key: str, name: str, spec: dict) -> IntParam:
    _check_keys(source, key, spec, _INT_KEYS)
    low, high, log = _bounds(source, key, spec, integer=True)
    step = spec.get("step", 1)
    if not isinstance(step, int) or isinstance(step, bool) or step < 1:
        raise SpaceError(source, f"{key}.step", f"must be an integer >= 1, got {step!r}")
    if (high - low) % step != 0:
        raise SpaceError(source, f"{key}.step", f"step {step} does not divide the range high - low = {high - low}")
    if log and step != 1:
        raise SpaceError(source, f"{key}.step", "log: true and step are exclusive (a log-scaled int has no fixed step)")
    return IntParam(name, low, high, log, step)


def _parse_categorical(source: str, key: str, name: str, spec: dict) -> CategoricalParam:
    _check_keys(source, key, spec, _CAT_KEYS)
    choices = spec.get("choices")
    if not isinstance(choices, list) or not choices:
        raise SpaceError(source, f"{key}.choices", f"must be a non-empty list, got {choices!r}")
    if len(choices) > MAX_CHOICES:
        raise SpaceError(source, f"{key}.choices", f"{len(choices)} choices, above the limit of {MAX_CHOICES}")
    for i, c in enumerate(choices):
        if not isinstance(c, (int, float, str, bool)) or (isinstance(c, float) and not math.isfinite(c)):
            raise SpaceError(source, f"{key}.choices[{i}]", f"must be a number, string or boolean, got {c!r}")
    seen = []
    for c in choices:
        key_c = (type(c).__name__ if isinstance(c, (bool, str)) else "num", c)
        if key_c in seen:
            raise SpaceError(source, f"{key}.choices", f"duplicate choice {c!r}")
        seen.append(key_c)
    return CategoricalParam(name, tuple(choices))


def _parse_objective(source: str, raw: Any, dim: int) -> dict:
    """The objective block, checked through the objective registry (defaults filled in).

    The kinds (``model``, ``function``, ...) and their names and fields are the
    registry's (:mod:`vprsearch.registry.objectives`, below the space); a block naming none is a custom
    objective for ``Study(space, objective=callable)``. The direction is checked here.
    """
    if raw is None:
        examples = " or ".join(k.describe() for k in objective_kinds().values())
        raise SpaceError(source, "objective", f"missing: give {examples}")
    obj = _mapping(source, "objective", raw)
    _check_keys(source, "objective", obj, objective_keys())
    try:
        check_objective(obj)
    except ObjectiveSpecError as e:
        raise SpaceError(source, e.key, e.message) from None
    if obj["direction"] not in DIRECTIONS:
        raise SpaceError(source, "objective.direction", f"must be one of {list(DIRECTIONS)}, got {obj['direction']!r}")
    return obj


def _check_reference_mode(source: str, reference: dict) -> None:
    """``reference.mode`` (sweep | same_as_trial | fixed; absent = sweep) and ``reference.lrs``.

    ``lrs``: the learning rates the ``sweep`` tries for the twin, a non-empty list of
    numbers > 0 without repeats; only with ``mode: sweep`` (or no mode). Like
    ``bcr_floor``, no default is written into the dict (fingerprints stay as they were).
    """
    mode = reference.get("mode", "sweep")
    if not isinstance(mode, str) or mode not in REFERENCE_MODES:
        raise SpaceError(
            source, "reference.mode", f"unknown mode {mode!r}; allowed: {list(REFERENCE_MODES)} (default sweep)"
        )
    if "lrs" in reference:
        lrs = reference["lrs"]
        if mode != "sweep":
            raise SpaceError(
                source, "reference.lrs", f"is the learning-rate sweep of mode 'sweep', not of mode {mode!r}"
            )
        if not isinstance(lrs, list) or not lrs or not all(_is_number(v) and math.isfinite(v) and v > 0 for v in lrs):
            raise SpaceError(source, "reference.lrs", f"must be a non-empty list of learning rates > 0, got {lrs!r}")
        if len(set(lrs)) != len(lrs):
            raise SpaceError(source, "reference.lrs", f"lists a learning rate twice: {lrs!r}")


def _parse_fidelity(source: str, raw: Any, params: list) -> Any:
    """The ``fidelity:`` block (multi-fidelity scheduling with epochs as the fidelity,
    :mod:`vprsearch.fidelity.schedulers`), or None; ``epochs`` cannot be searched alongside it."""
    from ..fidelity.spec import FidelityError, parse_fidelity

    try:
        spec = parse_fidelity(raw)
    except FidelityError as e:
        raise SpaceError(source, e.key, str(e).split(": ", 1)[1]) from None
    if spec is not None and spec.scheduler != "none" and "epochs" in {p.name for p in params}:
        raise SpaceError(
            source,
            "fidelity.max_epochs",
            "the space searches 'epochs'; with a "
            "fidelity every trial's schedule is max_epochs long: fix epochs or "
            "drop the fidelity block",
        )
    return spec


def _check_data(source: str, data: dict) -> None:
    if "path" in data:
        fmt = data.get("format")
        if fmt not in FOLDER_FORMATS:
            raise SpaceError(
                source, "data.format", f"must be one of {list(FOLDER_FORMATS)} when data.path is given, got {fmt!r}"
            )
        if "dataset" in data:
            raise SpaceError(source, "data", "give either 'dataset: synthetic' or 'path' + 'format', not both")
    else:
        if data.get("dataset", "synthetic") != "synthetic":
            raise SpaceError(
                source,
                "data.dataset",
                f"the embedded dataset is 'synthetic', got {data.get('dataset')!r}; real data takes path + format",
            )
        if "format" in data:
            raise SpaceError(source, "data.format", "needs data.path")


def read_space_file(path: str | Path) -> tuple[Any, str]:
    """A space file's mapping and its source name: UTF-8 YAML read with
    ``vprsearch.space.yaml_loader`` (safe tags only, duplicate keys refused, aliases capped).
    Every problem is one :class:`SpaceError` line naming the file (and the line)."""
    path = space_path(path)  # a file, else a shipped space's name (forestsnet, functions/sphere)
    source = str(path)
    if not path.is_file():
        raise SpaceError(source, "", "no such file or shipped space (`vprsearch spaces` lists the shipped names)")
    try:
        with path.open("rb") as f:  # one byte past the limit at most, whatever the file's size
            blob = f.read(MAX_SPACE_FILE_BYTES + 1)
    except OSError as e:
        raise SpaceError(source, "", f"cannot read the file ({e.strerror or e})") from None
    if len(blob) > MAX_SPACE_FILE_BYTES:
        raise SpaceError(
            source, "", f"larger than the {MAX_SPACE_FILE_BYTES // 1024} KiB limit of a space file (not parsed)"
        )
    try:
        text = blob.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SpaceError(
            source,
            "",
            f"not UTF-8 text (byte 0x{blob[e.start]:02x} at offset {e.start}); save the space file as UTF-8",
        ) from None
    try:
        return load_yaml(text), source
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark is not None else ""
        problem = " ".join(str(getattr(e, "problem", None) or e).split())  # one line
        raise SpaceError(source, "", f"not valid YAML{line}: {problem}") from None


def parse_space(raw: Any, source: str) -> dict[str, Any]:
    """Check a space mapping block by block; the keyword arguments of ``Space(...)``."""
    if not isinstance(raw, dict):
        raise SpaceError(source, "", f"a space is a mapping with keys {list(_TOP_KEYS)}, got {type(raw).__name__}")
    raw = copy.deepcopy(raw)
    _check_keys(source, "", raw, _TOP_KEYS)
    name = raw.get("name", Path(source).stem if source != "<dict>" else "space")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ ") or not name.isprintable():
        raise SpaceError(
            source,
            "name",
            f"must be a non-empty string of printable characters without '/', '\\' or spaces, got {name!r}",
        )
    if len(name) > MAX_SPACE_NAME_CHARS:
        raise SpaceError(
            source, "name", f"{len(name)} characters, above the limit of {MAX_SPACE_NAME_CHARS} (it names run folders)"
        )
    if "params" not in raw:
        raise SpaceError(
            source,
            "params",
            "missing: a space needs a 'params' block mapping parameter names to {type: float|int|categorical, ...}",
        )
    params = _parse_params(source, raw["params"])
    objective = _parse_objective(source, raw.get("objective"), len(params))
    data = _mapping(source, "data", raw.get("data", {"dataset": "synthetic"}))
    _check_data(source, data)
    fixed = _parse_fixed(source, raw.get("fixed", {}), params)
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise SpaceError(source, "description", "must be a string")
    fidelity = _parse_fidelity(source, raw.get("fidelity"), params)
    if fidelity is not None and fidelity.scheduler != "none" and objective.get("repeats", 1) > 1:
        raise SpaceError(
            source,
            "objective.repeats",
            "is not supported with a fidelity scheduler (a promotion resumes one checkpoint, "
            "not N of them); drop one of the two",
        )
    return {
        "name": name,
        "params": params,
        "objective": objective,
        "data": data,
        "fixed": fixed,
        "reference": _parse_reference(source, raw.get("reference", {}), params, fixed),
        "grid_points": _parse_grid_points(source, raw.get("grid", {})),
        "description": description,
        "source": source,
        "fidelity": fidelity,
    }


def _parse_fixed(source: str, raw: Any, params: list[Param]) -> dict:
    """The ``fixed:`` settings; a setting is either fixed or searched, not both."""
    fixed = _mapping(source, "fixed", raw)
    for k in fixed:
        if k in {p.name for p in params}:
            raise SpaceError(source, f"fixed.{k}", "is also in params: a setting is either fixed or searched, not both")
    return fixed


def _parse_reference(source: str, raw: Any, params: list[Param], fixed: dict) -> dict:
    """The full-precision twin's block: ``keys`` (params or fixed settings) and its mode."""
    reference = _mapping(source, "reference", raw)
    if not reference:
        return reference
    keys = reference.get("keys", ["depth"])
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
        raise SpaceError(source, "reference.keys", f"must be a list of parameter names, got {keys!r}")
    known = {p.name for p in params} | set(fixed)
    for k in keys:
        if k not in known:
            raise SpaceError(
                source, "reference.keys", f"{k!r} is neither a param nor a fixed setting; known: {sorted(known)}"
            )
    reference["keys"] = keys
    _check_reference_mode(source, reference)
    return reference


def _parse_grid_points(source: str, raw: Any) -> int:
    """``grid: {points: n}``, the levels per parameter of the grid optimizer (default 3)."""
    grid = _mapping(source, "grid", raw)
    _check_keys(source, "grid", grid, _GRID_KEYS)
    points = grid.get("points", 3)
    if not isinstance(points, int) or isinstance(points, bool) or points < 1:
        raise SpaceError(source, "grid.points", f"must be an integer >= 1, got {points!r}")
    return points
