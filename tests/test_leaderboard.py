"""Leaderboard: order, best, counts, schema, atomic strict-JSON writes, the table."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import numpy as np
import pytest

from vprsearch.leaderboard import build as L
from vprsearch.leaderboard.build import build_leaderboard, git_commit, runtime_versions
from vprsearch.leaderboard.checks import load_schema, validate_leaderboard
from vprsearch.leaderboard.file import write_leaderboard
from vprsearch.leaderboard.rank import rank_key, sort_trials, tiebreak_direction
from vprsearch.leaderboard.table import format_interval, format_table
from vprsearch.leaderboard.values import LeaderboardError

VERSIONS = {k: "1.0" for k in ("vprsearch", "python", "numpy", "torch", "nlopt", "emcee", "faiss", "scipy")}


def meta(score="bcr", direction="maximize", tiebreak="recall@1", **over) -> dict:
    objective = {"model": "forestsnet", "score": score, "direction": direction}
    if tiebreak is not None:
        objective["tiebreak"] = tiebreak
    m = {
        "name": "fn-random-s0-20240101-000000",
        "dir": "/tmp/runs/x",
        "space": {"name": "fn", "fingerprint": "0123456789abcdef", "file": None},
        "objective": objective,
        "optimizer": {"name": "random", "options": {}},
        "seed": 0,
        "budget": 20,
        "executor": "serial",
        "workers": 1,
        "versions": dict(VERSIONS),
        "git_commit": None,
        "machine": {"cores": 2, "platform": "linux", "hostname": "h"},
        "started": "2024-01-01T00:00:00+00:00",
        "updated": "2024-01-01T00:01:40+00:00",
    }
    m.update(over)
    return m


def trial(number, status="ok", value=None, recall=None, size=None, **over) -> dict:
    metrics = {}
    if recall is not None:
        metrics["recall@1"] = recall
    if size is not None:
        metrics["size_mib"] = size
    t = {
        "number": number,
        "params": {"a": number * 0.1, "depth": 18},
        "x": [0.1, 0.25],
        "seed": 100 + number,
        "status": status,
        "value": value,
        "loss": None if value is None else -value,
        "metrics": metrics,
        "seconds": 1.5,
        "started": 1000.0 + number,
        "finished": 1001.0 + number,
        "repeat_of": None,
        "retry_of": None,
        "attempts": 1,
        "reason": None,
        "worker": None,
    }
    t.update(over)
    return t


REFERENCE = {
    "key": "depth=18",
    "model": "forestsnet",
    "config": {"depth": 18},
    "seed": 1,
    "data_fingerprint": "abc",
    "keys": {"depth": 18},
    "metrics": {"recall@1": 0.9},
}


def maximize_trials() -> list[dict]:
    return [
        trial(0, value=5.0, recall=0.6),
        trial(1, value=5.0, recall=0.8),
        trial(2, "failed", reason="NaN loss"),
        trial(3, value=3.0, recall=0.9),
        trial(4, value=5.0, recall=0.8, repeat_of=1, seconds=0.0),
        trial(5, value=7.0, recall=0.1, attempts=2),
        trial(6, "timeout", retry_of=2),
        trial(7, "running"),
        trial(8, "pruned"),
        trial(9, value=5.0),  # no tiebreak value: after the 5.0 ties
    ]


def test_maximize_order_best_counts():
    lb = build_leaderboard(meta(), maximize_trials(), [REFERENCE])
    assert [t["number"] for t in lb["trials"]] == [5, 1, 4, 0, 9, 3, 2, 6, 8, 7]
    assert lb["best"]["number"] == 5
    assert lb["best"]["tiebreak_value"] == 0.1  # taken from metrics["recall@1"]
    assert lb["counts"] == {
        "trials": 10,
        "ok": 5,
        "failed": 1,
        "timeout": 1,
        "pruned": 1,
        "repeats": 1,
        "retries": 2,
        "running": 1,
    }
    assert lb["run"]["score"] == "bcr" and lb["run"]["tiebreak"] == "recall@1"
    assert lb["run"]["wall_seconds"] == 100.0  # updated - started
    assert lb["references"] == [REFERENCE]
    validate_leaderboard(lb)


def test_ties_broken_by_tiebreak_and_number():
    trials = [trial(0, value=2.0, recall=0.5), trial(1, value=2.0, recall=0.7), trial(2, value=2.0, recall=0.7)]
    lb = build_leaderboard(meta(), trials, [])
    assert [t["number"] for t in lb["trials"]] == [1, 2, 0]
    assert lb["best"]["number"] == 1


def test_minimize_with_size_tiebreak_smaller_first():
    trials = [
        trial(0, value=0.5, size=2.0),
        trial(1, value=0.5, size=1.0),
        trial(2, value=0.1, size=9.0),
        trial(3, value=0.9, size=0.1),
    ]
    lb = build_leaderboard(meta(score="eta_m", direction="minimize", tiebreak="size_mib"), trials, [])
    assert [t["number"] for t in lb["trials"]] == [2, 1, 0, 3]
    assert lb["best"]["number"] == 2
    assert tiebreak_direction("size_mib") == "minimize"
    assert tiebreak_direction("recall@1") == "maximize"


def test_function_space_without_tiebreak():
    trials = [trial(0, value=3.0), trial(1, value=-1.0), trial(2, value=3.0)]
    m = meta(score="value", direction="minimize", tiebreak=None)
    m["objective"] = {"function": "sphere", "score": "value", "direction": "minimize"}
    lb = build_leaderboard(m, trials, [])
    assert lb["run"]["tiebreak"] is None
    assert [t["number"] for t in lb["trials"]] == [1, 0, 2]
    assert all(t["tiebreak_value"] is None for t in lb["trials"])
    validate_leaderboard(lb)


def test_repeat_never_best_even_when_listed_first():
    # A (contrived) repeat scoring above its original is listed first, the original is best.
    trials = [trial(0, value=1.0), trial(1, value=2.0, repeat_of=0)]
    lb = build_leaderboard(meta(), trials, [])
    assert [t["number"] for t in lb["trials"]] == [1, 0]
    assert lb["best"]["number"] == 0
    assert lb["counts"]["ok"] == 1 and lb["counts"]["repeats"] == 1


def test_no_ok_trial_means_no_best():
    lb = build_leaderboard(meta(), [trial(0, "failed"), trial(1, "running")], [])
    assert lb["best"] is None
    assert lb["counts"]["failed"] == 1 and lb["counts"]["running"] == 1
    validate_leaderboard(lb)


def test_nan_values_become_null_and_numpy_is_converted():
    t = trial(0, value=float("nan"), recall=np.float32(0.5))
    t["metrics"]["loss_curve"] = np.array([1.0, np.inf])
    t["seed"] = np.int64(7)
    lb = build_leaderboard(meta(), [t, trial(1, value=1.0)], [])
    nan_trial = next(t for t in lb["trials"] if t["number"] == 0)
    assert nan_trial["value"] is None and nan_trial["metrics"]["loss_curve"] == [1.0, None]
    assert nan_trial["seed"] == 7 and isinstance(nan_trial["seed"], int)
    assert [t["number"] for t in lb["trials"]] == [1, 0]  # ok without a value: unranked
    json.dumps(lb, allow_nan=False)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"colour": "red"}, "unknown keys"),
        ({"executor": "threads"}, "executor"),
    ],
)
def test_bad_meta_is_refused(bad, match):
    with pytest.raises(LeaderboardError, match=match):
        build_leaderboard(meta(**bad), [], [])


def test_bad_trials_are_refused():
    m = meta()
    del m["budget"]
    with pytest.raises(LeaderboardError, match="budget"):
        build_leaderboard(m, [], [])
    with pytest.raises(LeaderboardError, match="'done'"):
        build_leaderboard(meta(), [trial(0, "done")], [])
    with pytest.raises(LeaderboardError, match=r"repeated: \[1\]"):
        build_leaderboard(meta(), [trial(1, value=1.0), trial(1, value=2.0)], [])


def test_schema_rejects_broken_leaderboards():
    schema = load_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    good = build_leaderboard(meta(), maximize_trials(), [REFERENCE])
    validate_leaderboard(good)

    def broken(edit):
        lb = json.loads(json.dumps(good))
        edit(lb)
        with pytest.raises(LeaderboardError):
            validate_leaderboard(lb)

    broken(lambda lb: lb["counts"].pop("ok"))  # missing key
    broken(lambda lb: lb["trials"][0].update(status="done"))  # status enum
    broken(lambda lb: lb["run"].update(direction="up"))  # direction enum
    broken(lambda lb: lb["run"].update(executor="mpi"))  # executor enum
    broken(lambda lb: lb.update(extra=1))  # top-level extra key
    broken(lambda lb: lb["run"].update(colour="red"))  # run extra key
    broken(lambda lb: lb["counts"].update(zombies=0))  # counts extra key
    broken(lambda lb: lb["run"]["space"].update(fingerprint="xyz"))  # not 16 hex
    broken(lambda lb: lb["trials"][0].update(x=[1.5]))  # outside the cube
    broken(lambda lb: lb["trials"][0].pop("seconds"))  # trial key missing
    broken(lambda lb: lb["counts"].update(trials=3))  # counts disagree
    broken(lambda lb: lb.update(schema_version=2))


def test_write_is_atomic_strict_and_replaces(tmp_path, monkeypatch):
    path = tmp_path / "leaderboard.json"
    lb = build_leaderboard(meta(), [trial(0, value=1.0)], [])
    write_leaderboard(lb, path)
    first = path.read_text()
    lb["trials"][0]["metrics"]["bad"] = float("nan")
    lb["run"]["wall_seconds"] = float("inf")
    write_leaderboard(lb, path)

    # strict JSON: the parser must never meet NaN/Infinity
    def no_constants(c):
        raise AssertionError(f"non-strict JSON constant {c}")

    back = json.loads(path.read_text(), parse_constant=no_constants)
    assert back["trials"][0]["metrics"]["bad"] is None
    assert back["run"]["wall_seconds"] is None
    assert path.read_text() != first
    assert path.read_text().startswith('{\n "schema_version": 1')  # indent 1
    assert sorted(os.listdir(tmp_path)) == ["leaderboard.json"]  # no temp file left

    # A failed rename leaves the old file whole and no temp file behind.
    before = path.read_text()

    def boom(src, dst):
        raise OSError("disk on fire")

    monkeypatch.setattr(L.os, "replace", boom)
    with pytest.raises(OSError, match="disk on fire"):
        write_leaderboard(build_leaderboard(meta(), [], []), path)
    assert path.read_text() == before
    assert sorted(os.listdir(tmp_path)) == ["leaderboard.json"]


def test_write_refuses_non_json_values(tmp_path):
    lb = build_leaderboard(meta(), [], [])
    lb["run"]["optimizer"]["options"]["f"] = object()
    with pytest.raises(TypeError, match="not JSON"):
        write_leaderboard(lb, tmp_path / "lb.json")
    assert not (tmp_path / "lb.json").exists()


def test_format_table_shows_best_and_limits_rows():
    lb = build_leaderboard(meta(), maximize_trials(), [])
    text = format_table(lb, top=4)
    assert "fn-random-s0-20240101-000000" in text and "random" in text
    assert "best: trial 5  bcr=7  recall@1=0.1" in text
    rows = [ln.split() for ln in text.splitlines() if ln[:4].strip().isdigit() or ln[:4].strip() in ("-", "=")]
    assert [r[1] for r in rows[:4]] == ["5", "1", "4", "0"]
    assert [r[0] for r in rows[:4]] == ["1", "2", "=", "3"]  # a repeat takes no rank
    assert rows[2][4:6] == ["ok", "=#1"]
    assert "... 6 more trials" in text
    assert "failed 1, timeout 1, pruned 1, repeats 1, retries 2, running 1" in text


def test_runtime_versions_without_importing_torch():
    v = runtime_versions()
    assert list(v) == ["vprsearch", "python", "numpy", "torch", "nlopt", "emcee", "faiss", "scipy"]
    assert v["python"] == platform.python_version()
    assert v["numpy"] == np.__version__
    code = (
        "import sys; from vprsearch.leaderboard.build import runtime_versions; "
        "v = runtime_versions(); assert 'torch' not in sys.modules, 'torch imported'; "
        "print(v['torch'])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(v["torch"])


def test_git_commit_none_outside_repo_or_without_git(tmp_path, monkeypatch):
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    assert git_commit(tmp_path) is None
    monkeypatch.setenv("PATH", str(tmp_path))  # no git binary to be found
    assert git_commit(tmp_path) is None


def test_git_commit_reads_rev_parse(monkeypatch, tmp_path):
    sha = "0123456789abcdef0123456789abcdef01234567"
    seen = {}

    def fake_run(cmd, **kw):
        seen["cmd"], seen["timeout"] = cmd, kw.get("timeout")
        return subprocess.CompletedProcess(cmd, 0, stdout=sha + "\n", stderr="")

    monkeypatch.setattr(L.subprocess, "run", fake_run)
    assert git_commit(tmp_path) == sha
    assert seen["cmd"][-2:] == ["rev-parse", "HEAD"] and seen["timeout"] is not None

    def slow(cmd, **kw):
        raise subprocess.TimeoutExpired(cmd, kw["timeout"])

    monkeypatch.setattr(L.subprocess, "run", slow)
    assert git_commit(tmp_path) is None


def test_defaults_are_measured_when_left_out(monkeypatch):
    monkeypatch.setattr(L, "git_commit", lambda path: None)  # keep git out of the test
    m = meta()
    for k in ("versions", "machine", "git_commit", "updated"):
        m.pop(k)
    lb = build_leaderboard(m, [], [])
    assert lb["run"]["machine"]["cores"] == (os.cpu_count() or 1)
    assert lb["run"]["versions"]["numpy"] == np.__version__
    assert lb["run"]["finished"] is False
    assert lb["run"]["wall_seconds"] > 0  # now - 2024-01-01
    validate_leaderboard(lb)


# ------------------------------------------- noise-aware BCR, intervals (issue 12)
def vpr_trial(number, bcr, saturated, r1, bcr_ci=None, r1_ci=None, **metrics) -> dict:
    """A trial of the new format: BCR with its saturated flag and intervals."""
    m = {
        "bcr": bcr,
        "bcr_saturated": saturated,
        "recall@1": r1,
        "bcr_floor_mode": "noise",
        "val_queries": 500,
        "val_database": 100,
        "train_images": 1200,
    }
    if bcr_ci is not None:
        m["bcr_ci"] = bcr_ci
    if r1_ci is not None:
        m["recall@1_ci"] = r1_ci
    m.update(metrics)
    return trial(number, value=bcr, metrics=m)


def test_saturated_bcr_with_highest_value_is_not_first_when_its_tiebreak_is_lower():
    trials = [
        vpr_trial(0, 919.87, True, 0.30),  # the capped BCR, but lower Recall@1
        vpr_trial(1, 144.0, True, 0.36),  # saturated too, higher Recall@1: first
        vpr_trial(2, 24.0, False, 0.40),  # measurable loss: after every saturated trial
        vpr_trial(3, 30.0, False, 0.20),
    ]
    lb = build_leaderboard(meta(), trials, [])
    assert [t["number"] for t in lb["trials"]] == [1, 0, 3, 2]
    assert lb["best"]["number"] == 1
    validate_leaderboard(lb)


def test_rank_key_orders_saturated_by_tiebreak_and_respects_a_smaller_is_better_tiebreak():
    key = lambda v, tb, n, sat, tiebreak="recall@1": rank_key(
        v, tb, n, {"bcr_saturated": sat}, score="bcr", direction="maximize", tiebreak=tiebreak
    )
    assert key(900.0, 0.3, 0, True) > key(10.0, 0.4, 1, True)  # saturated: recall decides
    assert key(10.0, 0.1, 0, True) < key(900.0, 0.9, 1, False)  # saturated before unsaturated
    assert key(50.0, None, 0, True) > key(5.0, 0.01, 1, True)  # a missing tiebreak comes last
    # size_mib as tiebreak: smaller first among saturated trials
    assert key(1.0, 0.5, 0, True, "size_mib") < key(900.0, 2.0, 1, True, "size_mib")
    # a score other than bcr ignores the flag
    plain = lambda v, n, sat: rank_key(
        v, 0.5, n, {"bcr_saturated": sat}, score="recall@1", direction="maximize", tiebreak="bcr"
    )
    assert plain(0.9, 0, False) < plain(0.5, 1, True)


def test_old_format_trials_sort_as_before():
    """No bcr_saturated key anywhere: the order is value, tiebreak, number (as in version 1)."""
    lb = build_leaderboard(meta(), maximize_trials(), [REFERENCE])
    assert [t["number"] for t in lb["trials"]] == [5, 1, 4, 0, 9, 3, 2, 6, 8, 7]
    # the flag is read only when it is literally true
    ts = maximize_trials()
    for t in ts:
        t["metrics"]["bcr_saturated"] = None
    assert [t["number"] for t in build_leaderboard(meta(), ts, [])["trials"]] == [5, 1, 4, 0, 9, 3, 2, 6, 8, 7]
    assert sort_trials(
        [L._normalise_trial(t, "recall@1", i) for i, t in enumerate(maximize_trials())], "maximize", "recall@1"
    ) == sort_trials(
        [L._normalise_trial(t, "recall@1", i) for i, t in enumerate(maximize_trials())], "maximize", "recall@1", "bcr"
    )
    old = build_leaderboard(meta(), maximize_trials(), [])
    assert old["top_indistinguishable"] is None and old["run"]["splits"] is None
    assert old["best"]["val_to_test_gap"] is None
    validate_leaderboard(old)


def test_indistinguishable_on_hand_built_intervals():
    trials = [
        vpr_trial(0, 40.0, False, 0.36, bcr_ci=[30.0, 55.0], r1_ci=[0.32, 0.40]),  # best
        vpr_trial(1, 33.0, False, 0.35, bcr_ci=[25.0, 30.0], r1_ci=[0.31, 0.39]),  # touches 30: overlaps
        vpr_trial(2, 28.0, False, 0.34, bcr_ci=[20.0, 29.9], r1_ci=[0.30, 0.38]),  # just below: apart
        vpr_trial(3, 35.0, False, 0.33),  # no interval: left out
        trial(4, value=34.0, recall=0.3, repeat_of=1),  # a repeat: left out
    ]
    lb = build_leaderboard(meta(), trials, [])
    same = lb["top_indistinguishable"]
    assert same["n"] == 2 and same["trials"] == [0, 1] and same["score"] == "bcr"
    assert "1 on bcr" in same["reason"]
    validate_leaderboard(lb)
    # the best apart from everyone
    lone = build_leaderboard(meta(), trials[:1] + trials[2:3], [])["top_indistinguishable"]
    assert lone == {
        "n": 1,
        "trials": [0],
        "score": "bcr",
        "reason": "no other trial's 95% interval overlaps the best's",
    }


def test_indistinguishable_saturated_best_compares_recall_intervals():
    trials = [
        vpr_trial(0, 960.0, True, 0.36, bcr_ci=[144.0, 960.0], r1_ci=[0.32, 0.40]),  # best (saturated)
        vpr_trial(1, 900.0, True, 0.30, bcr_ci=[144.0, 960.0], r1_ci=[0.26, 0.34]),  # recall overlaps
        vpr_trial(2, 950.0, True, 0.20, bcr_ci=[144.0, 960.0], r1_ci=[0.16, 0.24]),  # BCR overlaps, recall not
        vpr_trial(3, 100.0, False, 0.38, bcr_ci=[90.0, 150.0], r1_ci=[0.34, 0.42]),  # unsaturated: on BCR
        vpr_trial(4, 20.0, False, 0.37, bcr_ci=[15.0, 25.0], r1_ci=[0.33, 0.41]),  # BCR apart
    ]
    lb = build_leaderboard(meta(), trials, [])
    assert [t["number"] for t in lb["trials"]] == [0, 1, 2, 3, 4]
    same = lb["top_indistinguishable"]
    assert same["trials"] == [0, 1, 3] and same["n"] == 3 and same["score"] == "recall@1"
    assert "1 on recall@1 (both saturated BCR)" in same["reason"] and "1 on bcr" in same["reason"]


def test_indistinguishable_recall_score_ties_use_the_tiebreak_interval():
    m = lambda n, r1, r1_ci, bcr, bcr_ci: trial(
        n, value=r1, metrics={"recall@1": r1, "recall@1_ci": r1_ci, "bcr": bcr, "bcr_ci": bcr_ci}
    )
    trials = [
        m(0, 0.35, [0.31, 0.39], 20.0, [15.0, 25.0]),
        m(1, 0.35, [0.31, 0.39], 5.0, [4.0, 6.0]),  # tied recall, BCR apart
        m(2, 0.30, [0.26, 0.34], 1.0, [0.5, 1.5]),
    ]  # recall overlaps
    lb = build_leaderboard(meta(score="recall@1", tiebreak="bcr"), trials, [])
    assert lb["top_indistinguishable"]["trials"] == [0, 2]


def test_split_sizes_and_val_to_test_gap():
    test = {"recall@1": 0.08, "recall@1_ci": [0.05, 0.12], "test_queries": 480, "test_database": 96}
    trials = [vpr_trial(0, 40.0, False, 0.36, test=test), vpr_trial(1, 20.0, False, 0.3)]
    lb = build_leaderboard(meta(), trials, [])
    assert lb["run"]["splits"] == {
        "train_images": 1200,
        "val_queries": 500,
        "val_database": 100,
        "test_queries": 480,
        "test_database": 96,
    }
    assert lb["best"]["val_to_test_gap"] == pytest.approx(0.28)
    assert "val_to_test_gap" not in lb["trials"][0]  # on "best" only
    validate_leaderboard(lb)
    # meta may give the sizes itself
    given = build_leaderboard(meta(splits={"val_queries": 7}), trials, [])
    assert given["run"]["splits"] == {"val_queries": 7}


def test_schema_types_the_new_fields():
    lb = build_leaderboard(meta(), [vpr_trial(0, 40.0, False, 0.36, bcr_ci=[30.0, 55.0], r1_ci=[0.32, 0.40])], [])
    validate_leaderboard(lb)

    def broken(edit):
        bad = json.loads(json.dumps(lb))
        edit(bad)
        with pytest.raises(LeaderboardError):
            validate_leaderboard(bad)

    broken(lambda b: b["trials"][0]["metrics"].update({"bcr_ci": [1.0]}))
    broken(lambda b: b["trials"][0]["metrics"].update({"bcr_saturated": "yes"}))
    broken(lambda b: b["trials"][0]["metrics"].update({"bcr_floor_mode": "eps"}))
    broken(lambda b: b["run"]["splits"].update({"val_queries": -1}))
    broken(lambda b: b["run"]["splits"].update({"queries": 3}))
    broken(lambda b: b.update(top_indistinguishable={"n": 0, "trials": [], "score": "bcr", "reason": ""}))
    broken(lambda b: b["best"].update(val_to_test_gap="big"))


def test_format_table_shows_intervals_saturation_splits_and_ties():
    test = {"recall@1": 0.10, "recall@1_ci": [0.07, 0.13]}
    trials = [
        vpr_trial(
            0, 960.0, True, 0.353, bcr_ci=[144.0, 960.0], r1_ci=[0.28, 0.43], mae=23.5, mae_ci=[18.7, 28.6], test=test
        ),
        vpr_trial(1, 900.0, True, 0.30, bcr_ci=[144.0, 960.0], r1_ci=[0.26, 0.34]),
        vpr_trial(2, 24.0, False, 0.30, bcr_ci=[18.0, 31.0], r1_ci=[0.26, 0.34]),
    ]
    text = format_table(build_leaderboard(meta(), trials, []))
    assert "0.353 [0.28, 0.43]" in text and "23.5 [19, 29]" in text
    assert "960 [144, 960]*" in text and "24.0 [18, 31]" in text and "24.0 [18, 31]*" not in text
    assert "* saturated BCR" in text
    assert "top 2 trials indistinguishable at 95 % (#0, #1)" in text
    assert "splits: train 1200 images, val 500 queries / 100 database" in text
    assert "test recall@1=0.100 [0.070, 0.13]" in text and "val-to-test gap +0.253" in text
    # an old leaderboard shows no new lines
    old = format_table(build_leaderboard(meta(), maximize_trials(), []))
    assert "splits" not in old and "indistinguishable" not in old and "saturated" not in old


def test_format_interval():
    assert format_interval(0.353, [0.281, 0.432]) == "0.353 [0.28, 0.43]"
    assert format_interval(919.87, [143.6, 960.0]) == "920 [144, 960]"
    assert format_interval(0.3, None) == "0.3"  # no interval: as before
    assert format_interval(None, [0, 1]) == "-"
    assert format_interval(0.5, [0.6, 0.4]) == "0.5"  # a broken interval is not shown


def test_baseline_line_gives_the_median_trial_beside_raw_pixels():
    from vprsearch.leaderboard.table import _baseline_line

    trials = [{"status": "ok", "metrics": {"recall@1": r, "raw_pixels_recall_at_1": 0.2}} for r in (0.1, 0.5, 0.3)]
    trials.append({"status": "failed", "metrics": {}})
    assert _baseline_line(trials) == (
        "raw-pixel baseline recall@1 0.200 on the same validation split; median trial 0.300, 2 of 3 trials above it"
    )
    assert _baseline_line([{"status": "ok", "metrics": {"recall@1": 0.4}}]) is None


@pytest.mark.parametrize("direction", ["maximize", "minimize"])
@pytest.mark.parametrize("tiebreak", [None, "size_mib", "recall@5"])
def test_sort_trials_plain_key_is_rank_keys_order(direction: str, tiebreak: str | None) -> None:
    """The plain order's inlined key sorts exactly as rank_key does: ties in value,
    missing and non-finite tiebreaks, and numbers out of order included."""
    rng = np.random.default_rng(7)
    trials = []
    for n in rng.permutation(200).tolist():
        tb = [None, float("nan"), float(rng.integers(3)), float(rng.normal())][int(rng.integers(4))]
        trials.append({"number": n, "status": "ok", "value": float(rng.integers(5)), "tiebreak_value": tb,
                       "metrics": {}, "repeat_of": None})  # fmt: skip
    want = sorted(
        trials,
        key=lambda t: rank_key(
            t["value"],
            t["tiebreak_value"],
            t["number"],
            t["metrics"],
            score="value",
            direction=direction,
            tiebreak=tiebreak,
        ),  # fmt: skip
    )
    got = sort_trials(trials, direction, tiebreak, "value")
    assert [t["number"] for t in got] == [t["number"] for t in want]
