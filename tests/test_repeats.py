"""Seed repeats (``objective: {repeats: N}``): validation, the worker's N runs, their
mean and spread, the leaderboard's ``mean ± SD``, and a resume (issue 12)."""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

import numpy as np
import pytest

from vprsearch.errors import TrialFailed
from vprsearch.leaderboard.build import build_leaderboard
from vprsearch.leaderboard.checks import validate_leaderboard
from vprsearch.leaderboard.rank import judged_interval
from vprsearch.leaderboard.table import format_table
from vprsearch.space.core import Space
from vprsearch.space.file import SpaceError
from vprsearch.study import Study
from vprsearch.study.repeats import aggregate, repeat_seed
from vprsearch.study.worker import execute_rung

ROOT = Path(__file__).resolve().parents[1]
SPHERE = ROOT / "search_spaces" / "functions" / "sphere.yaml"
T_975_DF2 = 4.302652729911275  # Student's t quantile 0.975 at 2 degrees of freedom


def noisy(params: dict, seed: int = 0, trial_dir: str | None = None) -> dict:
    """Sphere plus seeded noise; writes its seed into its folder when it has one."""
    if trial_dir:
        Path(trial_dir).mkdir(parents=True, exist_ok=True)
        (Path(trial_dir) / "seed.txt").write_text(str(seed))
    noise = float(np.random.default_rng(seed).normal(0.0, 50.0))
    x = np.asarray(list(params.values()), dtype=float)
    return {"value": float(x @ x) + noise, "recall@1": 0.5, "size": 3}


def fails_third(params: dict, seed: int = 0, trial_dir: str | None = None) -> float:
    """A float score; raises TrialFailed in repeat 2 (its folder says which repeat it is)."""
    if trial_dir and trial_dir.endswith(str(Path("repeats") / "2")):
        raise TrialFailed("diverged at epoch 3")
    return noisy(params, seed)["value"]


def sphere(repeats: int | None = None, **extra) -> Space:
    raw = Space.from_yaml(SPHERE).to_dict()
    if repeats is not None:
        raw["objective"]["repeats"] = repeats
    raw.update(extra)
    return Space.from_dict(raw, source=str(SPHERE))


def run(space: Space, tmp: Path, name: str, objective=noisy, budget: int = 5, **kw) -> dict:
    Study(space, "random", budget=budget, seed=3, objective=objective, run_dir=tmp / name, plots=False, **kw).run()
    return json.loads((tmp / name / "leaderboard.json").read_text())


def rows(lb: dict) -> list[tuple]:
    """What a trial's row says apart from the clock and the worker."""
    return sorted((t["number"], t["params"], t["seed"], t["value"], t["status"], t["metrics"]) for t in lb["trials"])


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3"])
def test_bad_repeats_is_one_line_naming_file_and_key(tmp_path, bad):
    f = tmp_path / "space.yaml"
    f.write_text(
        "name: s\nobjective: {function: sphere, repeats: " + json.dumps(bad) + "}\n"
        "params: {x: {type: float, low: 0, high: 1}}\n"
    )
    with pytest.raises(SpaceError) as e:
        Space.from_yaml(f)
    msg = str(e.value)
    assert "\n" not in msg and str(f) in msg and "objective.repeats" in msg
    assert "integer >= 1" in msg and repr(bad) in msg


@pytest.mark.parametrize("objective", [{"function": "sphere"}, {"model": "forestsnet"}, {}])
def test_every_objective_kind_takes_repeats_and_one_is_the_default(objective):
    params = {"x": {"type": "float", "low": 0, "high": 1}}
    plain = Space.from_dict({"name": "s", "objective": dict(objective), "params": params})
    three = Space.from_dict({"name": "s", "objective": {**objective, "repeats": 3}, "params": params})
    one = Space.from_dict({"name": "s", "objective": {**objective, "repeats": 1}, "params": params})
    assert three.objective["repeats"] == 3 and "repeats" not in plain.objective
    assert one.fingerprint() == plain.fingerprint() != three.fingerprint()


# ------------------------------------------------------------------- the runs
def test_repeats_one_is_todays_trial(tmp_path):
    plain = run(sphere(), tmp_path, "plain")
    assert plain["counts"]["ok"] == 5 and "repeats" not in plain["trials"][0]["metrics"]
    assert rows(plain) == rows(run(sphere(repeats=1), tmp_path, "one"))


