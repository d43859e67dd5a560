"""Devices on the command line and in the study: --device/--precision/--deterministic/
--trials-per-gpu are runtime settings (not in the space's fingerprint, recorded in the
journal and the leaderboard), checked before anything is written, and a CUDA run pins
each worker to its own GPU. This machine has no GPU: CUDA is simulated by patching
torch.cuda in the driver; the spawned workers only report what they were given."""

from __future__ import annotations

import json
import os
from pathlib import Path

import device_tasks as D
import executor_tasks as T
import pytest
import torch
import yaml

from vprsearch.cli import main
from vprsearch.device import DeviceError, plan_devices
from vprsearch.executors import make_executor
from vprsearch.executors.base import ExecutorError
from vprsearch.executors.gpus import (
    GpuPlanError,
    gpu_for_worker,
    visible_gpu_ids,
    worker_gpus,
)
from vprsearch.executors.process import ProcessExecutor
from vprsearch.journal import Journal
from vprsearch.leaderboard.checks import validate_leaderboard
from vprsearch.objectives.vpr import fit as vpr_fit
from vprsearch.runtime import applied, current
from vprsearch.space.core import Space
from vprsearch.study import Study, execute_trial

ROOT = Path(__file__).resolve().parents[1]
FUNCTION_SPACE = ROOT / "search_spaces" / "functions" / "rastrigin.yaml"
no_gpu = pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
SPACE = {"name": "t", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": -1.0, "high": 1.0}}}
TINY = """\
name: tiny
objective: {model: forestsnet, score: bcr, direction: maximize, tiebreak: recall@1}
data: {dataset: synthetic, places: 12}
fixed: {image_size: [32, 32], epochs: 1, width: 8, stem: small, depth: 18, descriptor_dim: 32,
        mixer_layers: 1, batch_size: 16}
reference: {mode: fixed}
params:
  lr: {type: float, low: 1.0e-3, high: 1.0e-2, log: true}
"""


def _gpus(monkeypatch: pytest.MonkeyPatch, n: int) -> None:
    """Make torch in this process believe it sees ``n`` GPUs (nothing CUDA is ever run)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: n > 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: n)
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)


# ------------------------------------------------------------------ the assignment
def test_visible_gpus_are_named_as_the_driver_sees_them() -> None:
    assert visible_gpu_ids(2, None) == ["0", "1"]
    assert visible_gpu_ids(2, "3, 5") == ["3", "5"]
    assert visible_gpu_ids(1, "GPU-aaaa,GPU-bbbb") == ["GPU-aaaa"]  # CUDA stopped at a bad one
    assert visible_gpu_ids(0, None) == []


def test_each_worker_gets_a_gpu_round_robin_and_never_more_than_the_slots() -> None:
    assert [gpu_for_worker(i, ["0", "1"]) for i in range(4)] == ["0", "1", "0", "1"]
    assert worker_gpus(2, ["0", "1"]) == ["0", "1"]
    assert worker_gpus(1, ["0", "1"]) == ["0"]
    assert worker_gpus(4, ["2", "3"], trials_per_gpu=2) == ["2", "3", "2", "3"]
    with pytest.raises(
        GpuPlanError,
        match=r"--workers 3 on CUDA: 2 visible GPU\(s\) x "
        r"--trials-per-gpu 1 = 2 trial\(s\) at once; lower --workers to 2",
    ) as e:
        worker_gpus(3, ["0", "1"])
    assert "\n" not in str(e.value)
    with pytest.raises(GpuPlanError, match="no visible GPU"):
        worker_gpus(1, [])


def test_a_plan_on_two_simulated_gpus(monkeypatch: pytest.MonkeyPatch) -> None:
    _gpus(monkeypatch, 2)
    plan = plan_devices("cuda", executor="process", workers=2)
    assert plan.worker_gpus == ("0", "1") and plan.resolved == "cuda" and not plan.gpu_resource
    assert plan.worker_env() == [{"CUDA_VISIBLE_DEVICES": "0"}, {"CUDA_VISIBLE_DEVICES": "1"}]
    assert plan_devices(None, executor="process", workers=2).worker_gpus == ("0", "1")  # auto
    assert plan_devices("cuda", executor="serial").worker_gpus is None  # in the driver: cuda:0
    assert plan_devices("cuda", executor="dask", workers=2).gpu_resource
    det = plan_devices("cuda", deterministic=True, executor="process", workers=1)
    assert det.worker_env() == [{"CUDA_VISIBLE_DEVICES": "0", "CUBLAS_WORKSPACE_CONFIG": ":4096:8"}]
    with pytest.raises(GpuPlanError, match="--workers 3 on CUDA: 2 visible GPU"):
        plan_devices("cuda", executor="process", workers=3)
    assert plan_devices("cuda", executor="process", workers=3, trials_per_gpu=2).worker_gpus == ("0", "1", "0")
    with pytest.raises(GpuPlanError, match=r"--workers 2 on device cuda:1 \(one GPU\)"):
        plan_devices("cuda:1", executor="process", workers=2)
    with pytest.raises(DeviceError, match=r"device 'cuda:3': this machine has 2 visible GPU\(s\)"):
        plan_devices("cuda:3")
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "4,6")
    assert plan_devices("cuda", executor="process", workers=2).worker_gpus == ("4", "6")


def test_a_cuda_run_defaults_to_one_worker_per_gpu_slot(monkeypatch: pytest.MonkeyPatch) -> None:
    from vprsearch.study.devices import default_gpu_workers

    space = Space.from_dict(SPACE)
    _gpus(monkeypatch, 2)
    assert default_gpu_workers(space, {"device": "cuda", "trials_per_gpu": 1}, 16) == 2
    assert default_gpu_workers(space, {"device": "auto", "trials_per_gpu": 3}, 16) == 6
    assert default_gpu_workers(space, {"device": "cuda:1", "trials_per_gpu": 1}, 16) == 1
    assert default_gpu_workers(space, {"device": "cpu", "trials_per_gpu": 1}, 16) == 16
    assert default_gpu_workers(space, {}, 16) == 16  # nothing set: as before


def test_deterministic_can_be_turned_off_on_a_resume() -> None:
    from vprsearch.cli import build_parser

    parse = build_parser().parse_args
    assert parse(["run", "--deterministic"]).deterministic is True
    assert parse(["run", "--no-deterministic"]).deterministic is False
    assert parse(["run"]).deterministic is None  # a resume keeps the run's setting


def test_bf16_where_the_gpu_has_none_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    _gpus(monkeypatch, 1)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a, **k: "Old GPU")
    with pytest.raises(DeviceError, match="precision 'bf16': Old GPU has no bfloat16; use 16-mixed or 32"):
        plan_devices("cuda", "bf16")
    assert plan_devices("cuda", "16-mixed").precision == "16-mixed"


@no_gpu
def test_a_plan_on_this_cpu_machine() -> None:
    plan = plan_devices("cpu", "bf16", executor="process", workers=2)
    assert (plan.resolved, plan.precision, plan.worker_gpus, plan.worker_env()) == ("cpu", "bf16", None, None)
    with pytest.raises(DeviceError, match="device 'cuda': no CUDA GPU is visible"):
        plan_devices("cuda")
    with pytest.raises(DeviceError, match="precision '16-mixed' needs a CUDA device, not cpu"):
        plan_devices("cpu", "16-mixed")
    # an existing Dask scheduler's workers resolve the device themselves: names only here
    remote = plan_devices("cuda", executor="dask", workers=4, remote=True)
    assert remote.resolved == "remote" and remote.gpu_resource and remote.worker_gpus is None
    with pytest.raises(DeviceError, match="unknown; allowed"):
        plan_devices("tpu", remote=True)


# ------------------------------------------------------------------ the workers
def test_a_spawned_worker_gets_its_own_gpu_and_keeps_it_when_replaced(monkeypatch) -> None:
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "driver's")
    envs = [{"CUDA_VISIBLE_DEVICES": "0"}, {"CUDA_VISIBLE_DEVICES": "1"}]
    with ProcessExecutor(2, threads_per_worker=1, worker_env=envs) as ex:
        ex.submit(1, T.env, "CUDA_VISIBLE_DEVICES")
        ex.submit(2, T.env, "CUDA_VISIBLE_DEVICES")
        seen = {}
        while len(seen) < 2:
            for o in ex.wait(timeout=60):
                seen[o.worker.split(" ")[0]] = o.value
        assert seen == {"process-1": "0", "process-2": "1"}
        ex.submit(3, T.hard_exit, 3)  # slot 1's worker dies ...
        [o] = ex.wait(timeout=60)
        assert o.status == "failed" and o.worker.startswith("process-1")
        ex.submit(4, T.env, "CUDA_VISIBLE_DEVICES")  # ... and its replacement has GPU 0 again
        [o] = ex.wait(timeout=60)
        assert o.worker.startswith("process-1") and o.value == "0"
    assert os.environ["CUDA_VISIBLE_DEVICES"] == "driver's"  # the driver's own is untouched
    with pytest.raises(ValueError, match="one environment per worker"):
        ProcessExecutor(2, worker_env=envs[:1])
    with pytest.raises(ValueError, match="serial runs in the driver"):
        make_executor("serial", 1, worker_env=envs[:1])


def test_a_study_on_two_simulated_gpus_pins_its_workers(tmp_path, monkeypatch) -> None:
    _gpus(monkeypatch, 2)
    space = Space.from_dict(SPACE)
    study = Study(
        space,
        "random",
        budget=4,
        objective=D.where_am_i,
        executor="process",
        workers=2,
        device="cuda",
        deterministic=True,
        run_dir=tmp_path / "run",
        plots=False,
    )
    study.run()
    by_worker: dict[str, set] = {}
    for t in study.history:
        assert t.status == "ok", t.reason
        by_worker.setdefault(t.worker.split(" ")[0], set()).add(t.metrics["cvd"])
        assert t.metrics["runtime"] == {"device": "cuda", "deterministic": True}
        assert t.metrics["cublas"] == ":4096:8"  # in the worker's environment from its start
    assert by_worker.get("process-1", {"0"}) == {"0"} and by_worker.get("process-2", {"1"}) == {"1"}
    runtime = {
        "device": "cuda",
        "resolved": "cuda",
        "precision": "32",
        "deterministic": True,
        "trials_per_gpu": 1,
        "worker_gpus": ["0", "1"],
    }
    lb = json.loads((tmp_path / "run" / "leaderboard.json").read_text())
    validate_leaderboard(lb)
    assert lb["run"]["runtime"] == runtime
    meta = Journal(tmp_path / "run" / "journal.sqlite").meta()
    assert meta["runtime"] == runtime and meta["fingerprint"] == space.fingerprint()
    assert "CUBLAS_WORKSPACE_CONFIG" not in os.environ or os.environ["CUBLAS_WORKSPACE_CONFIG"]


def test_the_task_carries_the_runtime_settings_and_leaves_none_behind() -> None:
    task = {
        "objective": D.where_am_i,
        "params": {"x": 0.5},
        "seed": 0,
        "runtime": {"device": "cpu", "precision": "bf16"},
    }
    assert execute_trial(task)["runtime"] == {"device": "cpu", "precision": "bf16"}
    assert current() == {}
    assert execute_trial(dict(task, runtime=None))["runtime"] == {}


def test_runtime_settings_win_over_the_configuration() -> None:
    with applied({"device": "cpu", "precision": "bf16"}):
        assert vpr_fit._device_of({"device": "cuda:1", "precision": "32"}) == (torch.device("cpu"), "bf16")
    assert vpr_fit._device_of({"device": "cpu"}) == (torch.device("cpu"), "32")


def test_a_study_without_device_settings_is_as_before(tmp_path) -> None:
    study = Study(
        Space.from_dict(SPACE), "random", budget=2, objective=D.where_am_i, run_dir=tmp_path / "run", plots=False
    )
    study.run()
    assert study.devices is None and study.tasks.runtime is None
    assert "runtime" not in json.loads((tmp_path / "run" / "leaderboard.json").read_text())["run"]
    assert "runtime" not in Journal(tmp_path / "run" / "journal.sqlite").meta()


@pytest.mark.dask
def test_dask_private_cluster_pins_its_workers_and_asks_for_gpus() -> None:
    pytest.importorskip("distributed")
    envs = [{"CUDA_VISIBLE_DEVICES": "0"}, {"CUDA_VISIBLE_DEVICES": "1"}]
    with make_executor("dask", 2, worker_env=envs, gpu_resource=True) as ex:
        ex.submit(1, D.env_after, "CUDA_VISIBLE_DEVICES", 1.0)
        ex.submit(2, D.env_after, "CUDA_VISIBLE_DEVICES", 1.0)
        got = []
        while len(got) < 2:
            got += [o.value for o in ex.wait(timeout=60)]
        assert sorted(got) == ["0", "1"]  # one task per GPU resource: never both on one GPU
    no_gpu_resource = (
        r"none of its 1 worker\(s\) has one; start one worker per GPU with "
        r"CUDA_VISIBLE_DEVICES=<gpu> dask worker tcp://"
    )
    # a scheduler whose workers declare no GPU
    with make_executor("dask", 1) as plain, pytest.raises(ExecutorError, match=no_gpu_resource):
        make_executor("dask", 1, scheduler=plain.address, gpu_resource=True)


# ------------------------------------------------------------------ the command line
@no_gpu
@pytest.mark.parametrize(
    "flags, phrase",
    [
        (["--device", "cuda"], "device 'cuda': no CUDA GPU is visible"),
        (["--device", "cuda:3"], "device 'cuda:3': no CUDA GPU is visible"),
        (["--device", "cpu", "--precision", "16-mixed"], "precision '16-mixed' needs a CUDA device, not cpu"),
        (["--device", "tpu"], "device 'tpu': unknown; allowed: auto, cpu, cuda, cuda:N, mps"),
        (["--precision", "64"], "precision '64': unknown; allowed: 32, bf16, 16-mixed"),
        (["--trials-per-gpu", "0"], "--trials-per-gpu must be >= 1, got 0"),
    ],
)
def test_bad_device_flags_are_one_line_exit_2_nothing_written(tmp_path, capsys, flags, phrase) -> None:
    space = tmp_path / "tiny.yaml"
    space.write_text(TINY)
    run = tmp_path / "run"
    assert main(["run", "--space", str(space), "--run-dir", str(run), "--budget", "1", *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vprsearch: error: ") and phrase in err and "\n" not in err, err
    assert not run.exists()


@pytest.mark.parametrize(
    "gpus, flags, phrase",
    [
        (1, ["--device", "cuda:3"], "device 'cuda:3': this machine has 1 visible GPU(s), cuda:0..cuda:0"),
        (2, ["--device", "cuda", "--workers", "3"], "--workers 3 on CUDA: 2 visible GPU(s) x --trials-per-gpu 1"),
        (1, ["--device", "cuda:0", "--workers", "2"], "--workers 2 on device cuda:0 (one GPU)"),
    ],
)
def test_gpu_flags_beyond_the_simulated_machine_are_refused(tmp_path, capsys, monkeypatch, gpus, flags, phrase) -> None:
    _gpus(monkeypatch, gpus)
    space = tmp_path / "tiny.yaml"
    space.write_text(TINY)
    run = tmp_path / "run"
    assert main(["run", "--space", str(space), "--run-dir", str(run), "--budget", "1", *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vprsearch: error: ") and phrase in err and "\n" not in err, err
    assert not run.exists()


def test_device_flags_on_a_function_space_are_refused(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    assert main(["run", "--space", str(FUNCTION_SPACE), "--run-dir", str(run), "--device", "cpu"]) == 2
    assert "--device: a benchmark-function space trains no model" in capsys.readouterr().err
    assert not run.exists()


@no_gpu
def test_export_and_evaluate_check_their_device_first(tmp_path, capsys) -> None:
    out = tmp_path / "m.vprs"
    assert main(["export", str(tmp_path / "nope"), "--out", str(out), "--device", "cuda"]) == 2
    assert "device 'cuda': no CUDA GPU is visible" in capsys.readouterr().err and not out.exists()
    assert (
        main(
            [
                "evaluate",
                str(tmp_path / "nope"),
                "--data",
                str(tmp_path),
                "--data-format",
                "synthetic",
                "--device",
                "cuda:1",
            ]
        )
        == 2
    )
    assert "device 'cuda:1': no CUDA GPU is visible" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_run_records_its_device_and_resumes_with_other_settings(tmp_path, capsys) -> None:
    space = tmp_path / "tiny.yaml"
    space.write_text(TINY)
    run = tmp_path / "run"
    base = ["run", "--workers", "1", "--quiet"]
    assert (
        main(
            [
                *base,
                "--space",
                str(space),
                "--run-dir",
                str(run),
                "--budget",
                "1",
                "--device",
                "cpu",
                "--precision",
                "bf16",
            ]
        )
        == 0
    ), capsys.readouterr().err
    lb = json.loads((run / "leaderboard.json").read_text())
    validate_leaderboard(lb)
    [t] = lb["trials"]
    assert (t["metrics"]["device"], t["metrics"]["precision"]) == ("cpu", "bf16")
    assert "deterministic" not in t["metrics"]  # only recorded where it changes kernels (CUDA)
    assert lb["run"]["runtime"] == {
        "device": "cpu",
        "resolved": "cpu",
        "precision": "bf16",
        "deterministic": False,
        "trials_per_gpu": 1,
        "worker_gpus": None,
    }
    # a runtime setting: the space (and its fingerprint) is the one a run without flags has
    assert lb["run"]["space"]["fingerprint"] == Space.from_yaml(str(space)).fingerprint()
    # resumed "on another machine" in another precision: allowed, recorded, used
    assert main([*base, "--resume", str(run), "--budget", "2", "--precision", "32"]) == 0
    lb = json.loads((run / "leaderboard.json").read_text())
    assert sorted(t["metrics"]["precision"] for t in lb["trials"]) == ["32", "bf16"]
    assert lb["run"]["runtime"]["precision"] == "32"
    journal = Journal(run / "journal.sqlite")
    events = [e for e in journal.db.execute("SELECT kind FROM events")]
    assert ("runtime",) in events
    # a run started on a GPU and resumed here without --device: one line, with the way out
    journal.set_meta(runtime={**lb["run"]["runtime"], "device": "cuda", "resolved": "cuda"})
    n_events = len(events)
    journal.close()
    capsys.readouterr()
    assert main([*base, "--resume", str(run), "--budget", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert "device 'cuda': no CUDA GPU is visible" in err and "give --device/--precision" in err, err
    with Journal(run / "journal.sqlite") as j:
        assert len(list(j.db.execute("SELECT kind FROM events"))) == n_events  # nothing written
    # export checks the written file on the device; evaluate encodes there
    out = tmp_path / "m.vprs"
    assert main(["export", str(run), "--out", str(out), "--device", "cpu"]) == 0
    assert "checked: the exported file encodes on cpu (32-D descriptors)" in capsys.readouterr().out
    from vprsearch.deploy.records import evaluate_run_or_model

    res = evaluate_run_or_model(out, None, "synthetic", data_options={"places": 12}, device="cpu")
    assert res["device"] == "cpu" and 0.0 <= res["recall@1"] <= 1.0
    assert "device" not in evaluate_run_or_model(out, None, "synthetic", data_options={"places": 12})


@pytest.mark.parametrize(("gpus", "workers", "expected"), [(2, 2, ["0", "1"]), (2, 3, ["0", "1", "0"]), (1, 2, None)])
def test_a_parallel_model_run_without_device_flags_spreads_over_the_gpus(monkeypatch, gpus, workers, expected) -> None:
    """auto alone would put every worker on cuda:0: with two or more GPUs each worker
    gets its own, round robin (ceil(workers / GPUs) per GPU); one GPU stays as before."""
    from vprsearch.study import devices

    _gpus(monkeypatch, gpus)
    monkeypatch.setattr(devices, "nvidia_gpus_present", lambda: True)
    model = Space.from_dict(yaml.safe_load(TINY))
    study = Study(model, "random", budget=2, objective=D.where_am_i, executor="process", workers=workers)
    if expected is None:
        assert study.devices is None
    else:
        assert study.devices is not None and study.tasks.runtime is None
        assert list(study.devices.worker_gpus or ()) == expected
        assert study.devices.to_dict()["trials_per_gpu"] == -(-workers // gpus)
    assert Study(model, "random", budget=2, objective=D.where_am_i, workers=1).devices is None  # in the driver
    function = Space.from_dict(SPACE)  # a function trains nothing on a GPU
    assert Study(function, "random", budget=2, objective=D.where_am_i, executor="process", workers=2).devices is None


def test_nvidia_gpus_present_reads_cuda_visible_devices_first(monkeypatch) -> None:
    from vprsearch.study.devices import nvidia_gpus_present

    for value, present in (("0,1", True), ("", False), ("-1", False), ("GPU-abc", True)):
        monkeypatch.setenv("CUDA_VISIBLE_DEVICES", value)
        assert nvidia_gpus_present() is present
