"""vprsearch.compare.runner: summaries, target, ranks, anytime curves, report and schema."""

from __future__ import annotations

import inspect
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from vprsearch.compare.bayes import SamplerSettings
from vprsearch.compare.data import load_run_data
from vprsearch.compare.report import write_comparison_files
from vprsearch.compare.runner import SCHEMA_PATH, compare_main, compare_runs
from vprsearch.space.core import Space
from vprsearch.study import Study

FAST = SamplerSettings(walkers=32, steps=1500, burn=500, seed=0)


# ----------------------------------------------------- leaderboards by hand
def _trial(
    number: int,
    value: float | None,
    seconds: float,
    status: str = "ok",
    repeat_of: int | None = None,
    params: dict | None = None,
) -> dict:
    return {
        "number": number,
        "params": params or {"x": number},
        "x": [0.5],
        "seed": number,
        "status": status,
        "value": value,
        "loss": value,
        "tiebreak_value": None,
        "metrics": {},
        "seconds": seconds,
        "started": None,
        "finished": None,
        "repeat_of": repeat_of,
        "retry_of": None,
        "attempts": 1,
        "reason": None if status == "ok" else "boom",
        "worker": None,
    }


def write_leaderboard(
    run_dir: Path,
    *,
    optimizer: str,
    seed: int,
    trials: list[dict],
    direction: str = "minimize",
    fingerprint: str = "0123456789abcdef",
    space_name: str = "toy",
    score: str = "value",
    space: Space | None = None,
) -> Path:
    """A leaderboard.json following the run format (schema version 1), from trial dicts."""
    run_dir.mkdir(parents=True, exist_ok=True)
    sign = -1.0 if direction == "maximize" else 1.0
    ok = [t for t in trials if t["status"] == "ok"]
    ok_sorted = sorted(ok, key=lambda t: (sign * t["value"], t["number"]))
    rest = sorted([t for t in trials if t["status"] != "ok"], key=lambda t: t["number"])
    counts = {
        "trials": len(trials),
        "ok": len(ok),
        "failed": sum(t["status"] == "failed" for t in trials),
        "timeout": sum(t["status"] == "timeout" for t in trials),
        "pruned": sum(t["status"] == "pruned" for t in trials),
        "repeats": sum(t["repeat_of"] is not None for t in trials),
        "retries": 0,
        "running": 0,
    }
    lb = {
        "schema_version": 1,
        "run": {
            "name": run_dir.name,
            "dir": str(run_dir),
            "space": {"name": space_name, "fingerprint": fingerprint, "file": None},
            "objective": {"function": "sphere", "score": score, "direction": direction},
            "score": score,
            "direction": direction,
            "tiebreak": None,
            "optimizer": {"name": optimizer, "options": {}},
            "seed": seed,
            "budget": len(trials),
            "executor": "serial",
            "workers": 1,
            "versions": {},
            "git_commit": None,
            "machine": {"cores": 2, "platform": "test", "hostname": "test"},
            "started": "2026-01-01T00:00:00",
            "updated": "2026-01-01T00:00:00",
            "finished": True,
            "wall_seconds": 1.0,
        },
        "references": [],
        "best": ok_sorted[0] if ok_sorted else None,
        "counts": counts,
        "trials": ok_sorted + rest,
    }
    (run_dir / "leaderboard.json").write_text(json.dumps(lb))
    if space is not None:
        (run_dir / "space.yaml").write_text(space.to_yaml())
    return run_dir


def study_leaderboard(run_dir: Path, study: Study, optimizer: str) -> Path:
    """Leaderboard of a finished (serial, in-memory) Study, as the lead's run_dir writes it."""
    trials = []
    for t in study.history:
        sec = 0.0 if t.repeat_of is not None else float(t.metrics.get("seconds", t.seconds))
        d = _trial(t.number, t.value, sec, t.status, t.repeat_of, t.params)
        d["metrics"] = t.metrics
        trials.append(d)
    return write_leaderboard(
        run_dir,
        optimizer=optimizer,
        seed=study.seed,
        trials=trials,
        direction=study.space.direction,
        fingerprint=study.space.fingerprint(),
        space_name=study.space.name,
        score=study.space.objective.get("score", "value"),
        space=study.space,
    )


def _validate(cmp: dict) -> None:
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.Draft202012Validator(schema).validate(cmp)


