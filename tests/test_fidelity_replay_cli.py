"""``vprsearch replay --fidelity``: a scheduler against full fidelity on a tiny hand-built
table of per-epoch curves (vprsearch/replay/fidelity_report.py, replay_cli.fidelity_replay_main):
the figures, the Bayesian comparison, the files, and the one-line errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vprsearch.cli import main
from vprsearch.compare.bayes import SamplerSettings
from vprsearch.fidelity.spec import FidelitySpec
from vprsearch.replay.fidelity import compare_fidelity, curve_table
from vprsearch.replay.fidelity_report import fidelity_markdown, fidelity_report
from vprsearch.space.core import Space

E = 9
FAST = SamplerSettings(walkers=32, steps=1200, burn=400, seed=0)


def _entries(n: int = 5, seeds: int = 2) -> list[dict]:
    """n x n configs; score_e = a (1 - exp(-e / 2)) + noise, curves that never cross:
    config (3, 1) has a = 0.9, the others a = 0.3 + 0.05 (x + y) (at most 0.7)."""
    rng = np.random.default_rng(0)
    e = np.arange(1, E + 1)
    out = []
    for x in range(n):
        for y in range(n):
            a = 0.9 if (x, y) == (3, 1) else 0.3 + 0.05 * (x + y)
            out.append(
                {
                    "config": {"x": x, "y": y},
                    "curves": [
                        (a * (1 - np.exp(-e / 2.0)) + 0.002 * rng.standard_normal(E)).tolist() for _ in range(seeds)
                    ],
                }
            )
    return out


def _v2(tmp_path, curves: bool = True):
    """The same table as a version-2 file (what `vprsearch table` writes)."""
    space = Space.from_dict(
        {
            "name": "tiny",
            "objective": {"model": "forestsnet", "score": "recall@1"},
            "params": {
                "x": {"type": "categorical", "choices": list(range(5))},
                "y": {"type": "categorical", "choices": list(range(5))},
            },
            "grid": {"points": 5},
        }
    )
    configs = [
        {
            "params": e["config"],
            "seeds": [
                {"seed": s, "value": c[-1], "seconds": 1.0, "curve": c if curves else None}
                for s, c in enumerate(e["curves"])
            ],
        }
        for e in _entries()
    ]
    raw = {
        "format": "vprsearch-table",
        "version": 2,
        "space": space.to_dict(),
        "fingerprint": space.fingerprint(),
        "score": "recall@1",
        "direction": "maximize",
        "source": "test",
        "configs": configs,
    }
    f = tmp_path / ("curves.json" if curves else "flat.json")
    f.write_text(json.dumps(raw))
    return f


def test_report_figures_match_the_simulation_and_the_scheduler_wins():
    table = curve_table(_entries())
    spec = FidelitySpec.from_dict({"scheduler": "asha", "min_epochs": 1, "max_epochs": E})
    rep = fidelity_report(table, spec, optimizers=["random"], seeds=8, epoch_budget=25 * E, sampler=FAST)
    raw = compare_fidelity(table, spec, ["random"], ["none", "asha"], 8, 25 * E, target=table.target(E))["random"]
    o = rep["optimizers"][0]
    assert o["name"] == "random" and rep["fidelity"]["rungs"] == [1, 3, 9]
    for mode in ("none", "asha"):
        got = o[mode]["epochs_to_target"]["values"]
        assert got == raw[mode]["epochs_to_target"]
        reached = [v for v in got if v is not None]
        assert o[mode]["n_reached"] == len(reached)
        finite = np.array([math.inf if v is None else v for v in got])
        assert o[mode]["epochs_to_target"]["median"] == np.median(finite)
    assert o["none"]["n_reached"] == 8 and o["asha"]["n_reached"] == 8
    assert o["epochs_ratio"] == (o["asha"]["epochs_to_target"]["median"] / o["none"]["epochs_to_target"]["median"])
    assert o["speedup"] == pytest.approx(1 / o["epochs_ratio"]) and o["speedup"] > 1.5
    b = o["bayes"]
    assert b["p_fewer"] + b["p_equal"] + b["p_more"] == pytest.approx(1.0)
    assert b["p_fewer"] > 0.6 and 0.0 <= b["p_speedup_at_least"] <= b["p_fewer"]
    assert o["asha"]["final_regret"]["median"] == 0.0
    assert o["asha"]["trials_mean"] > o["none"]["trials_mean"]
    md = fidelity_markdown(rep)
    assert "| random | asha | 8/8 |" in md and "| random | full | 8/8 |" in md


def test_cli_writes_json_and_markdown(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(
        [
            "replay",
            "--table",
            str(_v2(tmp_path)),
            "--fidelity",
            "hyperband",
            "--optimizers",
            "random,sobol",
            "--seeds",
            "3",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    rep = json.loads((out / "fidelity_replay.json").read_text())
    md = (out / "fidelity_replay.md").read_text()
    assert [o["name"] for o in rep["optimizers"]] == ["random", "sobol"]
    assert rep["fidelity"]["scheduler"] == "hyperband" and rep["epoch_budget"] == 25 * E
    assert rep["fidelity"]["max_epochs"] == E and rep["fidelity"]["min_epochs"] == 1
    assert rep["target"]["best_params"] == {"x": 3, "y": 1} and rep["seeds"] == 3
    for o in rep["optimizers"]:
        assert set(o) >= {"none", "hyperband", "epochs_ratio", "bayes"}
        assert len(o["hyperband"]["epochs_to_target"]["values"]) == 3
    assert "| sobol | hyperband |" in md and md in capsys.readouterr().out


def test_default_optimizers_are_roa_random_sobol(tmp_path):
    out = tmp_path / "o"
    assert (
        main(
            [
                "replay",
                "--table",
                str(_v2(tmp_path)),
                "--fidelity",
                "sha",
                "--seeds",
                "1",
                "--budget",
                "60",
                "--min-epochs",
                "3",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    rep = json.loads((out / "fidelity_replay.json").read_text())
    assert [o["name"] for o in rep["optimizers"]] == ["roa", "random", "sobol"]
    assert rep["fidelity"]["rungs"] == [3, 9] and rep["epoch_budget"] == 60


@pytest.mark.parametrize(
    "extra, what",
    [
        (["--min-epochs", "5", "--max-epochs", "3"], "--min-epochs 5 must be <= --max-epochs 3"),
        (["--min-epochs", "12"], "--min-epochs 12 must be <= max_epochs 9"),
        (["--eta", "1"], "--eta 1: must be an integer >= 2"),
        (["--max-epochs", "27"], "--max-epochs 27 exceeds the table's curves (9 epochs)"),
        (["--optimizers", "nope"], "nope"),
    ],
)
def test_bad_flags_are_one_line_errors(tmp_path, capsys, extra, what):
    out = tmp_path / "never"
    rc = main(["replay", "--table", str(_v2(tmp_path)), "--fidelity", "asha", "--out", str(out), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and what in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_a_table_without_curves_is_a_one_line_error(tmp_path, capsys):
    rc = main(["replay", "--table", str(_v2(tmp_path, curves=False)), "--fidelity", "asha"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "per-epoch" in err and "flat.json" in err


def test_fidelity_flags_without_fidelity_and_budget_without_it(tmp_path, capsys):
    f = str(_v2(tmp_path))
    assert main(["replay", "--table", f, "--eta", "3", "--budget", "5"]) == 2
    assert "--eta needs --fidelity" in capsys.readouterr().err
    assert main(["replay", "--table", f]) == 2
    assert "needs --budget" in capsys.readouterr().err
