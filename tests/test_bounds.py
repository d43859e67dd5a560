"""Upper bounds (vprsearch/limits.py, docs/guide/limits.md): each size a user types is refused
in one line naming the key, the value and the limit, before anything is allocated; the CLI
cases exit 2 with nothing written; a fixed configuration trains as one trial."""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from vprsearch import limits
from vprsearch.cli import main
from vprsearch.space.core import Space
from vprsearch.space.file import SpaceError

ROOT = Path(__file__).resolve().parents[1]
FORESTSNET = str(ROOT / "search_spaces" / "forestsnet.yaml")
SPHERE = "name: sph\nobjective: {function: sphere}\nparams:\n  x: {type: float, low: -5, high: 5, size: 3}\n"
TINY = """\
name: tiny
objective: {model: forestsnet, score: recall@1, direction: maximize}
data: {dataset: synthetic, places: 12}
fixed: {image_size: [32, 32], epochs: 1, width: 8, stem: small, depth: 18, descriptor_dim: 32,
        mixer_layers: 1, batch_size: 16}
reference: {mode: fixed}
params:
  lr: {type: float, low: 1.0e-3, high: 1.0e-2, log: true}
  code: {type: categorical, choices: [float, bits]}
"""


def _file(tmp: Path, text: str, name: str = "space.yaml") -> str:
    (tmp / name).write_text(text)
    return str(tmp / name)


def _png(path: Path, value: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((16, 16, 3), value, np.uint8))


def _sequence(tmp: Path, frames: int = 30) -> Path:
    root = tmp / "data"
    for cond in ("summer", "winter"):
        for i in range(frames):
            _png(root / cond / f"f{i:03d}.png", (i * 7) % 200 + 30)
    return root


# ------------------------------------------------------------------ space files
@pytest.mark.parametrize(
    "params, phrases",
    [
        ("  x: {type: float, low: -1, high: 1, size: 100000000}\n", ["params.x.size", "100000000", "limit of 1000"]),
        (
            "  x: {type: float, low: -1, high: 1, size: 999}\n  y: {type: float, low: -1, high: 1, size: 2}\n",
            ["params", "1001 parameters", "limit of 1000"],
        ),
        ("  c: {type: categorical, choices: [" + ", ".join(map(str, range(1001))) + "]}\n", ["1001 choices"]),
        (
            "  x: {type: float, low: -1.0e5, high: 1}\n",
            ["params.x.low", "YAML 1.1 reads -1.0e5 as a string", "-1.0e+05"],
        ),
    ],
)
def test_space_sizes_are_bounded(tmp_path: Path, params: str, phrases: list[str]) -> None:
    path = _file(tmp_path, "objective: {function: sphere}\nparams:\n" + params)
    with pytest.raises(SpaceError) as e:
        Space.from_yaml(path)
    for phrase in phrases:
        assert phrase in str(e.value), (phrase, str(e.value))


def test_a_large_space_file_is_refused_before_parsing(tmp_path: Path) -> None:
    path = tmp_path / "big.yaml"
    path.write_text(SPHERE + "#" * (8 * limits.MAX_SPACE_FILE_BYTES))  # 8 MiB of comment
    t = time.perf_counter()
    with pytest.raises(SpaceError, match="larger than the 1024 KiB limit"):
        Space.from_yaml(path)
    assert time.perf_counter() - t < 1.0


def test_a_name_with_a_nul_or_too_long_is_refused() -> None:
    base = {"objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": 0, "high": 1}}}
    with pytest.raises(SpaceError, match="printable"):
        Space.from_dict({**base, "name": "a\0b"})
    with pytest.raises(SpaceError, match="101 characters, above the limit of 100"):
        Space.from_dict({**base, "name": "n" * 101})


