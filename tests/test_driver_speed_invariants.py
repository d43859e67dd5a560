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

from vprsearch.journal.files import FINISH_KEYS
from vprsearch.space.core import Space
from vprsearch.space.params import _round_sig, _round_sig_str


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
    for _ in range(20_000):  # whole numbers of 1 to 16 digits (12 and fewer are exact already)
        values.append(float(rng.randrange(-(10 ** rng.randint(1, 16)), 10 ** rng.randint(1, 16))))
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

    from vprsearch.journal import Journal
    from vprsearch.journal.codec import dumps as _dumps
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


def test_trial_seed_table_equals_trial_seed_in_blocks_and_at_the_edges():
    from vprsearch.study import trial_seed
    from vprsearch.study.seeds import TrialSeeds

    for run_seed in (0, 7, 2**32 - 1, 2**32 + 5):
        table = TrialSeeds(run_seed, block=64, keep=2)
        numbers = list(range(300)) + [5, 0, 299, 2**32 - 70, 2**32 - 1, 2**32, 2**33 + 3]
        assert [table(n) for n in numbers] == [trial_seed(run_seed, n) for n in numbers]
        assert len(table._blocks) <= 2


def test_dedup_key_is_equal_exactly_when_config_key_is():
    from vprsearch.study.seeds import config_key, dedup_key

    rng = random.Random(1)
    values = [0, 1, 1.0, True, False, 0.0, -0.0, None, "1", "a", 2.5, 1e-300, [1], np.float64(1.0)]
    dicts = [{"a": rng.choice(values), "b": rng.choice(values)} for _ in range(3000)]
    for d, e in zip(dicts, dicts[1:] + dicts[:1]):
        assert (dedup_key(d) == dedup_key(e)) == (config_key(d) == config_key(e)), (d, e)
        hash(dedup_key(d))  # a dict key, whatever the values
    pairs = [{"a": u, "b": v} for u in values for v in values]  # every pair of every pair
    for d in pairs:
        for e in pairs:
            assert (dedup_key(d) == dedup_key(e)) == (config_key(d) == config_key(e)), (d, e)


def _journal_dump(path) -> tuple[list, list]:
    import sqlite3

    db = sqlite3.connect(path)
    try:
        trials = db.execute(
            "SELECT number, params, x, candidate, config_key, seed, status, value, loss, metrics, seconds,"
            " repeat_of, retry_of, attempts, reason, worker FROM trials ORDER BY number"
        ).fetchall()
        events = db.execute("SELECT kind, trial, payload FROM events ORDER BY id").fetchall()
    finally:
        db.close()
    return trials, events


def test_a_batch_held_in_memory_writes_what_record_by_record_writes(tmp_path):
    """Trials asked, started and finished in one batch, one finished in a later batch
    (its row committed before), a retry and a repeat: the same rows and events."""
    from vprsearch.journal import Journal
    from vprsearch.optimizers.base import Candidate

    def records(j: Journal, batched: bool) -> None:
        j.batch(batched)
        for n in range(4):
            c = Candidate(np.array([n / 4, 0.5]), {"a": n / 4, "b": "x"}, n, {"batch": 0, "slot": n})
            j.record_ask(n, c.to_dict(), f"k{n}", 10 + n)
            j.record_start(n, worker="w1")
        for n in (0, 1):
            fields = {"number": n, "status": "ok", "value": 1.5 * n, "loss": -1.5 * n, "metrics": {"m": [1, 2]}}
            j.record_finish({**fields, "seconds": 0.1, "worker": "w1"}, None, n + 1)
        j.record_state(2, {"opt": [1, 2, 3]})
        j.flush()
        j.record_start(2, worker="w2", retry=True)  # a row committed in the batch before
        j.record_finish({"number": 2, "status": "failed", "reason": "boom", "metrics": {}}, None, 3)
        j.record_finish({"number": 3, "status": "ok", "value": 0.0, "loss": 0.0, "repeat_of": 0}, None, 4)
        j.log("note", {"x": 1})
        j.batch(False)

    for name, batched in (("plain", False), ("batched", True)):
        with Journal(tmp_path / f"{name}.sqlite", create=True) as j:
            records(j, batched)
            assert j.latest_state() == (2, {"opt": [1, 2, 3]})
    assert _journal_dump(tmp_path / "plain.sqlite") == _journal_dump(tmp_path / "batched.sqlite")


