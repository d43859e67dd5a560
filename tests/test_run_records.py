"""Trial records (vprsearch/run_records.py): the run folder is read outside the deploy code."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from test_architecture import import_graph
from test_deploy import _fake_run

import vprsearch
from vprsearch import run_records

DEPLOY = Path(vprsearch.__file__).parent / "deploy"


def test_no_deploy_module_reads_the_leaderboard() -> None:
    graph = import_graph()
    for mod, edges in graph.items():
        if mod.startswith("vprsearch.deploy."):
            assert "vprsearch.leaderboard" not in edges, mod
            assert "vprsearch.run_records" not in edges, mod  # only the package's lazy front door
    for path in DEPLOY.glob("*.py"):
        strings = [n.value for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Constant)]
        assert not any(isinstance(s, str) and s == "leaderboard.json" for s in strings), path


def test_a_trial_record_is_the_entry_with_its_file_run_and_rank(tmp_path: Path) -> None:
    run, _ = _fake_run(tmp_path)
    record = run_records.read_trial_record(run, "best")
    assert record["number"] == 3 and record["params"] == {"width": 8} and record["is_best"]
    assert record["model_file"] == str(run / "trials" / "3" / "model.vprs")
    assert record["run_dir"] == str(run) and record["run"]["score"] == "recall@1"


def test_export_record_writes_what_export_trial_writes(tmp_path: Path) -> None:
    from vprsearch.deploy import export_record, export_trial

    run, _ = _fake_run(tmp_path)
    by_record = export_record(run_records.read_trial_record(run, 3), tmp_path / "a.vprs")
    by_folder = export_trial(run, 3, tmp_path / "b.vprs")
    for r in (by_record, by_folder):
        r["metadata"].pop("exported")  # a time stamp
    assert {**by_record, "path": None} == {**by_folder, "path": None}


def test_the_run_folder_forms_are_served_from_deploy() -> None:
    import vprsearch.deploy as deploy

    for name in ("export_trial", "resolve_trial_model", "export_main", "evaluate_model", "evaluate_main"):
        assert getattr(deploy, name) is getattr(run_records, name)
    with pytest.raises(AttributeError):
        deploy.no_such_name  # noqa: B018
