"""vprsearch.replay.runner / replay_table: seeded lookup tables, seeded draws, replay folders."""

from __future__ import annotations

import inspect
import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from test_compare import _trial, write_leaderboard

from vprsearch.replay.build import build_table, export_table, load_table
from vprsearch.replay.runner import (
    all_specs,
    draw_index,
    parse_spec,
    replay_objective,
    replay_space,
    replay_study,
    run_replay,
    simulate_table,
)
from vprsearch.replay.table import TABLE_DIR
from vprsearch.space.core import Space
from vprsearch.study import Study

HAS_RUN_DIR = "run_dir" in inspect.signature(Study.__init__).parameters


def _space(points: int = 4) -> Space:
    # 4 x 4 = 16 grid points: a float (4 levels), an int (4 of its 7 values)
    return Space.from_dict(
        {
            "name": "toy",
            "objective": {"function": "sphere", "variant": "origin"},
            "params": {"x0": {"type": "float", "low": -2, "high": 2}, "x1": {"type": "int", "low": -3, "high": 3}},
            "grid": {"points": points},
        }
    )


def _table_run(tmp_path, space: Space, drop: int = 0, name: str = "grid-run", seed: int = 0, noise: float = 0.0):
    """A hand-written full-grid run folder: value = x0^2 + x1^2 (+ noise), seconds = 1 + v/10."""
    rng = np.random.default_rng(seed)
    trials = []
    for n, (a, b) in enumerate(itertools.product(*space.grid_levels())):
        v = a * a + b * b + noise * float(rng.standard_normal())
        t = _trial(n, v, 1.0 + v / 10, params={"x0": a, "x1": b})
        t["seed"] = 1000 * seed + n
        t["metrics"] = {"value": v, "norm": float(np.hypot(a, b))}
        trials.append(t)
    trials = trials[drop:]
    return write_leaderboard(
        tmp_path / name,
        optimizer="grid",
        seed=seed,
        trials=trials,
        fingerprint=space.fingerprint(),
        space_name=space.name,
        space=space,
    )


def test_load_and_export_table_version_2(tmp_path):
    space = _space()
    levels = space.grid_levels()
    assert [len(lv) for lv in levels] == [4, 4]
    run = _table_run(tmp_path, space)
    tab = load_table(run)
    assert len(tab.configs) == 16 and tab.off_grid == 0 and tab.fingerprint == space.fingerprint()
    f = export_table(run, tmp_path / "tables" / "toy.json")
    raw = json.loads(f.read_text())
    assert raw["version"] == 2 and set(raw) >= {
        "space",
        "fingerprint",
        "score",
        "direction",
        "configs",
        "noise",
        "provenance",
    }
    assert set(raw["configs"][0]["seeds"][0]) == {
        "seed",
        "value",
        "seconds",
        "interval",
        "size_mib",
        "metrics",
        "test",
        "curve",
    }
    again = load_table(f)
    assert again.configs == tab.configs and again.version == 2
    e = again.lookup({"x0": levels[0][1], "x1": levels[1][2]})
    assert e.mean == pytest.approx(levels[0][1] ** 2 + levels[1][2] ** 2)
    with pytest.raises(ValueError, match=r"configuration \{'x0': 0.3, 'x1': 1\} is not in"):
        again.lookup({"x0": 0.3, "x1": 1})


