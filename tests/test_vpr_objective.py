"""The VPR trial: training, scores, the full-precision reference and its cache, the CLI."""

from __future__ import annotations

import json

import pytest
import torch

from vprsearch.cli import main
from vprsearch.objectives.vpr import fit as vpr_fit, trial as vpr
from vprsearch.scores import bcr, mae
from vprsearch.study import TrialFailed
from vprsearch.vpr.build import build_model
from vprsearch.vpr.size import model_size
from vprsearch.vpr.train.loop import TrainingDiverged, train_model

DATA = {"dataset": "synthetic", "places": 24}
FIXED = {
    "image_size": [32, 32],
    "epochs": 1,
    "width": 8,
    "stem": "small",
    "depth": 18,
    "descriptor_dim": 64,
    "mixer_layers": 1,
    "batch_size": 16,
}
REFERENCE = {"keys": ["depth"], "lr": 1e-3, "batch_size": 16}

TINY_SPACE = """
name: tiny-vpr
objective: {model: forestsnet, score: bcr, direction: maximize}
data: {dataset: synthetic, places: 24}
fixed: {image_size: [32, 32], epochs: 1, width: 8, stem: small, depth: 18, batch_size: 16}
reference: {keys: [depth], lr: 1.0e-3, batch_size: 16}
params:
  lr:             {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
  mixer_layers:   {type: int, low: 0, high: 2}
  descriptor_dim: {type: categorical, choices: [32, 64]}
  code:           {type: categorical, choices: [float, sign]}
"""


@pytest.fixture(autouse=True)
def fresh_memo():
    vpr_fit._DATA_MEMO.clear()
    yield


def test_trial_reports_every_figure_consistently(tmp_path):
    out = vpr.run_trial(
        "forestsnet",
        {"lr": 1e-3},
        FIXED,
        DATA,
        seed=5,
        reference=REFERENCE,
        trial_dir=tmp_path / "t0",
        run_dir=tmp_path,
    )
    for k in (
        "recall@1",
        "recall@5",
        "recall@10",
        "recall@20",
        "auc_pr",
        "size_mib",
        "fp32_equivalent_mib",
        "mae",
        "bcr",
        "S_F",
        "S_B",
        "R_F",
        "R_B",
        "train_seconds",
        "eval_seconds",
        "peak_rss_mib",
        "epochs_run",
        "reference",
        "packed_file_bytes",
    ):
        assert k in out, k
    assert 0 <= out["recall@1"] <= out["recall@5"] <= out["recall@10"] <= out["recall@20"] <= 1
    assert out["mae"] == pytest.approx(mae(out["recall@1"], out["size_mib"]))
    # noise-aware BCR: Eq. 13 with the floor at max(one query, the bootstrap SE of R_F - R_B)
    n = out["val_queries"]
    assert out["bcr_floor_mode"] == "noise" and out["bcr_floor"] >= 1 / n
    assert out["bcr_floor"] == pytest.approx(max(1 / n, out["bcr_loss_se"]))
    reduction = (out["S_F"] - out["S_B"]) / out["S_F"]
    assert out["bcr"] == pytest.approx(reduction / max(out["R_F"] - out["R_B"], out["bcr_floor"]))
    assert out["S_B"] < out["S_F"]
    lo, hi = out["recall@1_ci"]
    assert lo <= out["recall@1"] <= hi and lo < hi
    # the paper-literal eps stays available
    paper = bcr(out["S_F"], out["S_B"], out["R_F"], out["R_B"], eps=1e-3)
    assert paper.floor == 1e-3
    # the packed file matches the computed size within its header (+1 padding byte per tensor)
    from vprsearch.vpr.packed import read_packed_header

    header = read_packed_header(tmp_path / "t0" / "model.vprs")
    payload = out["packed_file_bytes"] - header["header_nbytes"]
    assert 0 <= payload - out["size_bits"] / 8 <= len(header["tensors"])
    assert (tmp_path / "t0" / "model.vprs").is_file()
    assert (tmp_path / "t0" / "pr_curve.csv").read_text().startswith("recall,precision")
    json.dumps(out)  # every figure is JSON


