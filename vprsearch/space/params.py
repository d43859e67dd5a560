"""The three parameter types of a search space and the unit-cube map of each.

* float: ``v = low + u (high - low)``, or ``v = exp(log low + u (log high - log low))``
  with ``log: true``; decoded floats are rounded to 12 significant digits so that
  ``decode(encode(v)) == v`` exactly and configurations compare equal in JSON.
* int: the ``n = (high - low) / step + 1`` values each own an interval of width
  ``1/n`` (every int equally reachable); with ``log: true`` the cube maps to
  ``[log(low - 1/2), log(high + 1/2)]`` and rounds, so every int stays reachable.
* categorical: ``k`` equal-width bins, ``choice = choices[min(floor(u k), k - 1)]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["CategoricalParam", "FloatParam", "IntParam", "Param", "decode_floats"]

_SIG_DIGITS = 12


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
    if a < _HIGH and a == math.floor(a):  # at most 12 digits, all before the point: exact already
        return float(v)  # (a box's bounds and the points clipped onto them are often such)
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


_POW10_ARRAY = np.array(_POW10)


def _round_sig_array(v: np.ndarray) -> np.ndarray:
    """:func:`_round_sig` of every entry of a float array, bit for bit, in numpy blocks.

    The same scaled-integer rounding, entry-wise: the entries whose fast path is in
    doubt (near a tie or a power of ten, |k| > 22, zero, non-finite) are sent through
    the scalar :func:`_round_sig`, so each result is the one the scalar gives. Should
    ``np.log10`` be off by one digit where ``math.log10`` is not, the scaled value
    falls outside [10^11, 10^12) and that entry takes the scalar path too. Pays from
    a dozen points on (numpy's per-call cost); decode of one point stays scalar.
    """
    v = np.asarray(v, dtype=float)
    a = np.abs(v)
    with np.errstate(all="ignore"):
        k = (_SIG_DIGITS - 1) - np.floor(np.log10(a))
        ok = np.abs(k) <= 22  # False for 0 (k = inf) and for NaN / inf
        ki = np.where(ok, k, 0.0).astype(np.intp)
        pos = ki >= 0
        scale = _POW10_ARRAY[np.abs(ki)]
        p = np.where(pos, a * scale, a / scale)
        ok &= (p >= _LOW + 1.0) & (p < _HIGH - 1.0)
        n = np.floor(p)
        frac = p - n
        ok &= np.abs(frac - 0.5) >= 1e-3
        n += frac > 0.5
        r = np.where(pos, n / scale, n * scale)
        r = np.where(v > 0, r, -r)
        whole = (a < _HIGH) & (np.floor(a) == a)  # zeros too: at most 12 digits, exact already
        r = np.where(whole, v, r)
        ok |= whole
    if not ok.all():
        bad = np.nonzero(~ok)  # indices, whatever the memory order (a reshape may copy)
        r[bad] = [_round_sig(x) for x in v[bad].tolist()]
    return r


def float_block_constants(params: list[FloatParam]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """What :func:`decode_floats` needs of ``params``: the maps' ``a`` and ``b``, the
    bounds [k] each, and which columns are log ones (a space works them out once)."""
    a = np.array([p._a for p in params])
    b = np.array([p._b for p in params])
    low = np.array([p.low for p in params])
    high = np.array([p.high for p in params])
    return a, b, low, high, [j for j, p in enumerate(params) if p.log]


def decode_floats(u: np.ndarray, params: list[FloatParam], consts: tuple | None = None) -> np.ndarray:
    """:meth:`FloatParam.decode` of column ``j`` of ``u`` [m, k] by ``params[j]``, bit for bit.

    ``consts``: :func:`float_block_constants` of ``params``, when the caller keeps them.

    The clip of u, the affine map and the clip into [low, high] are the scalar's own
    float operations on arrays (NaN kept, -0.0 kept); ``exp`` of the log columns is
    ``math.exp`` entry by entry, as numpy's may differ from it in the last bit.
    """
    a, b, low, high, logs = float_block_constants(params) if consts is None else consts
    u = np.where(u < 0.0, 0.0, np.where(u > 1.0, 1.0, u))
    v = a + u * b
    if logs:
        v[:, logs] = np.array([[math.exp(x) for x in row] for row in v[:, logs].tolist()]).reshape(v.shape[0], -1)
    v = _round_sig_array(v)
    v = np.where(v < low, low, v)
    return np.where(v > high, high, v)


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
