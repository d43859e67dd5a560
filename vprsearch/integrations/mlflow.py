"""A vprsearch run in MLflow: one parent run per run folder, a nested run per trial,
the best trial's packed model as an artifact.

* :func:`log_run` is the ``"mlflow"`` finish hook (``vprsearch run --track mlflow``,
  ``Study(finish_hooks=["mlflow"])``): at the end of a run it logs from the final
  leaderboard the run (optimizer, options, seed, budget, space, best value, counts),
  every trial (its parameters, value, loss, seconds and numeric metrics, its status
  as a tag and as the run's end state), and the best trial's ``model.vprs`` under
  the parent run's ``best_model/``.
* :class:`MlflowCallback` (``Study(callbacks=[MlflowCallback(run_dir)])``) logs each
  trial as it finishes, under the same parent; the finish hook then adds the rest.

Both find the parent by the tag ``vprsearch.run_dir`` and skip trials already logged
(tag ``vprsearch.trial``), so a resumed run adds only its new trials.

Where: ``tracking_uri`` if given, else ``MLFLOW_TRACKING_URI``, else a local SQLite
store in the run folder, ``sqlite:///<run_dir>/mlruns/mlflow.db``, with artifacts in
``<run_dir>/mlruns/artifacts`` (MLflow 3 keeps its file store, ``file:...``, in
maintenance mode behind ``MLFLOW_ALLOW_FILE_STORE=true``; a ``file:`` URI still works
with it). The experiment is ``experiment`` or ``MLFLOW_EXPERIMENT_NAME``, else
``vprsearch-<space name>``. MLflow is imported only here (``pip install vprsearch[mlflow]``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .common import IntegrationError

__all__ = ["MlflowCallback", "default_tracking_uri", "log_run"]

RUN_TAG, TRIAL_TAG = "vprsearch.run_dir", "vprsearch.trial"
END_STATE = {"ok": "FINISHED", "pruned": "KILLED"}  # failed, timeout: FAILED
_BATCH = 100  # MLflow takes at most 100 params (1000 metrics) per log_batch


def _mlflow() -> Any:
    try:
        import mlflow
    except ImportError as e:
        raise IntegrationError(
            "tracking with MLflow needs mlflow, which is not installed: pip install vprsearch[mlflow]"
        ) from e
    return mlflow


def default_tracking_uri(run_dir: str | Path) -> str:
    """``MLFLOW_TRACKING_URI``, else ``sqlite:///<run_dir>/mlruns/mlflow.db``."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    return f"sqlite:///{(Path(run_dir).resolve() / 'mlruns' / 'mlflow.db').as_posix()}"


