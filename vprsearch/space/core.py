"""Search spaces: parameter types, YAML loading with clear errors, the unit cube.

A space file (UTF-8 YAML, read with the strict safe loader of ``vprsearch.space.yaml_loader``:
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
makes the study multi-fidelity with epochs as the fidelity (:mod:`vprsearch.fidelity.schedulers`
has the keys and their checks; :mod:`vprsearch.study.fidelity_loop` the loop); absent, a
run is what it always was.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .file import parse_space, read_space_file
from .params import FloatParam, Param, _round_sig, decode_floats, float_block_constants

__all__ = ["Space"]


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
        self.fidelity = fidelity  # a vprsearch.fidelity.schedulers.FidelitySpec, or None
        self._by_name = {p.name: p for p in params}

    # ---------------------------------------------------------------- loading
    @classmethod
    def from_yaml(cls, path: str | Path) -> Space:
        """Load a space file: UTF-8 YAML read with ``vprsearch.space.yaml_loader`` (safe tags only,
        duplicate keys refused, aliases capped), then validated by :meth:`from_dict`.
        Every problem is one :class:`SpaceError` line naming the file (and the line)."""
        raw, source = read_space_file(path)
        return cls.from_dict(raw, source=source)

    @classmethod
    def from_dict(cls, raw: Any, source: str = "<dict>") -> Space:
        """A space from its mapping, checked by :func:`vprsearch.space.file.parse_space`."""
        return cls(**parse_space(raw, source))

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
        out: dict[str, Any] = {}
        for (p, f), ui in zip(self._point_plan(), u.tolist()):
            if f is None:
                out[p.name] = p.decode(ui)
                continue
            # FloatParam.decode inlined (its float operations, in its order): d times per trial
            a, b, lo, hi, log = f
            if ui < 0.0:
                ui = 0.0
            elif ui > 1.0:
                ui = 1.0
            v = a + ui * b
            if log:
                v = math.exp(v)
            v = _round_sig(v)
            if v < lo:
                v = lo
            if v > hi:
                v = hi
            out[p.name] = v
        return out

    def _point_plan(self) -> list[tuple[Param, tuple | None]]:
        """Per parameter, the (a, b, low, high, log) of a float one for decode's inlined
        map (None: its own decode), worked out once per parameter list."""
        plan = self.__dict__.get("_decode_point_plan")
        if plan is None or plan[0] is not self.params or len(plan[1]) != len(self.params):
            rows: list[tuple[Param, tuple | None]] = [
                (p, (p._a, p._b, p.low, p.high, p.log) if isinstance(p, FloatParam) else None) for p in self.params
            ]
            plan = self._decode_point_plan = (self.params, rows)
        return plan[1]

    def decode_block(self, u: np.ndarray) -> list[dict[str, Any]]:
        """Unit-cube points ``u`` [m, d] -> their parameter dicts: ``[decode(r) for r in u]``,
        bit for bit, with the float parameters decoded in numpy blocks
        (:func:`~vprsearch.params.decode_floats`); int and categorical ones as in decode."""
        u = np.asarray(u, dtype=float)
        if u.ndim != 2 or u.shape[1] != self.dim:
            raise ValueError(f"space {self.name!r} has {self.dim} dimensions, got points of shape {u.shape}")
        floats, others = self._block_plan()
        cols: list[list[Any]] = [[]] * self.dim
        if floats:
            idx, params, consts = self._float_block()
            block = decode_floats(u if len(idx) == self.dim else u[:, idx], params, consts).T.tolist()
            for j, col in zip(idx, block):
                cols[j] = col
        for j, p in others:
            cols[j] = [p.decode(v) for v in u[:, j].tolist()]
        names = self.names
        return [dict(zip(names, vals)) for vals in zip(*cols)]

    def _float_block(self) -> tuple[list[int], list[FloatParam], tuple]:
        """decode_block's float columns, their params and :func:`float_block_constants`,
        worked out once per parameter list (numpy arrays of the bounds and maps: making
        them per block cost more than decoding a small block)."""
        floats = self._block_plan()[0]
        cached = self.__dict__.get("_float_block_cache")
        if cached is None or cached[0] is not floats:
            params = [p for _, p in floats]
            cached = self._float_block_cache = (floats, [j for j, _ in floats], params, float_block_constants(params))
        return cached[1], cached[2], cached[3]

    def _block_plan(self) -> tuple[list[tuple[int, FloatParam]], list[tuple[int, Param]]]:
        """Which columns decode_block does in blocks (floats with float bounds) and which
        one by one; worked out once per space (a FloatParam built with int bounds clips
        to those ints, so it keeps the scalar path)."""
        plan = self.__dict__.get("_decode_plan")
        if plan is None or plan[0] is not self.params or len(plan[1]) + len(plan[2]) != len(self.params):
            floats: list[tuple[int, FloatParam]] = []
            others: list[tuple[int, Param]] = []
            for j, p in enumerate(self.params):
                if isinstance(p, FloatParam) and type(p.low) is float and type(p.high) is float:
                    floats.append((j, p))
                else:
                    others.append((j, p))
            plan = self._decode_plan = (self.params, floats, others)
        return plan[1], plan[2]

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


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


# Names that lived here before the objective registry, kept for old imports.
