"""Search spaces: parameter types, YAML loading with clear errors, the unit cube.

A space file (UTF-8 YAML, read with the strict safe loader of ``vprsearch.yaml_loader``:
no tags beyond safe_load's, no duplicate keys, aliases capped) looks like::

    name: forestsnet
    objective: {model: forestsnet, score: bcr, direction: maximize}
    data: {dataset: synthetic}
    fixed: {image_size: [64, 64], epochs: 3}
    reference: {keys: [depth], lr: 1.0e-3, batch_size: 32}
    params:
      lr:         {type: float, low: 1.0e-5, high: 1.0e-2, log: true}
      batch_size: {type: int, low: 8, high: 128, log: true}
      depth:      {type: categorical, choices: [18, 34, 50]}
    grid: {points: 3}

Model objectives may set ``bcr_floor: noise | resolution | paper`` (the floor of BCR's
loss, :func:`vprsearch.scores.bcr`; absent = noise), and the ``reference`` block
``mode: sweep | same_as_trial | fixed`` (how the full-precision twin's recipe is chosen;
absent = sweep) with ``lrs: [...]``, the learning rates of the sweep. Absent keys are
not filled in, so the fingerprints of older spaces do not change.

Optimizers only see the unit cube ``[0, 1]^d``; :meth:`Space.decode` maps a point
to parameter values and :meth:`Space.encode` maps values back:

* float: ``v = low + u (high - low)``, or ``v = exp(log low + u (log high - log low))``
  with ``log: true``; decoded floats are rounded to 12 significant digits so that
  ``decode(encode(v)) == v`` exactly and configurations compare equal in JSON.
* int: the ``n = (high - low) / step + 1`` values each own an interval of width
  ``1/n`` (every int equally reachable); with ``log: true`` the cube maps to
  ``[log(low - 1/2), log(high + 1/2)]`` and rounds, so every int stays reachable.
* categorical: ``k`` equal-width bins, ``choice = choices[min(floor(u k), k - 1)]``.

A float parameter may carry ``size: n`` to stand for ``n`` parameters named
``x0 .. x{n-1}`` (benchmark functions in many dimensions).

``fidelity: {scheduler: sha | asha | hyperband | none, min_epochs, max_epochs, eta, ...}``
makes the study multi-fidelity with epochs as the fidelity (:mod:`vprsearch.fidelity`
has the keys and their checks; :mod:`vprsearch.study.fidelity_loop` the loop); absent, a
run is what it always was.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import VprsearchError
from .yaml_loader import load_yaml

__all__ = [
    "SpaceError",
    "FloatParam",
    "IntParam",
    "CategoricalParam",
    "Param",
    "Space",
    "FORMATS",
]

FORMATS = ("sequence", "vprbench", "utm", "places")
DIRECTIONS = ("minimize", "maximize")

_TOP_KEYS = ("name", "description", "objective", "data", "fixed", "reference", "params", "grid", "fidelity")
# reference.mode: how the full-precision twin's recipe is chosen; absent means "sweep".
REFERENCE_MODES = ("sweep", "same_as_trial", "fixed")
_GRID_KEYS = ("points",)
_FLOAT_KEYS = ("type", "low", "high", "log", "size")
_INT_KEYS = ("type", "low", "high", "log", "step")
_CAT_KEYS = ("type", "choices")
_SIG_DIGITS = 12


class SpaceError(ValueError, VprsearchError):
    """A mistake in a search space: names the file, the key path and what is allowed."""

    def __init__(self, source: str, key: str, message: str):
        self.source, self.key = source, key
        where = f"{source}: {key}: " if key else f"{source}: "
        super().__init__(where + message)


def _round_sig_str(v: float) -> float:
    """Round to 12 significant digits through the string form: the definition."""
    if v == 0.0 or not math.isfinite(v):
        return float(v)
    return float(f"{v:.{_SIG_DIGITS - 1}e}")


# 10^k is exactly representable as a float for 0 <= k <= 22 (5^22 < 2^53).
_POW10 = tuple(10.0**k for k in range(23))
_LOW, _HIGH = 10.0 ** (_SIG_DIGITS - 1), 10.0**_SIG_DIGITS


def _round_sig(v: float) -> float:
    """Round to 12 significant digits (exact round trips, stable JSON).

    Bit-identical to :func:`_round_sig_str` (``float(f"{v:.11e}")``) but without
    building a string: decode runs it once per float parameter per trial. Scale |v|
    by an exact power of ten so its 12 digits sit left of the point, p = |v| 10^k in
    [10^11, 10^12); the float p is within 2^-13 of the exact product (one rounding,
    p < 2^40), so when p is not near a digit-count boundary nor within 10^-3 of a
    tie, the 12-digit integer N the string form would print is known exactly, and
    N / 10^k (or N * 10^-k) — one correctly rounded operation on exact operands —
    is the float nearest to the decimal N 10^-k, i.e. what parsing that string gives.
    Every doubtful case (near a tie, near a power of ten, |k| > 22) takes the string
    path, so the result never differs.
    """
    if v == 0.0 or not math.isfinite(v):
        return float(v)
    a = abs(v)
    k = _SIG_DIGITS - 1 - math.floor(math.log10(a))
    if 0 <= k <= 22:
        p = a * _POW10[k]
    elif -22 <= k < 0:
        p = a / _POW10[-k]
    else:
        return _round_sig_str(v)
    # margins of 1 (far above the 2^-13 error) keep the exponent exact: the true
    # product is inside [10^11, 10^12) whenever p is inside these bounds
    if not _LOW + 1.0 <= p < _HIGH - 1.0:
        return _round_sig_str(v)
    n = math.floor(p)
    frac = p - n  # exact: p < 2^40 has no bits below 2^-13 lost
    if abs(frac - 0.5) < 1e-3:  # too close to a tie (half-even) to decide here
        return _round_sig_str(v)
    if frac > 0.5:
        n += 1
    r = n / _POW10[k] if k >= 0 else n * _POW10[-k]
    return r if v > 0 else -r


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@dataclass(frozen=True)
class FloatParam:
    name: str
    low: float
    high: float
    log: bool = False
    # decode's affine map v = _a + u * _b (in log space when log), set in __post_init__
    _a: float = field(init=False, repr=False, compare=False)
    _b: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # decode's affine map, computed once (the same float expressions it used to
        # evaluate per call): v = a + u b, exponentiated with log: true
        if self.log:
            lo, hi = math.log(self.low), math.log(self.high)
            object.__setattr__(self, "_a", lo)
            object.__setattr__(self, "_b", hi - lo)
        else:
            object.__setattr__(self, "_a", self.low)
            object.__setattr__(self, "_b", self.high - self.low)

    def decode(self, u: float) -> float:
        # comparisons instead of min(max(...)): same results (NaN and -0.0 included),
        # a fraction of the cost; decode runs d times per trial
        u = float(u)
        if u < 0.0:
            u = 0.0
        elif u > 1.0:
            u = 1.0
        v = self._a + u * self._b
        if self.log:
            v = math.exp(v)
        v = _round_sig(v)
        if v < self.low:
            v = self.low
        if v > self.high:
            v = self.high
        return v

    def encode(self, v: float) -> float:
        if self.log:
            lo, hi = math.log(self.low), math.log(self.high)
            u = (math.log(v) - lo) / (hi - lo)
        else:
            u = (v - self.low) / (self.high - self.low)
        return min(max(u, 0.0), 1.0)

    def contains(self, v: Any) -> bool:
        return _is_number(v) and self.low <= v <= self.high

    def grid(self, points: int) -> list:
        if self.log:
            vals = np.geomspace(self.low, self.high, points)
        else:
            vals = np.linspace(self.low, self.high, points)
        return [_round_sig(float(v)) for v in vals]

    def to_dict(self) -> dict:
        return {"type": "float", "low": self.low, "high": self.high, "log": self.log}


@dataclass(frozen=True)
class IntParam:
    name: str
    low: int
    high: int
    log: bool = False
    step: int = 1

    @property
    def n_values(self) -> int:
        return (self.high - self.low) // self.step + 1

    def values(self) -> list[int]:
        return list(range(self.low, self.high + 1, self.step))

    def decode(self, u: float) -> int:
        u = min(max(float(u), 0.0), 1.0)
        if self.log:
            lo, hi = math.log(self.low - 0.5), math.log(self.high + 0.5)
            v = int(round(math.exp(lo + u * (hi - lo))))
            return min(max(v, self.low), self.high)
        i = min(int(math.floor(u * self.n_values)), self.n_values - 1)
        return self.low + i * self.step

    def encode(self, v: int) -> float:
        if self.log:
            # Centre (in log space) of the interval that rounds to v.
            lo, hi = math.log(self.low - 0.5), math.log(self.high + 0.5)
            a = math.log(max(v - 0.5, self.low - 0.5))
            b = math.log(min(v + 0.5, self.high + 0.5))
            return ((a + b) / 2 - lo) / (hi - lo)
        i = (int(v) - self.low) // self.step
        return (i + 0.5) / self.n_values

    def contains(self, v: Any) -> bool:
        return bool(
            isinstance(v, (int, np.integer))
            and not isinstance(v, bool)
            and self.low <= v <= self.high
            and (v - self.low) % self.step == 0
        )

    def grid(self, points: int) -> list:
        vals = self.values()
        if len(vals) <= points:
            return vals
        if self.log:
            near = np.unique(np.round(np.geomspace(self.low, self.high, points)).astype(int))
            picked = [int(self.decode(self.encode(int(p)))) for p in near]
            return sorted(set(picked))
        idx = np.unique(np.round(np.linspace(0, len(vals) - 1, points)).astype(int))
        return [vals[i] for i in idx]

    def to_dict(self) -> dict:
        d = {"type": "int", "low": self.low, "high": self.high, "log": self.log}
        if self.step != 1:
            d["step"] = self.step
        return d


@dataclass(frozen=True)
class CategoricalParam:
    name: str
    choices: tuple

    def decode(self, u: float) -> Any:
        u = min(max(float(u), 0.0), 1.0)
        k = len(self.choices)
        return self.choices[min(int(math.floor(u * k)), k - 1)]

    def index(self, v: Any) -> int:
        for i, c in enumerate(self.choices):
            if type(c) is type(v) and c == v:
                return i
        for i, c in enumerate(self.choices):  # 64 vs 64.0 from JSON
            if _is_number(c) and _is_number(v) and c == v:
                return i
        raise KeyError(v)

    def encode(self, v: Any) -> float:
        return (self.index(v) + 0.5) / len(self.choices)

    def contains(self, v: Any) -> bool:
        try:
            self.index(v)
            return True
        except KeyError:
            return False

    def grid(self, points: int) -> list:
        k = len(self.choices)
        if k <= points:
            return list(self.choices)
        idx = np.unique(np.round(np.linspace(0, k - 1, points)).astype(int))
        return [self.choices[i] for i in idx]

    def to_dict(self) -> dict:
        return {"type": "categorical", "choices": list(self.choices)}


Param = FloatParam | IntParam | CategoricalParam


class Space:
    """A validated search space. Build with :meth:`from_yaml` or :meth:`from_dict`."""

    def __init__(
        self,
        *,
        name: str,
        params: list[Param],
        objective: dict,
        data: dict,
        fixed: dict,
        reference: dict,
        grid_points: int,
        description: str = "",
        source: str = "<dict>",
        fidelity: Any = None,
    ):
        self.name = name
        self.params = params
        self.objective = objective
        self.data = data
        self.fixed = fixed
        self.reference = reference
        self.grid_points = grid_points
        self.description = description
        self.source = source
        self.fidelity = fidelity  # a vprsearch.fidelity.FidelitySpec, or None
        self._by_name = {p.name: p for p in params}

    # ---------------------------------------------------------------- loading
    @classmethod
    def from_yaml(cls, path: str | Path) -> Space:
        """Load a space file: UTF-8 YAML read with ``vprsearch.yaml_loader`` (safe tags only,
        duplicate keys refused, aliases capped), then validated by :meth:`from_dict`.
        Every problem is one :class:`SpaceError` line naming the file (and the line)."""
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise SpaceError(
                source, "", "no such file (a search space is a YAML file, e.g. search_spaces/forestsnet.yaml)"
            )
        try:
            blob = path.read_bytes()
        except OSError as e:
            raise SpaceError(source, "", f"cannot read the file ({e.strerror or e})") from None
        try:
            text = blob.decode("utf-8")
        except UnicodeDecodeError as e:
            raise SpaceError(
                source,
                "",
                f"not UTF-8 text (byte 0x{blob[e.start]:02x} at offset {e.start}); save the space file as UTF-8",
            ) from None
        try:
            raw = load_yaml(text)
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            line = f" at line {mark.line + 1}" if mark is not None else ""
            problem = " ".join(str(getattr(e, "problem", None) or e).split())  # one line
            raise SpaceError(source, "", f"not valid YAML{line}: {problem}") from None
        return cls.from_dict(raw, source=source)

    @classmethod
    def from_dict(cls, raw: Any, source: str = "<dict>") -> Space:
        if not isinstance(raw, dict):
            raise SpaceError(source, "", f"a space is a mapping with keys {list(_TOP_KEYS)}, got {type(raw).__name__}")
        raw = copy.deepcopy(raw)
        _check_keys(source, "", raw, _TOP_KEYS)
        name = raw.get("name", Path(source).stem if source != "<dict>" else "space")
        if not isinstance(name, str) or not name or any(c in name for c in "/\\ "):
            raise SpaceError(source, "name", f"must be a non-empty string without '/', '\\' or spaces, got {name!r}")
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
        fixed = _mapping(source, "fixed", raw.get("fixed", {}))
        for k in fixed:
            if k in {p.name for p in params}:
                raise SpaceError(
                    source, f"fixed.{k}", "is also in params: a setting is either fixed or searched, not both"
                )
        reference = _mapping(source, "reference", raw.get("reference", {}))
        if reference:
            keys = reference.get("keys", ["depth"])
            if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
                raise SpaceError(source, "reference.keys", f"must be a list of parameter names, got {keys!r}")
            known = {p.name for p in params} | set(fixed)
            for k in keys:
                if k not in known:
                    raise SpaceError(
                        source,
                        "reference.keys",
                        f"{k!r} is neither a param nor a fixed setting; known: {sorted(known)}",
                    )
            reference["keys"] = keys
            _check_reference_mode(source, reference)
        grid = _mapping(source, "grid", raw.get("grid", {}))
        _check_keys(source, "grid", grid, _GRID_KEYS)
        points = grid.get("points", 3)
        if not isinstance(points, int) or isinstance(points, bool) or points < 1:
            raise SpaceError(source, "grid.points", f"must be an integer >= 1, got {points!r}")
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
        return cls(
            name=name,
            params=params,
            objective=objective,
            data=data,
            fixed=fixed,
            reference=reference,
            grid_points=points,
            description=description,
            source=source,
            fidelity=fidelity,
        )

    # ------------------------------------------------------------ properties
    @property
    def dim(self) -> int:
        return len(self.params)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.params]

    @property
    def direction(self) -> str:
        return self.objective["direction"]

    def __getitem__(self, name: str) -> Param:
        return self._by_name[name]

    # --------------------------------------------------------- cube mapping
    def decode(self, u: np.ndarray | list[float]) -> dict[str, Any]:
        """Unit-cube point ``u`` [d] -> parameter dict (values clipped into range)."""
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape[0] != self.dim:
            raise ValueError(f"space {self.name!r} has {self.dim} dimensions, got a point with {u.shape[0]}")
        # tolist(): Python floats, several times cheaper to work on than numpy scalars
        return {p.name: p.decode(ui) for p, ui in zip(self.params, u.tolist())}

    def encode(self, values: dict[str, Any]) -> np.ndarray:
        """Parameter dict -> unit-cube point [d]; unknown or missing names are errors."""
        missing = [n for n in self.names if n not in values]
        extra = [n for n in values if n not in self._by_name]
        if missing or extra:
            raise ValueError(f"space {self.name!r}: missing parameters {missing}, unknown parameters {extra}")
        out = np.empty(self.dim)
        for i, p in enumerate(self.params):
            v = values[p.name]
            if not p.contains(v):
                raise ValueError(f"space {self.name!r}: {p.name}={v!r} is outside {p.to_dict()}")
            out[i] = p.encode(v)
        return out

    def grid_levels(self) -> list[list]:
        """Grid levels per parameter, in parameter order."""
        return [p.grid(self.grid_points) for p in self.params]

    @property
    def grid_size(self) -> int:
        return int(np.prod([len(g) for g in self.grid_levels()], dtype=object))

    def config(self, params: dict[str, Any]) -> dict[str, Any]:
        """Fixed settings overlaid with searched parameters: what a trial runs."""
        out = dict(self.fixed)
        out.update(params)
        return out

    # -------------------------------------------------------------- identity
    def to_dict(self) -> dict:
        """The resolved space (defaults filled in), as written to ``space.yaml``."""
        d = {
            "name": self.name,
            "objective": dict(self.objective),
            "data": copy.deepcopy(self.data),
            "fixed": copy.deepcopy(self.fixed),
            "params": {p.name: p.to_dict() for p in self.params},
            "grid": {"points": self.grid_points},
        }
        if self.reference:
            d["reference"] = copy.deepcopy(self.reference)
        if self.description:
            d["description"] = self.description
        if self.fidelity is not None:  # absent stays absent: older fingerprints unchanged
            d["fidelity"] = self.fidelity.to_dict()
        return d

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def fingerprint(self) -> str:
        """sha256 (first 16 hex digits) of the canonical JSON of the resolved content.

        The description is left out: it does not change what a trial runs. The
        parameter order is in: it fixes which unit-cube dimension is which parameter,
        so two spaces with the same parameters in another order are different spaces
        to an optimizer (its saved state would decode into the wrong parameters).
        """
        d = self.to_dict()
        d.pop("description", None)
        d["param_order"] = self.names  # sort_keys below would otherwise hide the order
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def differences(self, other: Space) -> list[str]:
        """Human-readable list of what differs from ``other`` (used to refuse resumes)."""
        a, b = _flatten(self.to_dict()), _flatten(other.to_dict())
        a.pop("description", None)
        b.pop("description", None)
        out = []
        for k in sorted(set(a) | set(b)):
            if a.get(k, "<absent>") != b.get(k, "<absent>"):
                out.append(f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}")
        if not out and self.names != other.names:
            out.append(f"parameter order: {self.names} -> {other.names}")
        return out

    def reordered(self, names: list[str]) -> Space:
        """This space with its parameters in the order ``names`` (the same set of names)."""
        if sorted(names) != sorted(self.names):
            raise ValueError(
                f"space {self.name!r}: cannot reorder parameters {self.names} as {list(names)} (not the same names)"
            )
        params = [self._by_name[n] for n in names]
        return Space(
            name=self.name,
            params=params,
            objective=dict(self.objective),
            data=copy.deepcopy(self.data),
            fixed=copy.deepcopy(self.fixed),
            reference=copy.deepcopy(self.reference),
            grid_points=self.grid_points,
            description=self.description,
            source=self.source,
            fidelity=self.fidelity,
        )

    def __repr__(self) -> str:
        return f"Space({self.name!r}, dim={self.dim}, objective={self.objective})"


# ------------------------------------------------------------------ parsing
def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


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
            raise SpaceError(source, f"{key}.{b}", f"must be {kind}, got {v!r}")
    low, high = spec["low"], spec["high"]
    if low >= high:
        raise SpaceError(source, f"{key}.low", f"low must be < high, got low={low!r} high={high!r}")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise SpaceError(source, f"{key}.log", f"must be true or false, got {log!r}")
    if log and low <= 0:
        raise SpaceError(source, f"{key}.low", f"log: true needs low > 0, got {low!r}")
    return low, high, log


def _parse_float(source: str, key: str, name: str, spec: dict) -> list[FloatParam]:
    _check_keys(source, key, spec, _FLOAT_KEYS)
    low, high, log = _bounds(source, key, spec, integer=False)
    size = spec.get("size")
    if size is None:
        return [FloatParam(name, float(low), float(high), log)]
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise SpaceError(source, f"{key}.size", f"must be an integer >= 1, got {size!r}")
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
    registry's (:mod:`vprsearch.objectives.registry`); a block naming none is a custom
    objective for ``Study(space, objective=callable)``. The direction is checked here.
    """
    from .objectives.registry import (
        ObjectiveSpecError,
        check_objective,
        objective_keys,
        objective_kinds,
    )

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
    :mod:`vprsearch.fidelity`), or None; ``epochs`` cannot be searched alongside it."""
    from .fidelity import FidelityError, parse_fidelity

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
        if fmt not in FORMATS:
            raise SpaceError(
                source, "data.format", f"must be one of {list(FORMATS)} when data.path is given, got {fmt!r}"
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


# Names that lived here before the objective registry, kept for old imports.
_DEPRECATED = {
    "MODELS": "vprsearch.objectives.registry.model_names()",
    "SCORES": "vprsearch.objectives.builtin_names.SCORES",
    "BCR_FLOORS": "vprsearch.objectives.builtin_names.BCR_FLOORS",
    "FUNCTION_VARIANTS": "vprsearch.objectives.builtin_names.FUNCTION_VARIANTS",
}


def __getattr__(name: str) -> Any:
    """``MODELS``, ``SCORES``, ... (deprecated): the objective registry's, with a warning."""
    if name not in _DEPRECATED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import warnings

    warnings.warn(f"vprsearch.space.{name} is deprecated; use {_DEPRECATED[name]}", DeprecationWarning, stacklevel=2)
    from .objectives import builtin_names
    from .objectives.registry import model_names

    return model_names() if name == "MODELS" else getattr(builtin_names, name)