# -------------------------------------------------------------------- tests
def test_hand_written_runs_target_reach_ranks_curves(tmp_path):
    # minimize. A: 5, 3, 1 (1 s each). B: 4, failed, 4 (repeat of 0), 2.
    a = write_leaderboard(
        tmp_path / "a", optimizer="A", seed=0, trials=[_trial(0, 5, 1), _trial(1, 3, 1), _trial(2, 1, 1)]
    )
    b = write_leaderboard(
        tmp_path / "b",
        optimizer="B",
        seed=0,
        trials=[_trial(0, 4, 2), _trial(1, None, 2, "failed"), _trial(2, 4, 0, repeat_of=0), _trial(3, 2, 2)],
    )
    cmp, _ = compare_runs([str(a), str(b)], sampler=FAST)
    _validate(cmp)
    assert cmp["score_range"] == {"min": 1.0, "max": 5.0}
    # target = best (1) + 1 % of the range (4) = 1.04, minimize
    assert cmp["target"]["value"] == pytest.approx(1.04)
    assert cmp["rope"]["value"] == pytest.approx(0.005 * 4)
    oa, ob = cmp["optimizers"]
    assert (oa["name"], ob["name"]) == ("A", "B")
    assert oa["reach"]["trials"] == [3] and oa["reach"]["seconds"] == [3.0]
    assert ob["reach"]["trials"] == [None] and ob["reach"]["fraction"] == 0.0
    assert oa["final"]["median"] == 1.0 and ob["final"]["median"] == 2.0
    assert ob["failures"]["failed"] == 1 and ob["failures"]["repeats"] == 1
    # the axis counts distinct evaluations: B's free repeat (trial 2) is not one, so B
    # spent 3 (4, failed, 2) and A 3; budgets 3 and 4 recorded (write_leaderboard: trials)
    assert oa["evaluations"] == {"median": 3.0, "min": 3, "max": 3, "values": [3]}
    assert ob["evaluations"]["values"] == [3] and ob["budget"] == 4
    # ranks per t (1 = best): t1 A5 vs B4 -> A 2, B 1; t2 A3 vs B4 -> A 1; t3 A1 vs B2 -> A 1
    assert cmp["ranks"]["mean_rank"]["A"] == [2.0, 1.0, 1.0]
    assert cmp["ranks"]["mean_rank"]["B"] == [1.0, 2.0, 2.0]
    assert oa["final_rank"] == 1.0
    assert cmp["anytime"]["trials"]["curves"]["A"]["median"] == [5.0, 3.0, 1.0]
    assert cmp["anytime"]["trials"]["curves"]["B"]["median"] == [4.0, 4.0, 2.0]
    # seconds grid 0..6 (B's total); at tau = 0 neither has a finished trial
    grid = np.array(cmp["anytime"]["seconds"]["grid"])
    assert grid[0] == 0 and grid[-1] == pytest.approx(6.0)
    sa = cmp["anytime"]["seconds"]["curves"]["A"]["median"]
    sb = cmp["anytime"]["seconds"]["curves"]["B"]["median"]
    assert sa[0] is None and sb[0] is None
    i = int(np.searchsorted(grid, 2.5))  # tau just above 2.4: A has done 2 trials
    assert sa[i] == 3.0 and sb[i] == 4.0
    assert sb[-1] == 2.0 and sa[-1] == 1.0


def test_maximize_and_given_target(tmp_path):
    dirs = []
    for opt, vals in (("hi", [0.2, 0.9]), ("lo", [0.1, 0.3])):
        for s in range(3):
            dirs.append(
                str(
                    write_leaderboard(
                        tmp_path / f"{opt}{s}",
                        optimizer=opt,
                        seed=s,
                        direction="maximize",
                        trials=[_trial(i, v + 0.01 * s, 1) for i, v in enumerate(vals)],
                    )
                )
            )
    cmp, _ = compare_runs(dirs, target=0.85, rope=0.01, sampler=FAST)
    _validate(cmp)
    hi, lo = cmp["optimizers"]
    assert hi["reach"]["trials"] == [2, 2, 2] and lo["reach"]["n_reached"] == 0
    assert hi["final"]["mean"] == pytest.approx(0.91)
    assert hi["final"]["sd"] == pytest.approx(np.std([0.9, 0.91, 0.92], ddof=1))
    pw = cmp["bayes"]["pairwise"][0]
    assert (pw["a"], pw["b"]) == ("hi", "lo") and pw["p_a_better"] > 0.9
    # upper band >= median >= lower band, in maximize units
    c = cmp["anytime"]["trials"]["curves"]["hi"]
    assert c["q75"][-1] >= c["median"][-1] >= c["q25"][-1]


def _function_space() -> Space:
    return Space.from_dict(
        {
            "name": "sphere2",
            "objective": {"function": "sphere", "variant": "origin"},
            "params": {"x": {"type": "float", "low": -5, "high": 5, "size": 2}},
            "grid": {"points": 5},
        }
    )