def test_builder_groups_runs_and_reevaluations_into_seeds(tmp_path):
    space = _space()
    a = _table_run(tmp_path, space, name="a", seed=0, noise=0.5)
    b = _table_run(tmp_path, space, name="b", seed=1, noise=0.5)
    lb = json.loads((b / "leaderboard.json").read_text())
    t0 = lb["trials"][0]
    # a free repeat (no metrics of its own) is not a result; a re-evaluation is
    lb["trials"].append({**t0, "number": 100, "repeat_of": t0["number"], "metrics": {}, "seed": 5})
    lb["trials"].append(
        {
            **t0,
            "number": 101,
            "repeat_of": t0["number"],
            "seed": 999,
            "value": t0["value"] + 1,
            "metrics": {
                **t0["metrics"],
                "value_ci": [0.0, 9.0],
                "size_mib": 0.5,
                "test": {"recall@1": 0.4},
                "val_curve": [3.0, 2.0],
            },
        }
    )
    (b / "leaderboard.json").write_text(json.dumps(lb))
    tab = build_table([a, b, a])  # a twice: the same seeds are kept once
    assert tab.duplicates == 16
    conf = tab.lookup(t0["params"])
    assert sorted(s.seed for s in conf.seeds) == sorted([t0["seed"] - 1000, t0["seed"], 999])
    extra = next(s for s in conf.seeds if s.seed == 999)
    assert extra.interval == (0.0, 9.0) and extra.size_mib == 0.5
    assert extra.test == {"recall@1": 0.4} and extra.curve == [3.0, 2.0]
    assert "test" not in extra.metrics and "val_curve" not in extra.metrics
    assert all(len(c.seeds) >= 2 for c in tab.configs.values())
    assert tab.pooled_sd() is not None and tab.pooled_sd() > 0
    out = export_table([a, b], tmp_path / "t.json", {"command": "vprsearch table a b"})
    assert load_table(out).provenance["command"] == "vprsearch table a b"
    other = _space(points=3)
    with pytest.raises(ValueError, match="one table, one space"):
        build_table([a, _table_run(tmp_path, other, name="c")])


def test_version_1_tables_load_as_one_seed_per_config(tmp_path):
    shipped = load_table("forestsnet_grid")  # the shipped v1 table, by name
    assert shipped.version == 1 and len(shipped.configs) == 54
    assert all(len(c.seeds) == 1 for c in shipped.configs.values())
    assert shipped.pooled_sd() is None and shipped.target()["tolerance"] == 0.0
    raw = json.loads((Path(__file__).parents[1] / TABLE_DIR / "forestsnet_grid.json").read_text())
    e = raw["entries"][0]
    conf = shipped.lookup(e["params"])
    assert conf.seeds[0].value == e["value"] and conf.seeds[0].seconds == e["seconds"]
    assert conf.seeds[0].size_mib == e["metrics"]["size_mib"] and conf.seeds[0].seed is None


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


def _drop(raw: dict, path: list) -> dict:
    node = raw
    for k in path[:-1]:
        node = node[k]
    del node[path[-1]]
    return raw


def _set(raw: dict, path: list, value) -> dict:
    node = raw
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return raw


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda r: _drop(r, ["configs", 3, "seeds", 0, "value"]), r"config 3 seed 0: missing field 'value'$"),
        (lambda r: _drop(r, ["configs", 5, "seeds", 0, "seconds"]), r"config 5 seed 0: missing field 'seconds'$"),
        (lambda r: _drop(r, ["configs", 2, "seeds", 0, "seed"]), r"config 2 seed 0: missing field 'seed'$"),
        (lambda r: _drop(r, ["configs", 7, "params"]), r"config 7: missing field 'params'$"),
        (lambda r: _drop(r, ["configs", 1, "seeds"]), r"config 1: missing field 'seeds'$"),
        (
            lambda r: _set(r, ["configs", 1, "seeds"], []),
            r"config 1: field 'seeds' must be a non-empty list, got \[\]$",
        ),
        (
            lambda r: _set(r, ["configs", 4, "seeds", 0, "value"], "high"),
            r"config 4 seed 0: field 'value' must be a finite number, got 'high'$",
        ),
        (
            lambda r: _set(r, ["configs", 4, "seeds", 0, "interval"], [1]),
            r"config 4 seed 0: field 'interval' must be \[lo, hi\], got \[1\]$",
        ),
        (lambda r: _drop(r, ["configs"]), r"missing field 'configs'$"),
        (lambda r: _drop(r, ["score"]), r"missing field 'score'$"),
    ],
)
def test_table_file_with_missing_fields_is_one_line_naming_file_config_field(tmp_path, edit, message):
    raw = load_table(_table_run(tmp_path, _space())).to_dict()
    f = tmp_path / "broken.json"
    f.write_text(json.dumps(edit(raw)))
    with pytest.raises(ValueError) as e:
        load_table(f)
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"{f}: ")
    assert re.search(message, text), text