def test_same_seed_same_trial(tmp_path):
    a = vpr.run_trial("forestsnet", {"lr": 2e-3}, FIXED, DATA, seed=9, reference=REFERENCE, run_dir=tmp_path)
    b = vpr.run_trial("forestsnet", {"lr": 2e-3}, FIXED, DATA, seed=9, reference=REFERENCE, run_dir=tmp_path)
    for k in ("recall@1", "recall@5", "auc_pr", "epoch_losses", "bcr", "size_bits"):
        assert a[k] == b[k], k


def test_reference_trained_once_per_key_and_cached(tmp_path, monkeypatch):
    calls = []
    real = vpr._train_and_measure

    def counting(model_name, config, data, seed, trial_dir, **kw):
        calls.append(config.get("activation_binarizer"))
        return real(model_name, config, data, seed, trial_dir, **kw)

    monkeypatch.setattr(vpr, "_train_and_measure", counting)
    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    for lr in (1e-3, 3e-3):
        vpr.run_trial("forestsnet", {"lr": lr}, FIXED, DATA, seed=1, reference=REFERENCE, run_dir=tmp_path / "run")
    # the twin's lr sweep (two lrs, default mode "sweep") before the first trial, then a trial
    assert calls == ["none", "none", None, None]
    refs = list((tmp_path / "run" / "references").glob("*.json"))
    assert len(refs) == 1
    rec = json.loads(refs[0].read_text())
    assert rec["config"]["activation_binarizer"] == "none" and rec["keys"] == {"depth": 18}
    assert rec["mode"] == "sweep" and [s["lr"] for s in rec["sweep"]] == [1e-3, 3e-3]
    best = max(rec["sweep"], key=lambda s: s["recall@1"])["recall@1"]
    assert rec["metrics"]["recall@1"] == best and len(rec["metrics"]["hits@1"]) == rec["metrics"]["val_queries"]
    # another run folder reuses the user cache: no new training
    vpr.run_trial("forestsnet", {"lr": 1e-3}, FIXED, DATA, seed=1, reference=REFERENCE, run_dir=tmp_path / "other")
    assert calls == ["none", "none", None, None, None]
    assert (tmp_path / "other" / "references" / refs[0].name).is_file()


@pytest.mark.parametrize("mode, twins", [("fixed", 1), ("same_as_trial", 2)])
def test_reference_modes(tmp_path, monkeypatch, mode, twins):
    lrs = []
    real = vpr._train_and_measure

    def counting(model_name, config, data, seed, trial_dir, **kw):
        if config.get("activation_binarizer") == "none":
            lrs.append(config["lr"])
        return real(model_name, config, data, seed, trial_dir, **kw)

    monkeypatch.setattr(vpr, "_train_and_measure", counting)
    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    for lr in (2e-3, 4e-3):
        vpr.run_trial(
            "forestsnet",
            {"lr": lr},
            FIXED,
            DATA,
            seed=1,
            reference={**REFERENCE, "mode": mode},
            run_dir=tmp_path / "run",
        )
    # fixed: one twin at the reference lr; same_as_trial: one twin per trial, at its own lr
    assert lrs == ([1e-3] if mode == "fixed" else [2e-3, 4e-3])
    assert len(list((tmp_path / "run" / "references").glob("*.json"))) == twins


def test_unknown_reference_mode_is_one_line(tmp_path):
    with pytest.raises(TrialFailed, match="reference.mode: unknown value 'best'; allowed: sweep, same_as_trial, fixed"):
        vpr.run_trial(
            "forestsnet", {"lr": 1e-3}, FIXED, DATA, seed=1, reference={**REFERENCE, "mode": "best"}, run_dir=tmp_path
        )


def test_diverging_training_fails_immediately():
    model = build_model(
        "forestsnet", {k: v for k, v in FIXED.items() if k not in ("epochs", "batch_size")}, num_places=4
    )
    with torch.no_grad():
        model.classifier.scale.fill_(float("nan"))
    from vprsearch.data.sets import TrainSet

    images = torch.randint(0, 255, (16, 3, 32, 32), dtype=torch.uint8)
    train = TrainSet(images, torch.arange(16) % 4, 4)
    with pytest.raises(TrainingDiverged, match="training loss is nan at epoch 1, step 1"):
        train_model(model, train, lr=1e-3, batch_size=8, epochs=2, seed=0)


