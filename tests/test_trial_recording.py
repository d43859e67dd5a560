"""What a trial records for lookup tables: the per-epoch validation curve, the test
split, and distillation from its full-precision twin (whose weights the reference keeps)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from vprsearch.data.norm import InputNorm
from vprsearch.objectives.checks import allowed_config_keys
from vprsearch.objectives.vpr import fit as vpr_fit, trial as vpr
from vprsearch.vpr.evaluate import encode_images, evaluate_retrieval

DATA = {"dataset": "synthetic", "places": 24}
FIXED = {
    "image_size": [32, 32],
    "epochs": 2,
    "width": 8,
    "stem": "small",
    "depth": 18,
    "descriptor_dim": 64,
    "mixer_layers": 1,
    "batch_size": 16,
}
REFERENCE = {"keys": ["depth"], "mode": "fixed", "lr": 1e-3, "batch_size": 16}


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    vpr_fit._DATA_MEMO.clear()


def test_recording_keys_are_known_settings():
    keys = allowed_config_keys("forestsnet")
    assert keys["val_curve"] is False and keys["test_split"] is False and keys["distill_weight"] == 0.0


def test_val_curve_ends_at_the_final_float_recall_and_test_split_is_recorded(tmp_path):
    fixed = {**FIXED, "val_curve": True, "test_split": True, "code": "float"}
    out = vpr.run_trial("forestsnet", {"lr": 2e-3}, fixed, DATA, seed=3, reference=REFERENCE, run_dir=tmp_path)
    curve = out["val_curve"]
    assert len(curve) == FIXED["epochs"] and all(0.0 <= v <= 1.0 for v in curve)
    # the last epoch's hook saw the final weights, encoded as the trial evaluates (float code)
    assert curve[-1] == pytest.approx(out["recall@1"])
    test = out["test"]
    data = vpr.get_data(DATA, FIXED["image_size"])
    assert test["queries"] == len(data.test.queries) and test["database"] == len(data.test.database)
    assert 0.0 <= test["recall@1"] <= test["recall@5"] <= 1.0
    json.dumps(out)  # every recorded figure is JSON-able (no tensors left behind)


def test_no_recording_by_default(tmp_path):
    out = vpr.run_trial("forestsnet", {"lr": 2e-3}, FIXED, DATA, seed=3, reference=REFERENCE, run_dir=tmp_path)
    assert "val_curve" not in out and "test" not in out and "_state_dict" not in out


def test_reference_keeps_weights_that_reproduce_its_recall(tmp_path):
    vpr.run_trial("forestsnet", {"lr": 2e-3}, FIXED, DATA, seed=3, reference=REFERENCE, run_dir=tmp_path / "run")
    (rec_file,) = (tmp_path / "run" / "references").glob("*.json")
    rec = json.loads(rec_file.read_text())
    assert (tmp_path / "run" / "references" / f"{rec['key']}.pt").is_file()
    assert (tmp_path / "cache" / "references" / f"{rec['key']}.pt").is_file()
    rec["weights"] = str(tmp_path / "run" / "references" / f"{rec['key']}.pt")
    data = vpr.get_data(DATA, FIXED["image_size"])
    teacher = vpr.reference_teacher("forestsnet", rec, data)
    norm = InputNorm.for_training("per_image", data.train)
    db, _ = encode_images(teacher, data.val.database, 64, norm)
    q, _ = encode_images(teacher, data.val.queries, 64, norm)
    r1 = evaluate_retrieval(db, q, data.val.positives, code="float", ns=(1,))["recall@1"]
    assert r1 == pytest.approx(rec["metrics"]["recall@1"])


def test_distillation_uses_the_twin_as_teacher(tmp_path, monkeypatch):
    seen = []
    real_fit = vpr.fit

    def spy(model_name, config, data, seed, teacher=None, distill_weight=0.0, epoch_hook=None):
        seen.append((teacher is not None, distill_weight))
        return real_fit(
            model_name, config, data, seed, teacher=teacher, distill_weight=distill_weight, epoch_hook=epoch_hook
        )

    monkeypatch.setattr(vpr, "fit", spy)
    plain = vpr.run_trial("forestsnet", {"lr": 2e-3}, FIXED, DATA, seed=3, reference=REFERENCE, run_dir=tmp_path)
    kd = vpr.run_trial(
        "forestsnet",
        {"lr": 2e-3},
        {**FIXED, "distill_weight": 5.0},
        DATA,
        seed=3,
        reference=REFERENCE,
        run_dir=tmp_path,
    )
    # the twin is trained once, without a teacher; then the two trials, the second taught
    assert seen == [(False, 0.0), (False, 0.0), (True, 5.0)]
    assert plain["reference"] == kd["reference"]
    assert kd["epoch_losses"] != plain["epoch_losses"]  # the distillation term is in the loss


def test_a_cached_reference_without_weights_is_retrained_for_distillation(tmp_path):
    vpr.run_trial("forestsnet", {"lr": 2e-3}, FIXED, DATA, seed=3, reference=REFERENCE, run_dir=tmp_path / "run")
    for pt in list((tmp_path / "run").rglob("*.pt")) + list((tmp_path / "cache").rglob("*.pt")):
        pt.unlink()  # a record written before references kept their weights
    out = vpr.run_trial(
        "forestsnet",
        {"lr": 2e-3},
        {**FIXED, "distill_weight": 5.0},
        DATA,
        seed=3,
        reference=REFERENCE,
        run_dir=tmp_path / "run",
    )
    assert np.isfinite(out["bcr"])
    assert len(list((tmp_path / "run" / "references").glob("*.pt"))) == 1
    assert torch.load(next((tmp_path / "run" / "references").glob("*.pt")), weights_only=True)
