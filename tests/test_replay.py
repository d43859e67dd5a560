"""vprsearch.replay: full-grid runs as lookup tables, replays that compare reads."""
from __future__ import annotations

import inspect
import json

import numpy as np
import pytest

from vprsearch.replay import (export_table, load_table, replay_objective, replay_space,
                              replay_study, run_replay)
from vprsearch.space import Space
from vprsearch.study import Study

from test_compare import _trial, write_leaderboard

HAS_RUN_DIR = "run_dir" in inspect.signature(Study.__init__).parameters


def _space(points: int = 4) -> Space:
    # 4 x 4 = 16 grid points: a float (4 levels), an int (4 of its 7 values)
    return Space.from_dict({
        "name": "toy", "objective": {"function": "sphere", "variant": "origin"},
        "params": {"x0": {"type": "float", "low": -2, "high": 2},
                   "x1": {"type": "int", "low": -3, "high": 3}},
        "grid": {"points": points}})


def _table_run(tmp_path, space: Space, drop: int = 0):
    """A hand-written full-grid run folder: value = x0^2 + x1^2, seconds = 1 + value/10."""
    import itertools

    trials = []
    for n, (a, b) in enumerate(itertools.product(*space.grid_levels())):
        v = a * a + b * b
        t = _trial(n, v, 1.0 + v / 10, params={"x0": a, "x1": b})
        t["metrics"] = {"value": v, "norm": float(np.hypot(a, b))}
        trials.append(t)
    trials = trials[drop:]
    return write_leaderboard(tmp_path / "grid-run", optimizer="grid", seed=0, trials=trials,
                             fingerprint=space.fingerprint(), space_name=space.name, space=space)


def test_load_and_export_table(tmp_path):
    space = _space()
    levels = space.grid_levels()
    assert [len(lv) for lv in levels] == [4, 4]
    run = _table_run(tmp_path, space)
    tab = load_table(run)
    assert len(tab.entries) == 16 and tab.off_grid == 0 and tab.fingerprint == space.fingerprint()
    f = export_table(run, tmp_path / "tables" / "toy.json")
    raw = json.loads(f.read_text())
    assert set(raw) >= {"space", "fingerprint", "score", "direction", "entries"}
    again = load_table(f)
    assert again.entries == tab.entries
    e = again.lookup({"x0": levels[0][1], "x1": levels[1][2]})
    assert e["value"] == pytest.approx(levels[0][1] ** 2 + levels[1][2] ** 2)
    with pytest.raises(ValueError, match=r"configuration \{'x0': 0.3, 'x1': 1\} is not in"):
        again.lookup({"x0": 0.3, "x1": 1})


def test_missing_entries_and_corrupt_tables_are_clear_errors(tmp_path):
    space = _space()
    with pytest.raises(ValueError, match=r"3 of 16 grid points missing, first: \[\{'x0': -2.0"):
        load_table(_table_run(tmp_path, space, drop=3))
    good = tmp_path / "good"
    good.mkdir()
    (tmp_path / "good" / "space.yaml").write_text(space.to_yaml())
    f = tmp_path / "bad.json"
    raw = load_table(_table_run(tmp_path / "b", space)).to_dict()
    raw["fingerprint"] = "ffffffffffffffff"
    f.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="does not match its space"):
        load_table(f)
    with pytest.raises(ValueError, match="no such run folder or table file"):
        load_table(tmp_path / "nothing-here")
    with pytest.raises(ValueError, match="needs leaderboard.json"):
        load_table(good)


def test_replay_space_decodes_onto_levels(tmp_path):
    tab = load_table(_table_run(tmp_path, _space()))
    rs = replay_space(tab)
    rng = np.random.default_rng(0)
    for u in rng.random((200, 2)):
        assert tab.key(rs.decode(u)) in tab.entries
    assert rs.grid_size == 16
    obj = replay_objective(tab)
    p = {"x0": tab.levels[0][0], "x1": tab.levels[1][0]}
    out = obj(p)
    assert out["value"] == tab.lookup(p)["value"] and out["seconds"] == tab.lookup(p)["seconds"]


def test_replayed_grid_reproduces_the_table(tmp_path):
    tab = load_table(_table_run(tmp_path, _space()))
    study = replay_study(tab, "grid", seed=0, budget=16)
    hist = study.history
    assert len(hist) == 16 and all(t.status == "ok" and t.repeat_of is None for t in hist)
    keys = [tab.key(t.params) for t in hist]
    assert sorted(keys) == sorted(tab.entries)              # every entry exactly once
    for t, k in zip(hist, keys):
        assert t.value == tab.entries[k]["value"]
        assert t.seconds == pytest.approx(tab.entries[k]["seconds"])   # the table's seconds
    assert study.best.value == min(e["value"] for e in tab.entries.values())


def test_replayed_random_search_is_reproducible(tmp_path):
    tab = load_table(_table_run(tmp_path, _space()))
    runs = [[(t.params, t.value) for t in replay_study(tab, "random", seed=3, budget=10).history]
            for _ in range(2)]
    assert runs[0] == runs[1]
    other = [(t.params, t.value) for t in replay_study(tab, "random", seed=4, budget=10).history]
    assert other != runs[0]


def test_run_replay_arguments_are_checked(tmp_path):
    tab = load_table(_table_run(tmp_path, _space()))
    with pytest.raises(ValueError, match="--seeds"):
        run_replay(tab, ["random"], 0, 5, tmp_path / "out")
    with pytest.raises(ValueError, match="--budget"):
        run_replay(tab, ["random"], 1, 0, tmp_path / "out")
    with pytest.raises(ValueError, match="at least one optimizer"):
        run_replay(tab, [], 1, 5, tmp_path / "out")
    with pytest.raises(ValueError, match="no-such-optimizer"):
        run_replay(tab, ["random", "no-such-optimizer"], 1, 5, tmp_path / "out")
    assert not (tmp_path / "out").exists()          # nothing ran


@pytest.mark.skipif(not HAS_RUN_DIR, reason="Study(run_dir=...) not available yet")
@pytest.mark.filterwarnings("ignore:grid search on space")
def test_run_replay_folders_then_compare(tmp_path):
    from vprsearch.compare import compare_runs
    from vprsearch.bayes import SamplerSettings

    tab = load_table(_table_run(tmp_path, _space(points=7)))     # 49 grid points
    dirs = run_replay(tab, ["grid", "random", "sobol"], 2, 10, tmp_path / "replays")
    names = sorted(p.split("/")[-1] for p in dirs)
    assert names[:3] == ["toy-grid-s0", "toy-grid-s1", "toy-random-s0"]
    for d in dirs:
        assert (tmp_path / "replays" / d.split("/")[-1] / "leaderboard.json").is_file()
    cmp, runs = compare_runs(dirs, sampler=SamplerSettings(steps=1500, burn=500))
    assert {o["name"] for o in cmp["optimizers"]} == {"grid", "random", "sobol"}
    # compute seconds come from the table: a run's total = sum of its entries' seconds
    for r in runs:
        lb = json.loads((tmp_path / "replays" / r.dir.split("/")[-1] / "leaderboard.json")
                        .read_text())
        want = sum(tab.lookup(t["params"])["seconds"] for t in lb["trials"]
                   if t["repeat_of"] is None)
        assert r.seconds.sum() == pytest.approx(want)
    assert cmp["bayes"]["plackett_luce"] is not None
    with pytest.raises(ValueError, match="already exists"):
        run_replay(tab, ["grid"], 1, 4, tmp_path / "replays")
