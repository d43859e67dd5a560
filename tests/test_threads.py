"""Threads per worker travel with each task; a run leaves the process environment as it found it."""

from __future__ import annotations

import os

import pytest
import torch

from vprsearch.space.core import Space
from vprsearch.study import Study, execute_trial

SPACE = {"name": "t", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": -1.0, "high": 1.0}}}


def _threads_seen(params: dict) -> float:
    return float(torch.get_num_threads())


@pytest.fixture(autouse=True)
def _keep_torch_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_serial_run_applies_its_threads_and_leaves_no_environment_behind(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("VPRSEARCH_THREADS", raising=False)
    torch.set_num_threads(1)
    study = Study(Space.from_dict(SPACE), "random", budget=2, objective=_threads_seen, threads_per_worker=2)
    study.run()
    assert [t.value for t in study.history] == [2.0, 2.0]
    assert "VPRSEARCH_THREADS" not in os.environ


def test_the_task_carries_the_threads_and_an_explicit_value_beats_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("VPRSEARCH_THREADS", "3")
    task = {"objective": _threads_seen, "params": {"x": 0.0}, "seed": 0, "threads": 2}
    assert execute_trial(task) == 2.0
    assert execute_trial(dict(task, threads=None)) == 3.0  # the user's own, as a fallback
    assert os.environ["VPRSEARCH_THREADS"] == "3"


def test_an_existing_dask_scheduler_keeps_its_workers_threads() -> None:
    space = Space.from_dict(SPACE)
    serial = Study(space, "random", budget=1, objective=_threads_seen, threads_per_worker=2)
    assert serial.tasks.threads == 2
    remote = Study(
        space,
        "random",
        budget=1,
        objective=_threads_seen,
        threads_per_worker=2,
        executor="dask",
        scheduler="tcp://127.0.0.1:1",
    )
    assert remote.tasks.threads is None