def test_compare_on_study_runs_report_and_schema(tmp_path):
    space = _function_space()
    dirs, finals = [], {}
    for opt in ("random", "sobol", "grid"):
        for seed in range(3):
            study = Study(space, opt, budget=25 if opt == "grid" else 16, seed=seed)
            study.run()
            finals.setdefault(opt, []).append(study.best.value)
            dirs.append(str(study_leaderboard(tmp_path / f"{opt}-s{seed}", study, opt)))
    cmp, runs = compare_runs(dirs, sampler=FAST)
    _validate(cmp)
    by = {o["name"]: o for o in cmp["optimizers"]}
    for opt, vals in finals.items():
        assert by[opt]["final"]["median"] == pytest.approx(float(np.median(vals)))
        assert by[opt]["final"]["values"] == pytest.approx(vals)
    # the ranks of all 9 runs at each t sum to 1 + ... + 9
    total = sum(3 * np.array(v, dtype=float) for v in cmp["ranks"]["mean_rank"].values())
    assert np.allclose(total, 45.0)
    pl = cmp["bayes"]["plackett_luce"]
    assert pl is not None and pl["blocks"] == "seed" and pl["n_blocks"] == 3
    assert sum(pl["p_best"].values()) == pytest.approx(1.0)
    assert len(cmp["bayes"]["pairwise"]) == 3
    for p in cmp["bayes"]["pairwise"]:
        assert p["p_a_better"] + p["p_equal"] + p["p_b_better"] == pytest.approx(1.0)
        d = p["diagnostics"]
        if d is not None:
            assert 0.05 < d["acceptance"] < 0.95
    out = write_comparison_files(cmp, tmp_path / "report")
    for name in ("comparison.json", "comparison.md", "anytime_trials.png", "anytime_seconds.png", "ranks.png"):
        f = out / name
        assert f.is_file() and f.stat().st_size > 0, name
    for name in ("anytime_trials.png", "anytime_seconds.png", "ranks.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    _validate(json.loads((out / "comparison.json").read_text()))
    md = (out / "comparison.md").read_text()
    assert "| random |" in md and "P(best)" in md and "BEST" in md


def test_mismatched_fingerprints_is_a_clear_error(tmp_path):
    a = write_leaderboard(
        tmp_path / "a", optimizer="A", seed=0, trials=[_trial(0, 1, 1)], fingerprint="aaaaaaaaaaaaaaaa"
    )
    b = write_leaderboard(
        tmp_path / "b", optimizer="B", seed=0, trials=[_trial(0, 1, 1)], fingerprint="bbbbbbbbbbbbbbbb"
    )
    with pytest.raises(ValueError) as e:
        compare_runs([str(a), str(b)], sampler=FAST)
    msg = str(e.value)
    assert f"{a} -> aaaaaaaaaaaaaaaa" in msg and f"{b} -> bbbbbbbbbbbbbbbb" in msg


def test_missing_or_invalid_leaderboard_names_the_folder(tmp_path):
    with pytest.raises(ValueError, match="nowhere: no leaderboard.json"):
        load_run_data(tmp_path / "nowhere")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "leaderboard.json").write_text('{"run": {}}')
    with pytest.raises(ValueError, match=r"bad: leaderboard.json is not a valid"):
        load_run_data(bad)
    with pytest.raises(ValueError, match="--rope"):
        a = write_leaderboard(tmp_path / "a", optimizer="A", seed=0, trials=[_trial(0, 1, 1)])
        compare_runs([str(a)], rope=-1.0)


def test_compare_main_json_to_stdout(tmp_path, capsys):
    dirs = [
        str(
            write_leaderboard(
                tmp_path / f"{o}{s}",
                optimizer=o,
                seed=s,
                trials=[_trial(0, 5.0 + 0.1 * s, 1), _trial(1, 1.0 + 0.1 * s + 2 * (o == "B"), 1)],
            )
        )
        for o in ("A", "B")
        for s in range(3)
    ]
    rc = compare_main(dirs, str(tmp_path / "out"), None, 0.1, True, steps=1500, burn=500)
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    _validate(printed)
    assert printed["rope"] == {"value": 0.1, "source": "given"}
    assert (tmp_path / "out" / "comparison.json").is_file()
    # minimize: A (1, 1.1, 1.2) beats B (3, 3.1, 3.2)
    assert printed["bayes"]["pairwise"][0]["p_a_better"] > 0.9


@pytest.mark.skipif(
    "run_dir" not in inspect.signature(Study.__init__).parameters, reason="Study(run_dir=...) not available yet"
)
def test_compare_on_run_folders_written_by_study(tmp_path):
    space = _function_space()
    dirs = []
    for opt in ("random", "sobol"):
        for seed in range(2):
            d = tmp_path / f"{opt}-s{seed}"
            Study(space, opt, budget=8, seed=seed, run_dir=str(d)).run()
            dirs.append(str(d))
    cmp, _ = compare_runs(dirs, sampler=FAST)
    _validate(cmp)
    assert [o["n_runs"] for o in cmp["optimizers"]] == [2, 2]
    assert all(math.isfinite(r["final"]) for r in cmp["runs"])