def test_a_batch_reads_its_own_pending_records(tmp_path):
    from vprsearch.journal import Journal

    with Journal(tmp_path / "j.sqlite", create=True) as j:
        j.batch(True)
        j.record_ask(0, {"params": {"a": 1}, "x": [0.5]}, "k", 3)
        j.record_start(0, worker="w")
        assert [(t["number"], t["status"], t["attempts"]) for t in j.trials()] == [(0, "running", 1)]
        j.record_finish({"number": 0, "status": "ok", "value": 2.0, "loss": -2.0}, None, 1)
        assert j.trials()[0]["value"] == 2.0
        j.batch(False)


def test_an_update_of_a_missing_committed_row_is_a_journal_error_and_rolls_back(tmp_path):
    import pytest

    from vprsearch.journal import Journal, JournalError

    with Journal(tmp_path / "j.sqlite", create=True) as j:
        j.batch(True)
        j.record_ask(0, {"params": {"a": 1}, "x": [0.5]}, "k", 3)
        j.record_finish({"number": 7, "status": "ok", "value": 1.0, "loss": -1.0}, None, 1)
        with pytest.raises(JournalError, match="updating trial 7 updated 0 rows"):
            j.flush()
        assert j.trials() == []  # the whole batch rolled back: nothing half-written


def _committed_ok(path) -> int:
    import sqlite3

    db = sqlite3.connect(path, timeout=5)
    try:
        return db.execute("SELECT COUNT(*) FROM trials WHERE status='ok'").fetchone()[0]
    finally:
        db.close()