def test_replay_space_decodes_onto_levels(tmp_path):
    tab = load_table(_table_run(tmp_path, _space()))
    rs = replay_space(tab)
    rng = np.random.default_rng(0)
    for u in rng.random((200, 2)):
        assert tab.key(rs.decode(u)) in tab.configs
    assert rs.grid_size == 16
    obj = replay_objective(tab)
    p = {"x0": tab.levels[0][0], "x1": tab.levels[1][0]}
    out = obj(p, seed=3)
    assert out["value"] == tab.lookup(p).mean and out["seconds"] == tab.lookup(p).seeds[0].seconds


def _two_seed_table(tmp_path, noise: float = 1.0):
    space = _space()
    return build_table(
        [
            _table_run(tmp_path, space, name="s0", seed=0, noise=noise),
            _table_run(tmp_path, space, name="s1", seed=1, noise=noise),
        ]
    )


def test_replay_draws_stored_seeds_deterministically_from_its_own_seed(tmp_path):
    tab = _two_seed_table(tmp_path)

    def draws(seed: int) -> list:
        st = replay_study(tab, "random", seed=seed, budget=12)
        return [
            (t.number, tab.key(t.params), t.value, t.metrics.get("replay_draw"))
            for t in st.history
            if t.repeat_of is None
        ]

    a, again, other = draws(3), draws(3), draws(4)
    assert a == again  # same seed: the same draws
    assert a != other  # another seed: other draws
    for _, key, value, i in a + other:  # every score is a stored one
        stored = [s.value for s in tab.configs[key].seeds]
        assert value in stored and value == stored[i]
    # both stored seeds are drawn, about equally often, across trial seeds
    idx = [draw_index(s, 2) for s in range(400)]
    assert 150 < sum(idx) < 250
    assert [draw_index(s, 3) for s in range(50)] == [draw_index(s, 3) for s in range(50)]
    assert draw_index(12345, 1) == 0


def test_replayed_grid_visits_every_config_once(tmp_path):
    tab = load_table(_table_run(tmp_path, _space()))
    study = replay_study(tab, "grid", seed=0, budget=16)
    hist = study.history
    assert len(hist) == 16 and all(t.status == "ok" and t.repeat_of is None for t in hist)
    keys = [tab.key(t.params) for t in hist]
    assert sorted(keys) == sorted(tab.configs)  # every config exactly once
    for t, k in zip(hist, keys):
        assert t.value == tab.configs[k].mean
        assert t.seconds == pytest.approx(tab.configs[k].seeds[0].seconds)  # table's seconds
    assert study.best.value == min(c.mean for c in tab.configs.values())


def test_regret_is_on_config_means_not_the_lucky_draw(tmp_path):
    """Config a: seeds 100 and 0 (mean 50); config b: 40 and 40. Minimised: a lucky draw
    of a (0) is reported best, and its regret is 50 - 40 = 10, not 0 - 40."""
    space = Space.from_dict(
        {
            "name": "two",
            "objective": {"function": "sphere"},
            "params": {"c": {"type": "categorical", "choices": ["a", "b"]}},
        }
    )
    raw = {
        "format": "vprsearch-table",
        "version": 2,
        "space": space.to_dict(),
        "fingerprint": space.fingerprint(),
        "score": "value",
        "direction": "minimize",
        "source": "hand",
        "configs": [
            {
                "params": {"c": "a"},
                "seeds": [{"seed": 0, "value": 100.0, "seconds": 1.0}, {"seed": 1, "value": 0.0, "seconds": 1.0}],
            },
            {
                "params": {"c": "b"},
                "seeds": [{"seed": 0, "value": 40.0, "seconds": 1.0}, {"seed": 1, "value": 40.0, "seconds": 1.0}],
            },
        ],
    }
    f = tmp_path / "two.json"
    f.write_text(json.dumps(raw))
    tab = load_table(f)
    assert tab.best_key() == tab.key({"c": "b"}) and tab.regret(tab.key({"c": "a"})) == 10.0
    from vprsearch.replay.runner import OptimizerSpec

    runs = [simulate_table(tab, OptimizerSpec("grid"), s, 2) for s in range(12)]
    lucky = [r for r in runs if r.final_params == {"c": "a"}]
    fair = [r for r in runs if r.final_params == {"c": "b"}]
    assert lucky and fair
    assert all(r.final_observed == 0.0 and r.final_regret == 10.0 for r in lucky)
    assert all(r.final_regret == 0.0 for r in fair)