def test_three_repeats_record_mean_sd_and_values_of_the_derived_seeds(tmp_path):
    lb = run(sphere(repeats=3), tmp_path, "three")
    plain = {t["number"]: t for t in run(sphere(), tmp_path, "plain")["trials"]}
    for t in lb["trials"]:
        seeds = [t["seed"], repeat_seed(t["seed"], 1), repeat_seed(t["seed"], 2)]
        values = [noisy(t["params"], s)["value"] for s in seeds]
        rep = t["metrics"]["repeats"]
        assert rep["n"] == 3 and rep["seeds"] == seeds and rep["score"] == "value"
        assert rep["values"] == {"value": values}
        assert values[0] == plain[t["number"]]["value"]  # repeat 0 is the trial's own run
        assert t["value"] == pytest.approx(statistics.fmean(values), rel=1e-12)
        assert rep["sd"]["value"] == pytest.approx(statistics.stdev(values), rel=1e-12)
        assert rep["se"] == pytest.approx(statistics.stdev(values) / math.sqrt(3), rel=1e-12)
        assert t["repeats"] == {"n": 3, "sd": rep["sd"]["value"], "se": rep["se"]}
        assert t["metrics"]["size"] == 3 and isinstance(t["metrics"]["size"], int)  # equal runs: exact
        folder = tmp_path / "three" / "trials" / str(t["number"])
        written = [(folder / "seed.txt").read_text()] + [
            (folder / "repeats" / str(r) / "seed.txt").read_text() for r in (1, 2)
        ]
        assert written == [str(s) for s in seeds]


def test_repeat_seeds_are_deterministic_and_distinct(tmp_path):
    a, b = run(sphere(repeats=3), tmp_path, "a"), run(sphere(repeats=3), tmp_path, "b")
    assert rows(a) == rows(b)
    seeds = [s for t in a["trials"] for s in t["metrics"]["repeats"]["seeds"]]
    assert len(set(seeds)) == len(seeds) == 15
    assert [repeat_seed(7, r) for r in range(3)] == [7, repeat_seed(7, 1), repeat_seed(7, 2)]


def test_a_failing_repeat_fails_the_trial_naming_it(tmp_path):
    lb = run(sphere(repeats=3), tmp_path, "fail", objective=fails_third, budget=2, max_failures=None)
    for t in lb["trials"]:
        assert t["status"] == "failed" and t["value"] is None
        assert t["reason"] == f"repeat 2 of 3 (seed {repeat_seed(t['seed'], 2)}): diverged at epoch 3"


def test_a_fidelity_rung_refuses_repeats():
    task = {"space": {"objective": {"repeats": 2}}, "rung": {}, "objective": noisy}
    assert "not supported with a fidelity scheduler" in execute_rung(task)["__trial_failed__"]


def test_aggregate_of_other_metrics():
    runs = [
        {"bcr": 0.4, "bcr_ci": [0.3, 0.5], "flag": True, "ok": True, "note": "a", "part": 1.0, "seconds": 2.0},
        {"bcr": 0.6, "bcr_ci": [0.5, 0.7], "flag": False, "ok": True, "note": "b", "part": math.nan, "seconds": 3.0},
    ]
    out = aggregate(runs, [1, 2], "bcr")
    assert out["bcr"] == pytest.approx(0.5) and out["bcr_ci"] == pytest.approx([0.4, 0.6])
    assert out["flag"] is None and out["ok"] is True and out["note"] == "a" and out["part"] is None
    assert out["seconds"] == 5.0 and out["repeats"]["sd"] == {"bcr": pytest.approx(math.sqrt(0.02))}
    del runs[1]["seconds"]  # not reported by every run: the study's measured time counts
    assert "seconds" not in aggregate(runs, [1, 2], "bcr")


# --------------------------------------------------------------- leaderboard
def test_leaderboard_json_and_table_show_mean_and_sd(tmp_path):
    lb = run(sphere(repeats=3), tmp_path, "board")
    validate_leaderboard(lb)
    assert lb["run"]["objective"]["repeats"] == 3
    table = format_table(lb)
    assert "objective.repeats 3: each trial's value is the mean of 3 runs" in table
    best = lb["best"]
    sd = best["repeats"]["sd"]
    decimals = max(0, 1 - math.floor(math.log10(sd)))
    assert f"{best['value']:.{decimals}f} ± {sd:.{decimals}f} (n=3)" in table