def _flat_numbers(d: Any, prefix: str = "") -> Iterator[tuple[str, float]]:
    """Finite numeric leaves of nested dicts as ``("a.b", value)`` (bools, text, lists left out)."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _flat_numbers(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d):
        yield prefix, float(d)


def _text(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v, default=str)


class _Tracker:
    """The client, experiment and parent run of one run folder."""

    def __init__(self, run_dir: str | Path, space_name: str, tracking_uri: str | None, experiment: str | None):
        mlflow = _mlflow()
        self.entities = mlflow.entities
        self.run_dir = Path(run_dir).resolve()
        uri = tracking_uri or default_tracking_uri(self.run_dir)
        if uri.startswith("sqlite:///"):
            Path(uri[len("sqlite:///") :]).parent.mkdir(parents=True, exist_ok=True)
        self.client = mlflow.MlflowClient(tracking_uri=uri)
        name = experiment or os.environ.get("MLFLOW_EXPERIMENT_NAME") or f"vprsearch-{space_name}"
        found = self.client.get_experiment_by_name(name)
        if found is not None:
            self.experiment_id = found.experiment_id
        else:
            local = (
                None if tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") else self.run_dir / "mlruns" / "artifacts"
            )
            self.experiment_id = self.client.create_experiment(name, artifact_location=local and local.as_uri())
        self.parent = self._parent()
        self.logged = self._logged_trials()

    def _parent(self) -> Any:
        query = f"tags.`{RUN_TAG}` = '{self.run_dir}' and tags.`{TRIAL_TAG}` = 'run'"
        runs = self.client.search_runs([self.experiment_id], query, max_results=1)
        if runs:
            return runs[0]
        return self.client.create_run(
            self.experiment_id, run_name=self.run_dir.name, tags={RUN_TAG: str(self.run_dir), TRIAL_TAG: "run"}
        )

    def _logged_trials(self) -> set[int]:
        query = f"tags.`mlflow.parentRunId` = '{self.parent.info.run_id}'"
        runs = self.client.search_runs([self.experiment_id], query, max_results=50000)
        return {int(r.data.tags[TRIAL_TAG]) for r in runs if r.data.tags.get(TRIAL_TAG, "").isdigit()}

    def log(self, run_id: str, params: dict[str, Any], metrics: dict[str, float], tags: dict[str, str]) -> None:
        e = self.entities
        ps = [e.Param(k, _text(v)[:6000]) for k, v in params.items()]
        ms = [e.Metric(k, v, 0, 0) for k, v in metrics.items()]
        ts = [e.RunTag(k, v) for k, v in tags.items()]
        for i in range(0, max(len(ps), len(ms), len(ts), 1), _BATCH):
            self.client.log_batch(
                run_id, metrics=ms[i : i + _BATCH], params=ps[i : i + _BATCH], tags=ts[i : i + _BATCH]
            )

    def log_trial(self, trial: dict) -> bool:
        """One finished trial (a leaderboard entry or a Trial's fields) as a nested run; False if logged already."""
        number = int(trial["number"])
        if number in self.logged:
            return False
        tags = {"mlflow.parentRunId": self.parent.info.run_id, RUN_TAG: str(self.run_dir), TRIAL_TAG: str(number)}
        run = self.client.create_run(self.experiment_id, run_name=f"trial {number}", tags=tags)
        metrics = dict(_flat_numbers({k: trial.get(k) for k in ("value", "loss", "seconds")}))
        metrics.update(_flat_numbers(trial.get("metrics") or {}, "metrics"))
        status = str(trial.get("status"))
        info = {"vprsearch.status": status, "vprsearch.reason": _text(trial.get("reason") or "")}
        if trial.get("repeat_of") is not None:
            info["vprsearch.repeat_of"] = str(trial["repeat_of"])
        self.log(run.info.run_id, dict(trial.get("params") or {}), metrics, info)
        self.client.set_terminated(run.info.run_id, status=END_STATE.get(status, "FAILED"))
        self.logged.add(number)
        return True


def log_run(board: dict, run_dir: str | Path, *, tracking_uri: str | None = None, experiment: str | None = None) -> str:
    """The ``"mlflow"`` finish hook: the run, its trials and its best model (module docstring).

    Returns the parent run's id."""
    run = board.get("run") or {}
    tracker = _Tracker(run_dir, (run.get("space") or {}).get("name", "run"), tracking_uri, experiment)
    for trial in board.get("trials") or []:
        tracker.log_trial(trial)
    params = {
        "optimizer": (run.get("optimizer") or {}).get("name"),
        "optimizer_options": (run.get("optimizer") or {}).get("options", {}),
        "seed": run.get("seed"),
        "budget": run.get("budget"),
        "space": (run.get("space") or {}).get("name"),
        "space_fingerprint": (run.get("space") or {}).get("fingerprint"),
        "score": run.get("score"),
        "direction": run.get("direction"),
    }
    existing = tracker.client.get_run(tracker.parent.info.run_id).data.params
    params = {k: v for k, v in params.items() if v is not None and k not in existing}  # params are write-once
    best = board.get("best") or {}
    metrics = dict(_flat_numbers(board.get("counts") or {}, "counts"))
    metrics.update(_flat_numbers({"best_value": best.get("value"), "best_trial": best.get("number")}))
    tracker.log(tracker.parent.info.run_id, params, metrics, {"vprsearch.optimizer": str(params.get("optimizer", ""))})
    model = Path(run_dir) / "trials" / str(best.get("number")) / "model.vprs"
    if best and model.is_file():
        tracker.client.log_artifact(tracker.parent.info.run_id, str(model), "best_model")
    tracker.client.set_terminated(tracker.parent.info.run_id, status="FINISHED")
    return tracker.parent.info.run_id


def _space_name(run_dir: Path) -> str:
    """The space's name from the run folder's ``space.yaml`` ("run" without one)."""
    import yaml

    try:
        return str(yaml.safe_load((run_dir / "space.yaml").read_text())["name"])
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return "run"


class MlflowCallback:
    """A :class:`~vprsearch.study.Study` callback: each finished trial as a nested MLflow run, live.

    ``MlflowCallback(run_dir, tracking_uri=..., experiment=...)`` with the study's run
    folder; MLflow is opened at the first trial, the experiment named from the run's
    ``space.yaml`` (or ``space_name``) as the finish hook names it.
    """

    def __init__(
        self,
        run_dir: str | Path,
        *,
        space_name: str | None = None,
        tracking_uri: str | None = None,
        experiment: str | None = None,
    ):
        self.run_dir, self.space_name = Path(run_dir), space_name
        self.tracking_uri, self.experiment = tracking_uri, experiment
        self._tracker: _Tracker | None = None

    def __call__(self, trial: Any) -> None:
        if self._tracker is None:
            name = self.space_name or _space_name(self.run_dir)
            self._tracker = _Tracker(self.run_dir, name, self.tracking_uri, self.experiment)
        fields = ("number", "params", "status", "value", "loss", "metrics", "seconds", "reason", "repeat_of")
        self._tracker.log_trial({k: getattr(trial, k, None) for k in fields})
