"""Trial records (vprsearch/deploy/records.py): the run folder is read outside the deploy code."""

from __future__ import annotations

import ast
from pathlib import Path

from test_architecture import import_graph
from test_deploy import _fake_run

import vprsearch
from vprsearch.deploy import records as run_records

DEPLOY = Path(vprsearch.__file__).parent / "deploy"


def test_no_deploy_module_reads_the_leaderboard() -> None:
    graph = import_graph()
    # deploy/records.py is the run-folder side; the other deploy modules take a trial record
    for mod, edges in graph.items():
        if mod.startswith("vprsearch.deploy.") and mod != "vprsearch.deploy.records":
            assert not any(e.startswith("vprsearch.leaderboard") for e in edges), mod
            assert "vprsearch.deploy.records" not in edges, mod
    for path in DEPLOY.glob("*.py"):
        if path.name == "records.py":
            continue
        strings = [n.value for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Constant)]
        assert not any(isinstance(s, str) and s == "leaderboard.json" for s in strings), path


def test_a_trial_record_is_the_entry_with_its_file_run_and_rank(tmp_path: Path) -> None:
    run, _ = _fake_run(tmp_path)
    record = run_records.read_trial_record(run, "best")
    assert record["number"] == 3 and record["params"] == {"width": 8} and record["is_best"]
    assert record["model_file"] == str(run / "trials" / "3" / "model.vprs")
    assert record["run_dir"] == str(run) and record["run"]["score"] == "recall@1"


def test_export_record_writes_what_export_trial_writes(tmp_path: Path) -> None:
    from vprsearch.deploy.export import export_record
    from vprsearch.deploy.records import export_trial

    run, _ = _fake_run(tmp_path)
    by_record = export_record(run_records.read_trial_record(run, 3), tmp_path / "a.vprs")
    by_folder = export_trial(run, 3, tmp_path / "b.vprs")
    for r in (by_record, by_folder):
        r["metadata"].pop("exported")  # a time stamp
    assert {**by_record, "path": None} == {**by_folder, "path": None}
