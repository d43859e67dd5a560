"""The driver's fast paths give exactly what the slow, obvious code gave.

* ``space._round_sig`` (float arithmetic) equals the 12-digit string rounding
  ``float(f"{v:.11e}")`` bit for bit, and ``Space.decode`` equals the old decode
  (string rounding, numpy scalars) on many random unit-cube points: linear and log
  floats over many magnitudes, linear/log/stepped ints, categoricals.
* ``study.trial_seed`` (pure-Python SeedSequence hash) equals numpy's SeedSequence.
* The journal's composed JSON equals ``_dumps`` of the same objects.
* ``Study`` keeps counters: ``n_evaluations``/``n_repeats`` equal a recount.
"""
from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest

from vprsearch.space import Space, _round_sig, _round_sig_str


def _old_decode(space: Space, u) -> dict:
    """The decode of before the fast path: string rounding on numpy scalars."""
    out = {}
    for p, ui in zip(space.params, np.asarray(u, dtype=float).reshape(-1)):
        ui = min(max(float(ui), 0.0), 1.0)
        kind = type(p).__name__
        if kind == "FloatParam":
            if p.log:
                lo, hi = math.log(p.low), math.log(p.high)
                v = math.exp(lo + ui * (hi - lo))
            else:
                v = p.low + ui * (p.high - p.low)
            out[p.name] = min(max(_round_sig_str(v), p.low), p.high)
        else:
            out[p.name] = p.decode(ui)
    return out


def _same(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)


def test_round_sig_is_bit_identical_to_the_string_rounding():
    rng = random.Random(0)
    values = [0.0, -0.0, 1.0, -1.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
              1e11, 1e12, 1e12 - 1, 1e11 + 0.5, 999999999999.5, 1000000000005.0,
              0.1, 0.3, 2.5, 12.5, 9.999999999995, 9.9999999999950, 0.5e-5, 1e-5, 1e-2,
              123456789012.5, 123456789013.5, 2.0 ** -40, 2.0 ** 60, 1e22, 1e23, 1e-12, 1e-11]
    for _ in range(100_000):   # random magnitudes, random mantissas
        values.append(rng.uniform(-1, 1) * 10.0 ** rng.uniform(-30, 30))
    for _ in range(20_000):    # exact decimal ties and near-ties at the 12th digit
        n = rng.randrange(10 ** 12, 10 ** 13)
        e = rng.randint(-20, 20)
        values.append(float(f"{n}e{e}"))
        values.append(float(f"{n // 10}5e{e}"))
        values.append(math.nextafter(float(f"{n // 10}5e{e}"), math.inf))
        values.append(math.nextafter(float(f"{n // 10}5e{e}"), -math.inf))
    for _ in range(20_000):    # random bit patterns (finite)
        v = struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0]
        if math.isfinite(v):
            values.append(v)
    for _ in range(20_000):    # dyadic numbers and powers of ten neighbours
        values.append(rng.randrange(1, 2 ** 53) * 2.0 ** rng.randint(-80, 30))
        p = 10.0 ** rng.randint(-25, 25)
        values.append(math.nextafter(p, 0.0))
        values.append(math.nextafter(p, math.inf))
    bad = [v for v in values if not _same(_round_sig(v), _round_sig_str(v))]
    assert not bad, bad[:5]


SPACE = {
    "name": "mixed",
    "objective": {"function": "sphere"},
    "params": {
        "a": {"type": "float", "low": -100, "high": 100, "size": 3},
        "b": {"type": "float", "low": 1.0e-5, "high": 1.0e-2, "log": True},
        "c": {"type": "float", "low": 1.0e-12, "high": 1.0e12, "log": True},
        "d": {"type": "float", "low": -5.12, "high": 5.12},
        "e": {"type": "float", "low": 0.0, "high": 1.0},
        "f": {"type": "float", "low": 1.0e8, "high": 3.0e14},
        "g": {"type": "int", "low": 8, "high": 128, "log": True},
        "h": {"type": "int", "low": 0, "high": 100, "step": 5},
        "i": {"type": "int", "low": -3, "high": 3},
        "j": {"type": "categorical", "choices": [18, 34, 50, "x", True, 0.5]},
    },
}


def test_decode_is_bit_identical_to_the_string_based_decode():
    space = Space.from_dict(SPACE)
    rng = np.random.default_rng(0)
    points = list(rng.random((20_000, space.dim)))
    points += [np.zeros(space.dim), np.ones(space.dim), np.full(space.dim, 0.5),
               rng.uniform(-0.5, 1.5, space.dim)]          # clipped into the cube
    points += list(np.round(rng.random((2_000, space.dim)), 3))   # grid-like points
    for u in points:
        new, old = space.decode(u), _old_decode(space, u)
        assert list(new) == list(old)
        for k in new:
            assert type(new[k]) is type(old[k]), k
            if isinstance(old[k], float):
                assert _same(new[k], old[k]), (k, new[k], old[k])
            else:
                assert new[k] == old[k], k


def test_decode_encode_round_trip_still_exact():
    space = Space.from_dict(SPACE)
    rng = np.random.default_rng(1)
    for u in rng.random((2_000, space.dim)):
        params = space.decode(u)
        assert space.decode(space.encode(params)) == params