# ------------------------------------------------------------------ the machine
def test_workers_and_threads_against_this_machine(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert limits.workers_problem(8, "process", None) is None
    assert "limit of 8 for this machine" in limits.workers_problem(9, "process", None)
    assert "limit of 8" in limits.workers_problem(9, "dask", None)  # a local cluster runs here
    assert limits.workers_problem(9, "dask", "tcp://10.0.0.1:8786") is None
    assert limits.threads_problem(2) is None and "2 cores" in limits.threads_problem(3)
    assert limits.budget_problem(limits.MAX_BUDGET) is None and limits.budget_problem(limits.MAX_BUDGET + 1)


def test_a_path_component_longer_than_the_file_system_allows(tmp_path: Path) -> None:
    assert limits.path_problem(tmp_path / "run") is None
    assert "300 bytes is longer" in limits.path_problem(tmp_path / ("a" * 300))


def test_decoding_more_than_the_memory_limit_is_refused_before_it_starts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from vprsearch.data.formats import base as formats_base
    from vprsearch.data.formats.base import DataError, read_images

    files = [tmp_path / f"{i}.png" for i in range(3)]
    for f in files:
        _png(f, 100)
    assert read_images(files, (16, 16)).shape == (3, 16, 16, 3)
    monkeypatch.setattr(formats_base, "memory_limit", lambda: 2 * 3 * 16 * 16 * 3 - 1)  # one byte short
    with pytest.raises(DataError, match="3 images at 16x16 need"):
        read_images(files, (16, 16))


# ------------------------------------------------------------------ the model estimate
def test_the_meta_estimate_counts_the_real_models_parameters() -> None:
    import torch

    from vprsearch.objectives.model_estimate import estimate_model
    from vprsearch.vpr.build import build_model

    cfg = {"depth": 18, "width": 8, "stem": "small", "image_size": [32, 32], "descriptor_dim": 32, "mixer_layers": 1}
    est = estimate_model("forestsnet", cfg, (32, 32))
    real = build_model("forestsnet", cfg, num_places=4)
    assert est.params == sum(p.numel() for p in real.parameters())
    outputs = [0]
    hooks = [
        m.register_forward_hook(lambda _m, _i, o: outputs.__setitem__(0, outputs[0] + o.numel()))
        for m in real.modules()
        if not list(m.children())
    ]
    with torch.no_grad():
        real(torch.zeros(1, 3, 32, 32))
    for h in hooks:
        h.remove()
    assert est.activations == outputs[0]
    assert est.train_bytes(16) == 16 * est.params + 8 * est.activations * 16  # the docstring's formula


# ------------------------------------------------------------------ the CLI, exit 2 and nothing written
def _data_zero_byte(tmp: Path) -> list[str]:
    root = _sequence(tmp)
    (root / "winter" / "f005.png").write_bytes(b"")
    return ["--data", str(root), "--data-format", "sequence"]


def _data_counts_differ(tmp: Path) -> list[str]:
    root = _sequence(tmp)
    (root / "winter" / "f029.png").unlink()
    return ["--data", str(root), "--data-format", "sequence"]


def _data_corrupt(tmp: Path) -> list[str]:
    root = _sequence(tmp)
    (root / "summer" / "f003.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    return ["--data", str(root), "--data-format", "sequence"]


def _data_layout(tmp: Path) -> list[str]:
    root = tmp / "data"
    for side in ("query", "ref"):
        for i in range(5):
            _png(root / side / f"{i:07d}.png", 50 + i)
    return ["--data", str(root), "--data-format", "sequence"]


CLI_CASES = {
    "set_width": (lambda t: ["--set", "width=100000"], ["--set width=100000", "[1, 4096]"]),
    "set_code": (lambda t: ["--set", "code=rot13"], ["--set code=rot13", "must be one of float"]),
    "set_epochs": (lambda t: ["--set", "epochs=-1"], ["--set epochs=-1", "[0, 10000]"]),
    "set_image_size": (lambda t: ["--set", "image_size=[1,2,3]"], ["image_size=[1, 2, 3]", "[H, W]"]),
    "model_too_large": (lambda t: ["--set", "width=4096"], ["parameters, above the limit of 200,000,000"]),
    "training_memory": (lambda t: ["--set", "batch_size=65536"], ["to train a forestsnet, above the limit"]),
    "data_zero_byte": (_data_zero_byte, ["f005.png", "cannot read image"]),
    "data_counts_differ": (_data_counts_differ, ["winter has 29 images", "has 30"]),
    "data_corrupt": (_data_corrupt, ["f003.png", "cannot read image"]),
    "data_other_layout": (_data_layout, ["summer", "the vprbench layout: try --data-format vprbench"]),
    "budget": (lambda t: ["--budget", "100000000000"], ["budget 100000000000", "10,000,000"]),
    "workers": (lambda t: ["--workers", "100000"], ["workers 100000", "per core"]),
    "threads": (lambda t: ["--threads", "100000"], ["threads 100000", "cores"]),
    "agents": (lambda t: ["--opt", "n_agents=1000000000"], ["n_agents", "[4, 10000]", "1000000000"]),
    "run_dir_name": (lambda t: ["--run-dir", str(t / ("r" * 300))], ["--run-dir", "300 bytes is longer"]),
    "serial_workers": (lambda t: ["--executor", "serial", "--workers", "2"], ["--executor serial", "--workers 2"]),
    "pinned_with_budget": (
        lambda t: ["--set", "lr=0.003", "--set", "code=bits", "--budget", "5"],
        ["every parameter is pinned", "--budget 5"],
    ),
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_cli_bounds_exit_2_one_line_nothing_written(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    make, phrases = CLI_CASES[case]
    flags = make(tmp_path)
    space = FORESTSNET if case in ("set_width", "model_too_large", "training_memory") else _file(tmp_path, TINY)
    if case in ("budget", "workers", "threads", "agents", "run_dir_name", "serial_workers"):
        space = _file(tmp_path, SPHERE)
    run_dir = [] if "--run-dir" in flags else ["--run-dir", str(tmp_path / "run")]
    code = main(["run", "--space", space, *run_dir, *flags, "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("vprsearch: error: ") and "\n" not in err and "Traceback" not in err, err
    for phrase in phrases:
        assert phrase in err, (phrase, err)
    assert not (tmp_path / "run").exists() and not (tmp_path / "cache").exists()


def test_cli_refuses_data_on_a_function_space_and_a_cache_that_is_a_file(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = _sequence(tmp_path, 3)
    argv = ["run", "--space", _file(tmp_path, SPHERE), "--run-dir", str(tmp_path / "run"), "--quiet"]
    assert main([*argv, "--data", str(root), "--data-format", "sequence"]) == 2
    assert "benchmark-function space (sphere), which reads no data" in capsys.readouterr().err
    (tmp_path / "cache").write_text("a file")
    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    argv = ["run", "--space", _file(tmp_path, TINY), "--run-dir", str(tmp_path / "run"), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "VPRSEARCH_CACHE" in err and "is a file, not a folder" in err
    assert not (tmp_path / "run").exists()


def test_a_good_data_folder_passes_the_pre_run_read(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from vprsearch.objectives.checks import check_data

    check_data({"path": str(_sequence(tmp_path)), "format": "sequence"}, (32, 32))  # no error


# ------------------------------------------------------------------ a fixed configuration
@pytest.mark.parametrize("command", ["run", "train"])
def test_every_parameter_pinned_trains_one_trial(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    import json

    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    run = tmp_path / "run"
    pins = ["--set", "lr=0.003", "--set", "code=bits"]
    argv = [command, "--space", _file(tmp_path, TINY), "--run-dir", str(run), *pins, "--workers", "1", "--quiet"]
    assert main(argv) == 0, capsys.readouterr().err
    board = json.loads((run / "leaderboard.json").read_text())
    assert board["counts"]["ok"] == 1 and len(board["trials"]) == 1
    trial = board["trials"][0]
    # the whole configuration in the row (each pinned parameter a one-value choice)
    assert trial["params"] == {"lr": 0.003, "code": "bits"} and trial["status"] == "ok"
    assert (run / "trials" / "0" / "model.vprs").is_file()


def test_train_names_the_parameters_left_unpinned(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    argv = ["train", "--space", _file(tmp_path, TINY), "--run-dir", str(tmp_path / "run"), "--set", "lr=0.003"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "also searches ['code']" in err and "--set code=VALUE" in err
    assert not (tmp_path / "run").exists()


def test_plot_on_a_read_only_run_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    import vprsearch.report.plots as plots

    run = tmp_path / "run"
    assert main(["run", "--space", _file(tmp_path, SPHERE), "--run-dir", str(run), "--budget", "3", "--quiet"]) == 0
    capsys.readouterr()

    def read_only(*_a, **_k):
        raise OSError(errno.EROFS, "Read-only file system", str(run / "plots" / "score.png"))

    monkeypatch.setattr(plots, "plot_run", read_only)
    assert main(["plot", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Read-only file system" in err and "cannot write the plots" in err