def _trial(number: int, value: float, ci: list[float] | None, sd: float | None, n: int = 3) -> dict:
    metrics: dict = {"bcr": value}
    if ci is not None:
        metrics["bcr_ci"] = ci
    if sd is not None:
        metrics["repeats"] = {"n": n, "seeds": list(range(n)), "score": "bcr", "sd": {"bcr": sd}, "se": sd / n**0.5}
    return {"number": number, "status": "ok", "value": value, "loss": -value, "metrics": metrics}


def test_the_seed_spread_widens_the_interval_of_the_judgement():
    se = 0.03 / math.sqrt(3)
    t = _trial(0, 0.5, [0.45, 0.56], 0.03)
    lo, hi = judged_interval(t, "bcr", 0.5)
    s = T_975_DF2 * se
    assert lo == pytest.approx(0.5 - math.hypot(0.05, s)) and hi == pytest.approx(0.5 + math.hypot(0.06, s))
    assert judged_interval(_trial(1, 0.5, None, 0.03), "bcr", 0.5) == pytest.approx((0.5 - s, 0.5 + s))
    assert judged_interval(_trial(2, 0.5, [0.45, 0.56], None), "bcr", 0.5) == (0.45, 0.56)
    meta = {
        "name": "r",
        "dir": "/tmp/r",
        "space": {"name": "s", "fingerprint": "0" * 16, "file": None},
        "objective": {"score": "bcr", "direction": "maximize", "repeats": 3},
        "tiebreak": None,
        "optimizer": {"name": "random", "options": {}},
        "seed": 0,
        "budget": 2,
        "executor": "serial",
        "workers": 1,
        "started": "2026-01-01T00:00:00+00:00",
    }
    # intervals [0.45, 0.56] and [0.33, 0.44] do not overlap; the seed spread makes them
    apart = build_leaderboard(meta, [_trial(0, 0.5, [0.45, 0.56], None), _trial(1, 0.38, [0.33, 0.44], None)], [])
    close = build_leaderboard(meta, [_trial(0, 0.5, [0.45, 0.56], 0.03), _trial(1, 0.38, [0.33, 0.44], 0.03)], [])
    assert apart["top_indistinguishable"]["n"] == 1
    assert close["top_indistinguishable"]["trials"] == [0, 1]
    assert "seed spread" in close["top_indistinguishable"]["reason"]


# -------------------------------------------------------------------- resume
class _Interrupt(Exception):
    pass


def test_resumed_run_gives_the_uninterrupted_leaderboard(tmp_path):
    space = sphere(repeats=2)
    whole = run(space, tmp_path, "whole", budget=6)

    def stop_after_three(trial) -> None:
        if trial.number == 2:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        run(space, tmp_path, "cut", budget=6, callbacks=[stop_after_three])
    assert json.loads((tmp_path / "cut" / "leaderboard.json").read_text())["counts"]["ok"] == 3
    resumed = run(space, tmp_path, "cut", budget=6, resume=True)
    assert rows(resumed) == rows(whole)
    assert [t.get("repeats") for t in resumed["trials"]] == [t.get("repeats") for t in whole["trials"]]
    assert resumed["best"]["number"] == whole["best"]["number"]


def test_a_space_with_repeats_and_a_fidelity_scheduler_is_refused_before_anything_runs():
    raw = {
        "name": "r",
        "objective": {"function": "sphere", "repeats": 2},
        "fixed": {"epochs": 8},
        "params": {"x": {"type": "float", "low": 0, "high": 1}},
        "fidelity": {"scheduler": "asha", "min_epochs": 1, "max_epochs": 8},
    }
    with pytest.raises(SpaceError, match=r"f\.yaml: objective\.repeats: is not supported with a fidelity scheduler"):
        Space.from_dict(raw, source="f.yaml")
    raw["fidelity"]["scheduler"] = "none"  # the plain loop: allowed
    assert Space.from_dict(raw, source="f.yaml").objective["repeats"] == 2