def test_unknown_model_key_is_a_failed_trial(tmp_path):
    with pytest.raises(TrialFailed, match="unknown config key"):
        vpr.run_trial("forestsnet", {"lr": 1e-3}, {**FIXED, "colour": 3}, DATA, seed=0, reference=REFERENCE)


def test_training_lowers_the_loss_of_a_tiny_model():
    from vprsearch.data.sets import TrainSet

    g = torch.Generator().manual_seed(0)
    images = torch.randint(0, 255, (32, 3, 32, 32), dtype=torch.uint8, generator=g)
    train = TrainSet(images, torch.arange(32) % 8, 8)
    torch.manual_seed(0)
    model = build_model(
        "forestsnet", {k: v for k, v in FIXED.items() if k not in ("epochs", "batch_size")}, num_places=8
    )
    stats = train_model(model, train, lr=3e-3, batch_size=16, epochs=6, seed=0, augment=False)
    assert stats.epoch_losses[-1] < stats.epoch_losses[0] - 0.2
    assert model_size(model).classifier_bits > 0


@pytest.mark.slow
def test_cli_tiny_vpr_space_export_and_evaluate(tmp_path, capsys):
    space = tmp_path / "tiny.yaml"
    space.write_text(TINY_SPACE)
    run = tmp_path / "run"
    assert (
        main(
            [
                "run",
                "--space",
                str(space),
                "--optimizer",
                "random",
                "--budget",
                "3",
                "--run-dir",
                str(run),
                "--keep-models",
                "best",
                "--quiet",
            ]
        )
        == 0
    )
    board = json.loads((run / "leaderboard.json").read_text())
    from vprsearch.leaderboard.checks import validate_leaderboard

    validate_leaderboard(board)
    assert board["counts"]["ok"] == 3 and len(board["references"]) == 1
    best = board["best"]
    assert {"bcr", "recall@1", "mae", "R_F", "S_F"} <= set(best["metrics"])
    kept = sorted(int(p.parent.name) for p in run.glob("trials/*/model.vprs"))
    assert kept == [best["number"]]  # --keep-models best
    assert set(best["metrics"]["test"]) >= {"recall@1", "recall@5", "auc_pr"}  # test split, best only
    assert all("test" not in t["metrics"] for t in board["trials"] if t["number"] != best["number"])
    model_file = tmp_path / "best.vprs"
    assert main(["export", str(run), "--out", str(model_file)]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(model_file), "--data", "synthetic", "--data-format", "synthetic", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert 0 <= figures["recall@1"] <= figures["recall@5"] <= 1


def test_calibrated_code_and_input_norm_travel_with_the_exported_model(tmp_path):
    """The trial's Eq. 6 calibration (from its training descriptors) and per-image input
    norm are stored in model.vprs, and the deployed model encodes with exactly them."""
    import numpy as np

    from vprsearch import load_model
    from vprsearch.vpr.codes import calibrate, encode
    from vprsearch.vpr.evaluate import encode_images

    vpr.run_trial(
        "forestsnet",
        {"lr": 1e-3, "code": "uint8"},
        FIXED,
        DATA,
        seed=2,
        reference={**REFERENCE, "mode": "fixed"},
        trial_dir=tmp_path / "t",
        run_dir=tmp_path,
    )
    dm = load_model(tmp_path / "t" / "model.vprs")
    assert dm.input_norm.mode == "per_image" and dm.code == "uint8"
    data = vpr.get_data(DATA, FIXED["image_size"], 0)
    train_desc, _ = encode_images(dm.model, data.train.images, 64, dm.input_norm)
    expected = calibrate(train_desc)
    np.testing.assert_allclose(dm.calibration.lo, expected.lo, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(dm.calibration.hi, expected.hi, rtol=1e-6, atol=1e-7)
    images = data.val.queries[:5]
    np.testing.assert_array_equal(dm.codes(images), encode(dm.encode(images), "uint8", expected))
