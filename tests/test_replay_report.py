"""vprsearch.replay.report: within-noise target, regret, probabilities, end to end."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from vprsearch.cli.replay import replay_main
from vprsearch.compare.bayes import SamplerSettings
from vprsearch.replay.build import load_table
from vprsearch.replay.report import replay_markdown, replay_report
from vprsearch.replay.runner import OptimizerSpec, parse_spec
from vprsearch.space.core import Space

FAST = SamplerSettings(walkers=32, steps=1200, burn=400, seed=0)


def _space() -> Space:
    # 4 x 3 = 12 grid points
    return Space.from_dict(
        {
            "name": "tiny",
            "objective": {"function": "sphere"},
            "params": {
                "x0": {"type": "float", "low": -1.5, "high": 1.5},
                "x1": {"type": "categorical", "choices": [1, 2, 3]},
            },
            "grid": {"points": 4},
        }
    )


def _write(tmp_path, space: Space, values: dict[tuple, list[float]], name: str = "t.json"):
    """A version-2 table file: ``values[level indices]`` = the seeds' scores."""
    levels = space.grid_levels()
    configs = []
    for idx, vals in values.items():
        params = {n: lv[i] for n, lv, i in zip(space.names, levels, idx)}
        configs.append(
            {
                "params": params,
                "seeds": [
                    {
                        "seed": s,
                        "value": v,
                        "seconds": 10.0 + s,
                        "interval": [v - 1, v + 1],
                        "size_mib": 1.0,
                        "test": {"value": v + 0.5},
                        "curve": [v + 2, v + 1, v],
                    }
                    for s, v in enumerate(vals)
                ],
            }
        )
    raw = {
        "format": "vprsearch-table",
        "version": 2,
        "space": space.to_dict(),
        "fingerprint": space.fingerprint(),
        "score": "value",
        "direction": "minimize",
        "source": "test",
        "configs": configs,
    }
    f = tmp_path / name
    f.write_text(json.dumps(raw))
    return f


def _noisy(space: Space, seeds: int = 2, sd: float = 0.3) -> dict[tuple, list[float]]:
    """f = x0^2 + (x1 - 2)^2 plus N(0, sd^2) per seed."""
    rng = np.random.default_rng(1)
    levels = space.grid_levels()
    out = {}
    for idx in itertools.product(*(range(len(lv)) for lv in levels)):
        x0, x1 = levels[0][idx[0]], levels[1][idx[1]]
        out[idx] = [x0**2 + (x1 - 2) ** 2 + sd * float(rng.standard_normal()) for _ in range(seeds)]
    return out