def test_a_trial_that_is_not_cheap_is_committed_before_the_next_one_runs(tmp_path):
    """The group commit defers only trials under COMMIT_CHEAP_SECONDS: with a 20 ms
    objective, every trial sees all the trials before it committed (read by another
    connection, as a resume after a kill would read them)."""
    import time

    from vprsearch.study import Study
    from vprsearch.study.loop import COMMIT_CHEAP_SECONDS

    run = tmp_path / "run"
    seen: list[int] = []

    def objective(params: dict) -> float:
        if (run / "journal.sqlite").exists():
            seen.append(_committed_ok(run / "journal.sqlite"))
        time.sleep(2 * COMMIT_CHEAP_SECONDS)
        return float(params["x"])

    space = Space.from_dict(
        {"name": "s", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": 0, "high": 1}}}
    )
    Study(space, optimizer="random", budget=8, seed=0, objective=objective, run_dir=run, plots=False).run()
    assert seen == list(range(8))


def test_the_journal_ends_with_the_state_of_the_last_tell_after_cheap_trials(tmp_path):
    from vprsearch.journal import Journal
    from vprsearch.optimizers.base import make_optimizer
    from vprsearch.study import Study

    space = Space.from_yaml("search_spaces/functions/rastrigin.yaml")
    study = Study(
        space,
        optimizer="roa",
        budget=300,
        seed=2,
        objective=lambda p: sum(v * v for v in p.values()),
        run_dir=tmp_path / "run",
        plots=False,
    )
    study.run()
    with Journal(tmp_path / "run" / "journal.sqlite") as j:
        n_told, state = j.latest_state()
    assert n_told == study.optimizer.n_told == len(study.trials)
    fresh = make_optimizer("roa", space, seed=2, budget=300)
    fresh.load_state_dict(state)
    assert fresh.state_dict() == study.optimizer.state_dict()


def _json_clean_reference(obj, unknown="raise"):
    """json_clean as it was written before its type dispatch: isinstance in order."""
    from pathlib import Path

    if isinstance(obj, dict):
        return {str(k): _json_clean_reference(v, unknown) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_clean_reference(v, unknown) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    if callable(getattr(obj, "tolist", None)):
        return _json_clean_reference(obj.tolist(), unknown)
    return obj


def test_json_clean_fast_paths_give_the_general_paths_values_and_types():
    from pathlib import Path

    from vprsearch.fileio import json_clean

    leaves = [1, -0.0, 1.5, math.nan, -math.inf, True, None, "s", np.float32(2.5), np.int64(3), np.bool_(True)]
    leaves += [np.array([1.0, np.nan]), Path("/a"), (1, 2.0)]
    rng = random.Random(0)

    def tree(depth: int = 0):
        if depth > 3 or rng.random() < 0.4:
            return rng.choice(leaves)
        if rng.random() < 0.5:
            return {rng.choice(["a", 1, 2.5, True]): tree(depth + 1) for _ in range(3)}
        return [tree(depth + 1) for _ in range(3)]

    def typed(o):  # the value with every type spelled out, to compare exactly
        if isinstance(o, dict):
            return {k: typed(v) for k, v in o.items()}
        if isinstance(o, list):
            return [typed(v) for v in o]
        return (type(o).__name__, repr(o))

    for _ in range(2000):
        o = tree()
        assert typed(json_clean(o, unknown="keep")) == typed(_json_clean_reference(o))


def test_the_leaderboard_text_parses_to_what_indented_json_gives(tmp_path):
    import json

    from vprsearch.leaderboard.file import read_leaderboard
    from vprsearch.study import Study

    space = Space.from_yaml("search_spaces/functions/rastrigin.yaml")
    run = tmp_path / "run"
    Study(space, optimizer="random", budget=30, seed=1, objective=lambda p: p["x0"], run_dir=run, plots=False).run()
    text = (run / "leaderboard.json").read_text()
    board = json.loads(text)
    assert text.startswith('{\n "schema_version": 1') and text.count("\n  {") == len(board["trials"]) == 30
    assert json.loads(json.dumps(board, indent=1)) == board == read_leaderboard(run)


def test_leaderboard_rewrites_stay_within_their_share_of_a_run_and_follow_a_slow_trial(tmp_path, monkeypatch):
    """A fake clock: trials of 100 us and rewrites that cost 2 us a listed trial. All
    rewrites together stay within BOARD_SHARE of the run (the rule before let them take
    about half of it); a trial of 5 s is followed by a rewrite at once."""
    from vprsearch.study import Study, board as RF

    clock = [1000.0]
    monkeypatch.setattr(RF.time, "monotonic", lambda: clock[0])
    space = Space.from_dict(
        {"name": "s", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": 0, "high": 1}}}
    )
    study = Study(space, optimizer="random", budget=1, objective=lambda p: p["x"], run_dir=tmp_path / "run")
    study.board._since = clock[0]
    writes: list[int] = []

    def fake_write(finished: bool = False) -> None:
        writes.append(len(study.trials))
        clock[0] += 2e-6 * len(study.trials)

    monkeypatch.setattr(study.board, "write", fake_write)
    spent = 0.0
    for n in range(1, 200_001):
        study.trials[n] = None  # only their number counts here
        clock[0] += 100e-6
        before = clock[0]
        study.board.rewrite_if_due(100e-6)
        spent += clock[0] - before
    elapsed = clock[0] - 1000.0
    assert len(writes) >= 3 and spent <= RF.BOARD_SHARE * elapsed * 1.05, (writes, spent, elapsed)
    count = len(writes)
    study.board.rewrite_if_due(5.0)  # slower than 10x a rewrite (0.4 s): shows at once
    assert len(writes) == count + 1
    study.close()


def test_a_rewrite_never_writes_a_nan_even_unchecked(tmp_path):
    import json

    from vprsearch.leaderboard.file import write_leaderboard

    path = write_leaderboard(
        {"trials": [{"value": float("nan"), "x": np.float32(0.5)}]}, tmp_path / "l.json", clean=False
    )
    assert json.loads(path.read_text()) == {"trials": [{"value": None, "x": 0.5}]}


def test_a_finish_of_plain_fields_is_copied_as_clean_would_make_it():
    """record_finish's fast path (plain scalars, empty metrics) gives clean's dict, and
    anything else (NaN, inf, numpy values, metrics) still goes through clean."""
    from vprsearch.journal.codec import clean
    from vprsearch.journal.core import _clean_finish

    base = {"number": 3, "status": "ok", "value": -0.0, "loss": 0.0, "metrics": {}, "seconds": 1e-5,
            "repeat_of": None, "retry_of": 2, "reason": "é", "worker": "serial", "extra": object()}  # fmt: skip
    cases = [base, base | {"value": float("nan")}, base | {"loss": -math.inf}, base | {"value": np.float32(0.5)},
             base | {"metrics": {"a": float("nan"), "b": np.int64(2)}}, base | {"number": np.int64(3)},
             base | {"reason": True}]  # fmt: skip
    for trial in cases:
        want = clean({k: trial.get(k) for k in FINISH_KEYS if k in trial})
        got = _clean_finish(trial)
        assert got == want and list(got) == list(want)
        assert [type(v) for v in got.values()] == [type(v) for v in want.values()]
    assert math.copysign(1.0, _clean_finish(base)["value"]) == -1.0  # -0.0 kept, as clean keeps it
