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
    values = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        5e-324,
        2.2250738585072014e-308,
        1.7976931348623157e308,
        1e11,
        1e12,
        1e12 - 1,
        1e11 + 0.5,
        999999999999.5,
        1000000000005.0,
        0.1,
        0.3,
        2.5,
        12.5,
        9.999999999995,
        9.9999999999950,
        0.5e-5,
        1e-5,
        1e-2,
        123456789012.5,
        123456789013.5,
        2.0**-40,
        2.0**60,
        1e22,
        1e23,
        1e-12,
        1e-11,
    ]
    for _ in range(100_000):  # random magnitudes, random mantissas
        values.append(rng.uniform(-1, 1) * 10.0 ** rng.uniform(-30, 30))
    for _ in range(20_000):  # exact decimal ties and near-ties at the 12th digit
        n = rng.randrange(10**12, 10**13)
        e = rng.randint(-20, 20)
        values.append(float(f"{n}e{e}"))
        values.append(float(f"{n // 10}5e{e}"))
        values.append(math.nextafter(float(f"{n // 10}5e{e}"), math.inf))
        values.append(math.nextafter(float(f"{n // 10}5e{e}"), -math.inf))
    for _ in range(20_000):  # random bit patterns (finite)
        v = struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0]
        if math.isfinite(v):
            values.append(v)
    for _ in range(20_000):  # dyadic numbers and powers of ten neighbours
        values.append(rng.randrange(1, 2**53) * 2.0 ** rng.randint(-80, 30))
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
    points += [
        np.zeros(space.dim),
        np.ones(space.dim),
        np.full(space.dim, 0.5),
        rng.uniform(-0.5, 1.5, space.dim),
    ]  # clipped into the cube
    points += list(np.round(rng.random((2_000, space.dim)), 3))  # grid-like points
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


def test_trial_seed_equals_numpys_seed_sequence():
    from vprsearch.study import trial_seed

    def ref(s: int, n: int) -> int:
        return int(np.random.SeedSequence([s, 1, n]).generate_state(1, dtype=np.uint32)[0] >> 1)

    rng = random.Random(0)
    cases = [(0, 0), (0, 1), (7, 3), (2**32 - 1, 2**32 - 1), (2**32, 5), (5, 2**32), (2**40 + 3, 2**33 + 1)]
    cases += [(rng.randrange(2**32), rng.randrange(2**32)) for _ in range(5_000)]
    cases += [(s, n) for s in range(4) for n in range(1_000)]
    assert [trial_seed(s, n) for s, n in cases] == [ref(s, n) for s, n in cases]


def test_record_ask_writes_what_dumps_writes(tmp_path):
    import sqlite3

    from vprsearch.journal import Journal, _dumps
    from vprsearch.optimizers.base import Candidate

    cands = [
        Candidate(np.array([0.1, 1 / 3, 0.0]), {"a": 0.1, "b": 2, "c": "x"}, 4, {"batch": 1, "slot": 0}),
        Candidate(np.array([0.5]), {"z": True}, 0, {}),
    ]
    with Journal(tmp_path / "j.sqlite", create=True) as j:
        for c in cands:
            j.record_ask(c.id, c.to_dict(), "k", 1)
        j.record_ask(9, {"params": {"x": 1}, "x": [0.5]}, "k", 7)  # not a Candidate dict
    db = sqlite3.connect(tmp_path / "j.sqlite")
    rows = db.execute("SELECT params, x, candidate FROM trials ORDER BY number").fetchall()
    events = [r[0] for r in db.execute("SELECT payload FROM events WHERE kind='ask' ORDER BY id")]
    want = [c.to_dict() for c in sorted(cands, key=lambda c: c.id)] + [{"params": {"x": 1}, "x": [0.5]}]
    assert rows == [(_dumps(d["params"]), _dumps(d["x"]), _dumps(d)) for d in want]
    assert sorted(events) == sorted(_dumps({"params": d["params"]}) for d in [c.to_dict() for c in cands] + [want[-1]])


def test_counters_equal_a_recount_and_fingerprint_survives_the_round_trip(tmp_path):
    from vprsearch.study import Study

    space = Space.from_dict(
        {
            "name": "s",
            "objective": {"function": "sphere"},
            "params": {"x": {"type": "int", "low": 0, "high": 3}, "y": {"type": "categorical", "choices": [1, 2]}},
        }
    )
    assert Space.from_dict(space.to_dict()).fingerprint() == space.fingerprint()
    study = Study(
        space,
        optimizer="random",
        budget=6,
        seed=3,
        run_dir=tmp_path / "run",
        objective=lambda p: float(p["x"] + p["y"]),
        plots=False,
    )
    study.run()
    trials = list(study.trials.values())
    assert study.n_evaluations == sum(t.repeat_of is None for t in trials) == 6
    assert study.n_repeats == sum(t.repeat_of is not None for t in trials) > 0