def test_specs_and_all_installed_optimizers():
    s = parse_spec("roa@frame=unit@n_agents=8")
    assert s.name == "roa" and s.options == {"frame": "unit", "n_agents": 8}
    assert s.label == "roa@frame=unit@n_agents=8"
    with pytest.raises(ValueError, match="is not key=value"):
        parse_spec("grid@shuffled")
    labels = [sp.label for sp in all_specs()]
    for want in (
        "roa@frame=centered",
        "roa@frame=unit",
        "grid@order=lexicographic",
        "grid@order=shuffled",
        "random",
        "sobol",
        "mcmc",
        "nlopt:direct_l",
    ):
        assert want in labels
    assert sum(lb.startswith("nlopt:") for lb in labels) >= 5
    import importlib.util

    if importlib.util.find_spec("optuna"):
        assert "optuna:tpe" in labels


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
    with pytest.raises(ValueError, match=r"^grid@order=spiral: optimizer 'grid': option order"):
        run_replay(tab, ["random", "grid@order=spiral"], 1, 5, tmp_path / "out")
    with pytest.raises(ValueError, match=r"^grid: --budget 17 is larger than the table's 16 "):
        run_replay(tab, ["random", "grid"], 1, 17, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing ran


@pytest.mark.skipif(not HAS_RUN_DIR, reason="Study(run_dir=...) not available yet")
def test_run_replay_folders_then_compare(tmp_path):
    from vprsearch.compare.bayes import SamplerSettings
    from vprsearch.compare.runner import compare_runs

    tab = load_table(_table_run(tmp_path, _space(points=7)))  # 49 grid points
    dirs = run_replay(tab, ["grid", "random", "sobol"], 2, 10, tmp_path / "replays")
    names = sorted(p.split("/")[-1] for p in dirs)
    assert names[:3] == ["toy-grid-s0", "toy-grid-s1", "toy-random-s0"]
    cmp, runs = compare_runs(dirs, sampler=SamplerSettings(steps=1500, burn=500))
    assert {o["name"] for o in cmp["optimizers"]} == {"grid", "random", "sobol"}
    # compute seconds come from the table: a run's total = sum of its entries' seconds
    for r in runs:
        lb = json.loads((tmp_path / "replays" / r.dir.split("/")[-1] / "leaderboard.json").read_text())
        want = sum(tab.lookup(t["params"]).seeds[0].seconds for t in lb["trials"] if t["repeat_of"] is None)
        assert r.seconds.sum() == pytest.approx(want)
    assert cmp["bayes"]["plackett_luce"] is not None


@pytest.mark.skipif(not HAS_RUN_DIR, reason="Study(run_dir=...) not available yet")
def test_table_from_real_grid_runs_with_two_seeds(tmp_path):
    """`vprsearch table` on what `vprsearch run` writes: two grid runs, two seeds per config."""
    from vprsearch.cli.replay import table_main

    space = Space.from_dict(
        {  # 3 x 3 = 9 configs
            "name": "fn",
            "objective": {"function": "sphere", "variant": "origin"},
            "params": {"x0": {"type": "float", "low": -2, "high": 2}, "x1": {"type": "float", "low": -1, "high": 3}},
            "grid": {"points": 3},
        }
    )
    dirs = []
    for seed in (0, 1):
        d = tmp_path / f"grid-s{seed}"
        Study(space, "grid", budget=9, seed=seed, run_dir=d, plots=False).run()
        dirs.append(str(d))
    out = tmp_path / "tables" / "toy.json"
    assert table_main(dirs, str(out), command="vprsearch table grid-s0 grid-s1") == 0
    tab = load_table(out)
    assert len(tab.configs) == 9 and all(len(c.seeds) == 2 for c in tab.configs.values())
    assert {s.seed for c in tab.configs.values() for s in c.seeds} == {
        t["seed"] for d in dirs for t in json.loads((Path(d) / "leaderboard.json").read_text())["trials"]
    }
    assert tab.provenance["runs"] == dirs