def test_within_noise_target_on_a_hand_built_table(tmp_path):
    space = _space()
    vals = {idx: [10.0 + k] for k, idx in enumerate(itertools.product(range(4), range(3)))}
    # 1 seed everywhere: no noise estimate, the target is the best itself
    tab = load_table(_write(tmp_path, space, vals, "one.json"))
    t = tab.target()
    assert t["best_mean"] == 10.0 and t["tolerance"] == 0.0 and t["value"] == 10.0
    assert "claims no noise" in t["rule"]
    # the best config with 2 seeds (9, 11): its own standard error sd / sqrt(2) = 1
    vals2 = dict(vals)
    vals2[(0, 0)] = [9.0, 11.0]
    vals2[(3, 2)] = [20.0, 22.0, 24.0]  # another repeated config
    tab = load_table(_write(tmp_path, space, vals2, "two.json"))
    t = tab.target()
    assert t["best_mean"] == 10.0 and t["best_seeds"] == 2
    assert t["tolerance"] == pytest.approx(1.0) and t["value"] == pytest.approx(11.0)
    assert "standard error" in t["rule"]
    # pooled SD: (1 * 2 + 2 * 4) / (1 + 2) = 10 / 3
    assert tab.pooled_sd() == pytest.approx(math.sqrt(10 / 3))
    # the best config with 1 seed: the pooled seed SD of the repeated ones
    vals3 = dict(vals)
    vals3[(0, 1)] = [11.0, 13.0]  # sd sqrt(2)
    vals3[(3, 2)] = [20.0, 22.0, 24.0]  # sd 2
    tab = load_table(_write(tmp_path, space, vals3, "three.json"))
    t = tab.target()
    assert t["best_mean"] == 10.0 and t["best_seeds"] == 1
    assert t["tolerance"] == pytest.approx(math.sqrt(10 / 3)) and "pooled" in t["rule"]
    # regret uses means: (0, 1) has mean 12 -> regret 2 > tolerance 1.83; (0, 2) = 12 too
    assert tab.regret(tab.key({"x0": -1.5, "x1": 2})) == pytest.approx(2.0)
    # a maximised table: the target lies below the best
    raw = json.loads(_write(tmp_path, space, vals2, "max.json").read_text())
    raw["direction"] = "maximize"
    raw["space"]["objective"]["direction"] = "maximize"
    raw["fingerprint"] = Space.from_dict(raw["space"]).fingerprint()
    (tmp_path / "max.json").write_text(json.dumps(raw))
    t = load_table(tmp_path / "max.json").target()
    assert t["best_mean"] == 22.0 and t["tolerance"] == pytest.approx(2 / math.sqrt(3))
    assert t["value"] == pytest.approx(22.0 - 2 / math.sqrt(3))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_tiny_noisy_table_runs_end_to_end_through_the_report(tmp_path):
    space = _space()
    tab = load_table(_write(tmp_path, space, _noisy(space)))
    assert len(tab.configs) == 12 and all(len(c.seeds) == 2 for c in tab.configs.values())
    specs = [
        parse_spec(s)
        for s in ("grid@order=lexicographic", "grid@order=shuffled", "random", "roa@frame=centered", "roa@frame=unit")
    ]
    rep = replay_report(tab, specs, seeds=6, budget=8, sampler=FAST)
    json.dumps(rep, allow_nan=False)  # JSON-safe
    tol = rep["target"]["tolerance"]
    assert tol > 0 and rep["rope"]["value"] == tol
    names = [o["name"] for o in rep["optimizers"]]
    assert names == [s.label for s in specs]
    for o in rep["optimizers"]:
        assert o["runs"] == 6 and len(o["final_regret"]["values"]) == 6
        assert all(v >= 0 for v in o["final_regret"]["values"])
        assert 0 <= o["reach"]["fraction"] <= 1
        for t, _ in zip(o["reach"]["trials"], o["final_regret"]["values"]):
            assert t is None or 1 <= t <= 8
        # final regret = regret of the reported config's mean
        for params, fr in zip(o["final_configs"], o["final_regret"]["values"]):
            assert fr == pytest.approx(tab.regret(tab.key(params)))
    lex = rep["optimizers"][0]
    assert len(set(lex["final_regret"]["values"])) <= 2  # same configs, draws differ
    pl = rep["bayes"]["plackett_luce"]
    assert pl is not None and sum(pl["p_best"].values()) == pytest.approx(1.0)
    pw = rep["bayes"]["pairwise"]
    assert len(pw) == 10  # 5 headline optimizers
    for p in pw:
        assert p["p_a_better"] + p["p_equal"] + p["p_b_better"] == pytest.approx(1.0)
        assert 0 <= p["pl_p_a_above"] <= 1
    md = replay_markdown(rep)
    assert "| optimizer | reached | trials to reach" in md and "P(best)" in md
    assert "grid@order=shuffled" in md and "Pairwise on final regret" in md
    # the same replay seeds give the same report figures
    again = replay_report(tab, specs[:1], seeds=6, budget=8, sampler=FAST, pairs=[])
    assert again["optimizers"][0]["final_regret"] == lex["final_regret"]


def test_budgets_over_the_table_and_bad_orders(tmp_path, capsys):
    space = _space()
    tab = load_table(_write(tmp_path, space, _noisy(space)))
    with pytest.raises(ValueError) as e:
        replay_report(tab, [OptimizerSpec("grid", {"order": "shuffled"})], seeds=2, budget=13)
    assert str(e.value) == (
        "grid@order=shuffled: --budget 13 is larger than the table's 12 "
        "configurations and a grid asks each once; use --budget <= 12"
    )
    with pytest.raises(
        ValueError,
        match=r"^grid@order=spiral: optimizer 'grid': option order "
        r"must be one of \['lexicographic', 'shuffled'\], got 'spiral'$",
    ):
        replay_report(tab, [parse_spec("grid@order=spiral")], seeds=2, budget=5)
    with pytest.raises(ValueError, match=r"pair random/sobol: both must be replayed"):
        replay_report(tab, [parse_spec("random")], seeds=2, budget=5, pairs=[("random", "sobol")])
    rep = replay_report(
        tab, [parse_spec("random"), parse_spec("sobol")], seeds=3, budget=30, sampler=FAST, pairs=[("random", "sobol")]
    )
    assert rep["budget_notes"] and "with replacement" in rep["budget_notes"][0]
    assert all(o["evaluations"]["median"] <= 12 for o in rep["optimizers"])
    assert "Note: budget 30 is larger than the table's 12" in replay_markdown(rep)
    # the CLI entry writes replay.json and replay.md and prints the markdown
    out = tmp_path / "rep"
    assert replay_main(str(tmp_path / "t.json"), ["random", "grid@order=shuffled"], 2, 6, str(out), pairs=[]) == 0
    assert json.loads((out / "replay.json").read_text())["seeds"] == 2
    assert (out / "replay.md").read_text() in capsys.readouterr().out


def test_pairs_parse_with_colons_in_labels():
    from vprsearch.replay.runner import parse_pair

    assert parse_pair("optuna:tpe/grid@order=shuffled") == ("optuna:tpe", "grid@order=shuffled")
    with pytest.raises(ValueError, match=r"pair 'roa:grid': expected A/B"):
        parse_pair("roa:grid")
