"""benchmarks/suite.py: ``--suite-seed-start`` runs and scores instances S..S+n-1 only
(development instances 100.. kept apart from the evaluation instances 0..)."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(autouse=True)
def _bench_path(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(_BENCH))  # optimizers.py imports suite by its bare name


def _load(name: str):
    """benchmarks/NAME.py under its bare name (the worker pool pickles run_suite_job by it)."""
    return importlib.import_module(name)


def _args(tmp_path: Path, *extra: str):
    opt = _load("optimizers")
    return opt.parse_args(
        [
            "--suite",
            "--suite-optimizers",
            "random",
            "--suite-functions",
            "sphere",
            "--suite-variants",
            "asymmetric",
            "--suite-dim",
            "2",
            "--suite-budgets",
            "10",
            "--suite-out",
            str(tmp_path / "s.jsonl"),
            "--suite-table",
            str(tmp_path / "t.json"),
            *extra,
        ]
    )


def test_seed_start_runs_and_scores_only_its_instances(tmp_path: Path):
    suite = _load("suite")
    assert suite.run_suite(_args(tmp_path, "--suite-seeds", "2", "--suite-seed-start", "100")) == 0
    runs = [json.loads(line) for line in (tmp_path / "s.jsonl").read_text().splitlines()]
    assert sorted(r["seed"] for r in runs) == [100, 101]
    rows = json.loads((tmp_path / "t.json").read_text())["rows"]
    assert rows[0]["runs"] == 2 and rows[0]["seeds"] == 2
    # instances 0..1 are other problems: nothing of 100..101 is scored for them
    assert suite.run_suite(_args(tmp_path, "--suite-seeds", "2", "--suite-report-only")) == 0
    assert json.loads((tmp_path / "t.json").read_text())["rows"][0]["runs"] == 0


def test_a_negative_seed_start_is_refused(tmp_path: Path):
    suite = _load("suite")
    with pytest.raises(SystemExit, match="suite-seed-start"):
        suite.run_suite(_args(tmp_path, "--suite-seeds", "1", "--suite-seed-start", "-1"))
