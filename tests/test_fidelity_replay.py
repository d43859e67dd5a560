"""Replay of schedulers over per-epoch curve tables (vprsearch/replay/fidelity.py):
epoch accounting, table reading, determinism, and ASHA/Hyperband against full
fidelity on a synthetic table with a known best."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vprsearch.fidelity.spec import FidelitySpec
from vprsearch.replay.fidelity import compare_fidelity, curve_table, simulate_fidelity

E = 27
SPEC = FidelitySpec.from_dict({"scheduler": "asha", "min_epochs": 1, "max_epochs": E, "eta": 3})
BEST = {"x": 6, "y": 3}


def synthetic(seeds: int = 1, n: int = 10, noise: float = 0.005) -> list[dict]:
    """score_e = a_c (1 - exp(-e / tau_c)) + noise on an n x n grid; the best config
    (6, 3) has a = 0.9 and tau = 2, every other a ~ U(0.45, 0.8), tau ~ U(1, 5)."""
    rng = np.random.default_rng(0)
    e = np.arange(1, E + 1)
    out = []
    for x in range(n):
        for y in range(n):
            best = {"x": x, "y": y} == BEST
            a = 0.9 if best else 0.45 + 0.35 * rng.random()
            tau = 2.0 if best else 1.0 + 4.0 * rng.random()
            curves = [(a * (1 - np.exp(-e / tau)) + noise * rng.standard_normal(E)).tolist() for _ in range(seeds)]
            out.append(
                {"config": {"x": x, "y": y}, "curves": curves}
                if seeds > 1
                else {"config": {"x": x, "y": y}, "curve": curves[0]}
            )
    return out


@pytest.fixture(scope="module")
def table():
    return curve_table(synthetic())


def test_table_reading_formats_and_truth(table):
    assert len(table.configs) == 100 and table.space.names == ["x", "y"]
    assert table.epochs == E and table.direction == "maximize"
    best = int(np.argmax(table.means(E)))
    assert table.configs[best] == BEST and table.regret(best, E) == 0.0
    assert table.target(E) == 0.0  # one seed: no noise claimed
    multi = curve_table(synthetic(seeds=3, n=3))
    assert multi.curves[0].shape == (3, E) and multi.target(E) > 0
    v2 = {
        "direction": "minimize",
        "configs": [
            {"params": {"a": a}, "seeds": [{"seed": 0, "value": 1.0, "curve": [3.0, 2.0, a]}]} for a in (1.0, 0.5)
        ],
    }
    t2 = curve_table(v2)
    assert t2.direction == "minimize" and t2.configs[int(np.argmin(t2.means(3)))] == {"a": 0.5}
    assert t2.space.names == ["a"] and t2.lookup({"a": 1.0}) == 0


def test_a_replay_table_object_is_read(table):
    from vprsearch.replay.table_model import ConfigEntry, SeedEntry, Table

    configs = {
        (i,): ConfigEntry({"k": k}, [SeedEntry(0, 1.0, 1.0, curve=[0.1, 0.2 + i])]) for i, k in enumerate([4, 8])
    }
    t = Table(
        curve_table([{"config": {"k": k}, "curve": [0.0]} for k in (4, 8)]).space,
        [[4, 8]],
        configs,
        "recall@1",
        "maximize",
        "mem",
    )
    ct = curve_table(t)
    assert ct.configs == [{"k": 4}, {"k": 8}] and ct.means(2).tolist() == [0.2, 1.2]


@pytest.mark.parametrize(
    "entries, match",
    [
        ([{"config": {"x": 0}, "curve": [1.0]}, {"config": {"y": 1}, "curve": [1.0]}], "parameters"),
        ([{"config": {"x": 0, "y": 0}, "curve": [1.0]}, {"config": {"x": 1, "y": 1}, "curve": [1.0]}], "full grid"),
        ([{"config": {"x": 0}}], "needs 'curve'"),
        ([{"curve": [1.0]}], "needs 'config'"),
        ([{"config": {"x": 0}, "curve": []}], "non-empty"),
        ([{"config": {"x": 0}, "curve": [1.0]}, {"config": {"x": 0}, "curve": [2.0]}], "twice"),
        ([], "no entries"),
    ],
)
def test_bad_tables(entries, match):
    with pytest.raises(ValueError, match=match):
        curve_table(entries)


def test_curves_shorter_than_max_epochs_are_refused(table):
    s = FidelitySpec.from_dict({"scheduler": "sha", "min_epochs": 1, "max_epochs": 81})
    with pytest.raises(ValueError, match="fidelity.max_epochs 81 exceeds"):
        simulate_fidelity(table, s, "random", 0, 100)


def test_epoch_accounting_of_one_sha_bracket():
    """9 configs, rungs 1, 3, 9: one bracket costs 9*1 + 3*(3-1) + 1*(9-3) = 21 epochs
    (a promoted trial resumes from its checkpoint); full fidelity 9 per trial."""
    t = curve_table([{"config": {"c": c}, "curve": [c / 10.0] * 9} for c in range(9)])
    s = FidelitySpec.from_dict({"scheduler": "sha", "min_epochs": 1, "max_epochs": 9})
    run = simulate_fidelity(t, s, "grid", 0, 21)
    assert run.epochs_total == 21 and run.trials == 9 and run.complete == 1
    assert run.pruned == 8 and run.final_regret == 0.0 and run.epochs_to_target == 21
    full = simulate_fidelity(t, FidelitySpec("none", 1, 9, 3), "grid", 0, 81)
    assert full.epochs_total == 81 and full.trials == 9 and full.complete == 9
    assert full.epochs_to_target is not None and full.epochs_to_target % 9 == 0


def test_simulation_is_deterministic_and_seeds_differ(table):
    a = simulate_fidelity(table, SPEC, "random", 3, 800)
    b = simulate_fidelity(table, SPEC, "random", 3, 800)
    c = simulate_fidelity(table, SPEC, "random", 4, 800)
    assert a == b and a.regret != c.regret


def test_parallel_workers_consume_the_budget(table):
    run = simulate_fidelity(table, SPEC, "random", 0, 600, workers=4)
    assert 600 <= run.epochs_total < 600 + 4 * E and run.complete >= 1
    assert all(x <= y for x, y in zip(run.epochs, run.epochs[1:]))


def test_asha_and_hyperband_reach_the_best_with_far_fewer_epochs(table):
    """Random search, 8 seeds, 4000 epochs: epochs until the incumbent (best complete
    trial) is the table's best (regret 0.01 < the runner-up's gap)."""
    res = compare_fidelity(
        table, SPEC, ["random"], ["none", "asha", "hyperband"], seeds=8, epoch_budget=4000, target=0.01
    )["random"]
    full, asha, hb = res["none"], res["asha"], res["hyperband"]
    assert full["reached"] == asha["reached"] == hb["reached"] == 1.0
    assert asha["median_final_regret"] == 0.0 and hb["median_final_regret"] == 0.0
    assert asha["speedup_vs_full"] >= 3.0, res
    assert hb["speedup_vs_full"] >= 3.0, res
    assert asha["mean_trials"] > 5 * full["mean_trials"]


def test_roa_in_generation_mode(table):
    """ROA (a population optimizer) runs in generation mode: every member of a
    generation is told once (ROA refuses a second tell); it reaches the best with
    fewer epochs than ROA at full fidelity."""
    asha = [simulate_fidelity(table, SPEC, "roa", s, 2000, target=0.01) for s in range(4)]
    full = [simulate_fidelity(table, FidelitySpec("none", 1, E, 3), "roa", s, 2000, target=0.01) for s in range(4)]
    e_asha = np.median([math.inf if r.epochs_to_target is None else r.epochs_to_target for r in asha])
    e_full = np.median([math.inf if r.epochs_to_target is None else r.epochs_to_target for r in full])
    assert all(r.epochs_to_target is not None for r in asha)
    assert all(r.complete >= 1 and r.pruned > r.complete for r in asha)
    assert all(r.trials == r.complete + r.pruned for r in asha)
    assert e_asha * 3 <= e_full, (e_asha, e_full)
