"""A run in MLflow (vprsearch.integrations.mlflow): the "mlflow" finish hook, --track mlflow,
the per-trial callback; a function-space run logged to a file tracking URI in tmp_path."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

mlflow = pytest.importorskip("mlflow", reason="the MLflow hook needs mlflow (pip install vprsearch[mlflow])")

from vprsearch import Space, Study  # noqa: E402
from vprsearch.integrations.mlflow import MlflowCallback, log_run  # noqa: E402

SPACE = {
    "name": "quad",
    "objective": {"function": "sphere", "variant": "origin"},
    "params": {"x": {"type": "float", "low": -5.0, "high": 5.0, "size": 2}},
}


@pytest.fixture
def tracking(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    uri = (tmp_path / "mlruns").as_uri()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # MLflow 3 keeps the file store behind this
    return uri


def _runs(uri: str, experiment: str = "vprsearch-quad") -> tuple[list, list]:
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], max_results=1000)
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    return parents, children


def test_the_finish_hook_logs_the_run_its_trials_and_the_best_model(tmp_path: Path, tracking: str) -> None:
    run_dir = tmp_path / "run"
    Study(
        Space.from_dict(SPACE), "random", budget=6, seed=0, run_dir=run_dir, plots=False, finish_hooks=["mlflow"]
    ).run()
    board = json.loads((run_dir / "leaderboard.json").read_text())
    parents, children = _runs(tracking)
    assert len(parents) == 1 and len(children) == 6
    parent = parents[0]
    assert parent.data.params["optimizer"] == "random" and parent.data.params["seed"] == "0"
    assert parent.data.metrics["best_value"] == pytest.approx(board["best"]["value"])
    assert parent.info.status == "FINISHED" and {c.data.tags["mlflow.parentRunId"] for c in children} == {
        parent.info.run_id
    }
    by_number = {int(c.data.tags["vprsearch.trial"]): c for c in children}
    for t in board["trials"]:
        child = by_number[t["number"]]
        assert child.data.metrics["value"] == pytest.approx(t["value"])
        assert float(child.data.params["x0"]) == pytest.approx(t["params"]["x0"])
        assert child.data.tags["vprsearch.status"] == "ok" and child.info.status == "FINISHED"

    # the best model's packed file as an artifact; a second call adds no trial twice
    model = run_dir / "trials" / str(board["best"]["number"]) / "model.vprs"
    model.parent.mkdir(parents=True, exist_ok=True)
    model.write_bytes(b"VPRS packed model bytes")
    assert log_run(board, run_dir) == parent.info.run_id
    assert len(_runs(tracking)[1]) == 6
    local = mlflow.MlflowClient(tracking).download_artifacts(parent.info.run_id, "best_model/model.vprs", str(tmp_path))
    assert Path(local).read_bytes() == b"VPRS packed model bytes"


def test_the_callback_logs_trials_live_and_the_hook_adds_no_duplicates(tmp_path: Path, tracking: str) -> None:
    run_dir = tmp_path / "run"
    seen: list[int] = []
    callback = MlflowCallback(run_dir)

    def live(trial: object) -> None:
        callback(trial)
        seen.append(len(_runs(tracking)[1]))  # the trial is in MLflow when its callback returns

    study = Study(Space.from_dict(SPACE), "sobol", budget=4, seed=1, run_dir=run_dir, plots=False, callbacks=[live])
    study.finish_hooks.append("mlflow")
    study.run()
    assert seen == [1, 2, 3, 4]
    parents, children = _runs(tracking)
    assert len(parents) == 1 and len(children) == 4 and "best_value" in parents[0].data.metrics


def test_track_mlflow_on_the_command_line(tmp_path: Path, tracking: str) -> None:
    from vprsearch.cli import main

    space = tmp_path / "quad.yaml"
    space.write_text(Space.from_dict(SPACE).to_yaml())
    code = main(["run", "--space", str(space), "--optimizer", "random", "--budget", "3", "--run-dir",
                 str(tmp_path / "run"), "--track", "mlflow", "--quiet"])  # fmt: skip
    assert code in (0, None)
    parents, children = _runs(tracking)
    assert len(parents) == 1 and len(children) == 3


def test_an_unknown_tracker_is_refused_before_anything_runs(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from vprsearch.cli import main

    with pytest.raises(SystemExit) as e:
        main(["run", "--space", "x.yaml", "--track", "wandb", "--run-dir", str(tmp_path / "run")])
    assert e.value.code == 2 and "unknown tracker 'wandb'; known: mlflow" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
