"""benchmarks/objective_noise.py: the seed-to-seed Spearman table, and a tiny resumable run."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import objective_noise as on

TINY_SPACE = """
name: tiny-noise
objective: {model: forestsnet, score: bcr, direction: maximize}
data: {dataset: synthetic, places: 24}
fixed: {image_size: [32, 32], epochs: 1, width: 8, stem: small, depth: 18, batch_size: 16,
        descriptor_dim: 32}
reference: {keys: [depth], mode: fixed, lr: 1.0e-3, batch_size: 16}
params:
  lr:           {type: float, low: 1.0e-3, high: 1.0e-2, log: true}
  mixer_layers: {type: int, low: 0, high: 2}
  code:         {type: categorical, choices: [float, sign]}
"""


def record(config, seed, r_b, *, r_f=0.6, s_f=1.0, s_b=0.25, status="ok"):
    """A result line with the fields the table reads; bcr is a stand-in monotone in R_B."""
    m = {
        "R_F": r_f,
        "R_B": r_b,
        "S_F": s_f,
        "S_B": s_b,
        "recall@1": r_b,
        "mae": r_b / s_b * 100,
        "bcr": 10 * r_b,
        "size_mib": s_b,
    }
    return {"config": config, "seed": seed, "status": status, "metrics": m if status == "ok" else None}


def by_score(rows):
    return {r["score"]: r for r in rows}


def test_identical_scores_between_seeds_give_one():
    recs = [record(c, s, 0.1 + 0.08 * c) for c in range(6) for s in (0, 1)]
    rows = by_score(on.spearman_table(recs, n_boot=200))
    assert set(rows) == {"bcr", "bcr_paper", "recall@1", "mae"}
    for r in rows.values():
        assert r["rho"] == pytest.approx(1.0) and r["n_configs"] == 6 and r["seeds"] == [0, 1]
        assert r["ci"] == pytest.approx([1.0, 1.0]) and r["passed"] and r["margin"] == pytest.approx(0.2)
        assert r["ci_vs_goal"] == "above"
    assert "pass by 0.20" in on.format_table(list(rows.values()))


def test_reversed_order_gives_minus_one():
    recs = [record(c, 0, 0.1 + 0.08 * c) for c in range(6)]
    recs += [record(c, 1, 0.5 - 0.08 * c) for c in range(6)]
    rows = by_score(on.spearman_table(recs, n_boot=200))
    for r in rows.values():
        assert r["rho"] == pytest.approx(-1.0) and not r["passed"]
        assert r["margin"] == pytest.approx(-1.8) and r["ci_vs_goal"] == "below"
    assert "missed by 1.80" in on.format_table(list(rows.values()))


def test_paper_eps_bcr_recomputed_from_the_stored_sizes_and_recalls():
    # reduction (1 - 0.25) / 1 = 0.75; loss 0.6 - 0.55 = 0.05 -> 15
    assert on.score_value(record(0, 0, 0.55)["metrics"], "bcr_paper") == pytest.approx(15.0)
    # a binary model better than its twin: the loss is floored at eps = 0.001 -> 750
    assert on.score_value(record(0, 0, 0.7)["metrics"], "bcr_paper") == pytest.approx(750.0)
    # a loss below eps is floored too: 0.75 / 0.001
    assert on.score_value(record(0, 0, 0.5995)["metrics"], "bcr_paper") == pytest.approx(750.0)
    # the stored noise-aware bcr is read as is
    assert on.score_value(record(0, 0, 0.55)["metrics"], "bcr") == pytest.approx(5.5)


def test_failed_configs_drop_out_and_more_seeds_average_the_pairs():
    recs = [record(c, s, 0.1 + 0.08 * c) for c in range(5) for s in (0, 1)]
    recs.append(record(5, 0, 0.9))
    recs.append(record(5, 1, 0.0, status="failed"))
    configs, seeds, values = on.score_matrix(recs, "recall@1")
    assert configs == [0, 1, 2, 3, 4] and seeds == [0, 1] and values.shape == (5, 2)
    # three seeds: pairs (0,1) = 1, (0,2) = -1, (1,2) = -1 -> mean -1/3
    three = [record(c, s, (0.1 + 0.08 * c) if s < 2 else (0.5 - 0.08 * c)) for c in range(5) for s in (0, 1, 2)]
    row = by_score(on.spearman_table(three, n_boot=100))["recall@1"]
    assert row["rho"] == pytest.approx(-1 / 3) and row["seeds"] == [0, 1, 2]
    # the bootstrap is deterministic in its seed
    _, _, vals = on.score_matrix(three, "mae")
    assert on.bootstrap_interval(vals, 100, seed=3) == on.bootstrap_interval(vals, 100, seed=3)


@pytest.mark.slow
def test_tiny_run_end_to_end_then_resume_trains_nothing(tmp_path, monkeypatch, capsys):
    space = tmp_path / "tiny.yaml"
    space.write_text(TINY_SPACE)
    out = tmp_path / "noise.jsonl"
    argv = [
        "--space",
        str(space),
        "--configs",
        "2",
        "--seeds",
        "0",
        "1",
        "--workers",
        "2",
        "--threads",
        "1",
        "--out",
        str(out),
        "--n-boot",
        "100",
        "--quiet",
    ]
    first = on.main(argv)
    assert first["trained"] == 4 and first["skipped"] == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert sorted((r["config"], r["seed"]) for r in lines) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert all(r["status"] == "ok" for r in lines), [r["error"] for r in lines]
    for r in lines:
        assert {
            "bcr",
            "recall@1",
            "mae",
            "R_F",
            "R_B",
            "S_F",
            "S_B",
            "bcr_floor_mode",
            "raw_pixels_recall_at_1",
        } <= set(r["metrics"])
        assert r["params"] == first["configs"][r["config"]] and r["sampler"] == "sobol"
    text = capsys.readouterr().out
    for what in (
        "2 configs x 2 seeds",
        "median seconds per trial",
        "raw-pixel baseline",
        "cores",
        "BCR, paper eps = 0.001",
        "Recall@1",
        "MAE",
        ">= 0.8",
    ):
        assert what in text, what

    # resume: nothing left to train, so no worker pool is even started
    def no_pool(*a, **k):
        raise AssertionError("the resumed run started training")

    monkeypatch.setattr(on, "ProcessPoolExecutor", no_pool)
    before = out.read_text()
    again = on.main(argv)
    assert again["trained"] == 0 and again["skipped"] == 4 and len(again["records"]) == 4
    assert out.read_text() == before
    assert "trained now 0, from the file 4" in capsys.readouterr().out
    # a file from another draw is refused, not mixed in
    with pytest.raises(SystemExit, match="sample_seed=0, this run has 1"):
        on.main(argv + ["--sample-seed", "1"])
