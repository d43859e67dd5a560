"""Training rung by rung (multi-fidelity): stop at an epoch, checkpoint, resume bit-identically.

(a) ``train_model`` over [0, 2) then, from a checkpoint saved to disk and loaded into a
fresh model object, over [2, 4) equals 4 epochs in one call: the same epoch losses, epoch
scores and a bit-identical state_dict, for the metric recipe with augmentation, two_stage
and EMA. (b) ``run_trial_rung`` [0, 1) then [1, 2) ends with run_trial's figures for
epochs=2. (c) bad ranges, missing or foreign checkpoints are one-line errors.
"""

from __future__ import annotations

import pytest
import torch

from vprsearch.data.batches import VPR_AUGMENT
from vprsearch.data.norm import InputNorm
from vprsearch.errors import TrialFailed
from vprsearch.objectives.vpr import fit as vpr_fit, trial as vpr
from vprsearch.vpr.build import build_model
from vprsearch.vpr.train.loop import train_model
from vprsearch.vpr.train.recipe import real_activations
from vprsearch.vpr.train.state import TrainCheckpoint, load_checkpoint, save_checkpoint

DATA = {"dataset": "synthetic", "places": 24}
MODEL = {"width": 8, "stem": "small", "depth": 18, "descriptor_dim": 64, "mixer_layers": 1, "image_size": [32, 32]}
FIXED = {**MODEL, "epochs": 2, "batch_size": 16}
REFERENCE = {"keys": ["depth"], "lr": 1e-3, "batch_size": 16, "mode": "fixed"}


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")  # one synthetic set and one twin for the module


@pytest.fixture(autouse=True)
def cache(monkeypatch, shared_cache):
    monkeypatch.setenv("VPRSEARCH_CACHE", str(shared_cache))
    yield shared_cache


@pytest.fixture
def data(cache):
    return vpr.get_data(DATA, MODEL["image_size"], 0)  # memoised in the process


def _model(data, init_seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(init_seed)
    return build_model("forestsnet", MODEL, num_places=data.train.num_places)


def _weight_sum(_epoch: int, model: torch.nn.Module) -> float:
    """A cheap epoch hook that sees exactly the weights in place (EMA ones with ema > 0)."""
    return float(sum(v.double().sum() for v in model.state_dict().values() if v.is_floating_point()))


RECIPES = {
    "metric+augment": {},
    "two_stage": {"two_stage": 0.5},
    "ema": {"ema": 0.9},
}


@pytest.mark.parametrize("extra", RECIPES.values(), ids=RECIPES.keys())
def test_stop_and_resume_equals_uninterrupted(data, tmp_path, extra):
    kw = dict(
        lr=3e-3,
        batch_size=16,
        epochs=4,
        seed=7,
        loss="multi_similarity",
        optimizer="adamw",
        schedule="cosine",
        warmup_epochs=1.0,
        weight_decay=1e-4,
        augment=True,
        input_norm=InputNorm.for_training("per_image", data.train),
        augment_options=VPR_AUGMENT,
        positive_radius=0,
        epoch_hook=_weight_sum,
        **extra,
    )
    if extra.get("two_stage"):
        with real_activations(_model(data)) as swapped:
            assert swapped > 0  # the stage switch really changes the network
    whole_model = _model(data)
    whole = train_model(whole_model, data.train, **kw)
    assert whole.checkpoint is None  # a plain call carries no checkpoint

    first_model = _model(data)
    first = train_model(first_model, data.train, stop_epoch=2, **kw)
    ck = first.checkpoint
    assert isinstance(ck, TrainCheckpoint) and ck.epoch == 2 and ck.epochs == 4
    assert first.epochs == 2 and first.epoch_losses == whole.epoch_losses[:2]
    assert first.epoch_scores == whole.epoch_scores[:2]
    raw = {k: v for k, v in first_model.state_dict().items() if v.is_floating_point()}
    differs = any(not torch.equal(v, ck.model[k]) for k, v in raw.items())
    assert differs == bool(extra.get("ema"))  # stopped: the model holds the EMA, the checkpoint the raw weights
    path = save_checkpoint(tmp_path / "ck" / "epoch_0002.pt", ck)
    assert [p.name for p in path.parent.iterdir()] == ["epoch_0002.pt"]  # no temporary left
    del first_model, first, ck

    torch.manual_seed(12345)  # the resumed run must not depend on the global RNG it finds
    resumed_model = _model(data, init_seed=99)  # other initial weights: the checkpoint replaces them
    resumed = train_model(resumed_model, data.train, resume=load_checkpoint(path), **kw)
    assert resumed.epochs == 4 and resumed.steps == whole.steps
    assert resumed.epoch_losses == whole.epoch_losses
    assert resumed.epoch_scores == whole.epoch_scores
    assert resumed.checkpoint is not None and resumed.checkpoint.epoch == 4
    a, b = whole_model.state_dict(), resumed_model.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_stop_at_max_epochs_is_a_plain_call(data):
    kw = {
        "lr": 3e-3,
        "batch_size": 16,
        "epochs": 2,
        "seed": 1,
        "loss": "multi_similarity",
        "optimizer": "adamw",
        "schedule": "cosine",
        "warmup_epochs": 1.0,
    }
    m1, m2 = _model(data), _model(data)
    s1 = train_model(m1, data.train, **kw)
    s2 = train_model(m2, data.train, stop_epoch=2, **kw)
    assert s1.epoch_losses == s2.epoch_losses and s2.checkpoint.epoch == 2
    assert all(torch.equal(v, m2.state_dict()[k]) for k, v in m1.state_dict().items())


def test_bad_stop_or_foreign_checkpoint_is_one_line(data, tmp_path):
    kw = {
        "lr": 3e-3,
        "batch_size": 16,
        "epochs": 3,
        "seed": 1,
        "loss": "multi_similarity",
        "optimizer": "adamw",
        "schedule": "cosine",
    }
    with pytest.raises(ValueError, match=r"start_epoch=0 \(no checkpoint\), stop_epoch=4, epochs=3"):
        train_model(_model(data), data.train, stop_epoch=4, **kw)
    with pytest.raises(ValueError, match=r"start_epoch=0 \(no checkpoint\), stop_epoch=0, epochs=3"):
        train_model(_model(data), data.train, stop_epoch=0, **kw)
    ck = train_model(_model(data), data.train, stop_epoch=1, **kw).checkpoint
    with pytest.raises(ValueError, match=r"start_epoch=1 \(the checkpoint\), stop_epoch=1, epochs=3"):
        train_model(_model(data), data.train, stop_epoch=1, resume=ck, **kw)
    with pytest.raises(ValueError, match="the checkpoint's schedule has epochs=3, this call epochs=5"):
        train_model(_model(data), data.train, resume=ck, **{**kw, "epochs": 5})
    with pytest.raises(ValueError, match="lr=0.003 in the checkpoint, 0.001 now; seed=1 in the checkpoint, 2 now"):
        train_model(_model(data), data.train, resume=ck, **{**kw, "lr": 1e-3, "seed": 2})
    bad = tmp_path / "epoch_0001.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read the training checkpoint") as e:
        load_checkpoint(bad)
    assert "\n" not in str(e.value)
    with pytest.raises(FileNotFoundError, match="no training checkpoint at"):
        load_checkpoint(tmp_path / "none.pt")


def test_rungs_end_with_the_figures_of_one_trial(tmp_path):
    params = {"lr": 2e-3, "val_curve": True}
    common = {"reference": REFERENCE, "run_dir": tmp_path / "run"}
    whole = vpr.run_trial("forestsnet", params, FIXED, DATA, seed=4, **common)
    ck_dir = tmp_path / "t0" / "checkpoints"
    r1 = vpr.run_trial_rung(
        "forestsnet",
        params,
        FIXED,
        DATA,
        seed=4,
        from_epoch=0,
        to_epoch=1,
        checkpoint_dir=ck_dir,
        trial_dir=tmp_path / "t0",
        **common,
    )
    assert r1["rung_epoch"] == r1["epochs_run"] == 1 and r1["rung_from_epoch"] == 0
    assert r1["checkpoint"] == str(vpr.rung_checkpoint_path(ck_dir, 1))
    assert len(r1["epoch_losses"]) == 1 and r1["epoch_losses"][0] == whole["epoch_losses"][0]
    assert r1["val_curve"] == whole["val_curve"][:1]
    vpr_fit._DATA_MEMO.clear()  # a later rung may run in another process
    r2 = vpr.run_trial_rung(
        "forestsnet",
        params,
        FIXED,
        DATA,
        seed=4,
        from_epoch=1,
        to_epoch=2,
        checkpoint_dir=ck_dir,
        trial_dir=tmp_path / "t0",
        **common,
    )
    assert r2["rung_epoch"] == r2["epochs_run"] == 2 and r2["checkpoint"] is None
    assert sorted(p.name for p in ck_dir.iterdir()) == ["epoch_0001.pt"]  # none at max fidelity
    for k in (
        "recall@1",
        "recall@5",
        "auc_pr",
        "bcr",
        "bcr_floor",
        "mae",
        "R_F",
        "size_bits",
        "epoch_losses",
        "val_curve",
        "train_steps",
        "epochs_run",
        "reference",
    ):
        assert r2[k] == whole[k], k
    assert 0 < r2["rung_train_seconds"] <= r2["train_seconds"]
    assert (tmp_path / "t0" / "model.vprs").is_file()
    # the last rung again (a rung killed part-way runs again from the same file)
    again = vpr.run_trial_rung(
        "forestsnet", params, FIXED, DATA, seed=4, from_epoch=1, to_epoch=2, checkpoint_dir=ck_dir, **common
    )
    assert again["recall@1"] == r2["recall@1"] and again["epoch_losses"] == r2["epoch_losses"]


def test_bad_rungs_are_one_line(tmp_path):
    kw = {"reference": REFERENCE, "run_dir": tmp_path / "run", "checkpoint_dir": tmp_path / "ck"}
    cases = [
        ((1, 1), ValueError, r"from_epoch=1, to_epoch=1, epochs=2"),
        ((2, 1), ValueError, r"from_epoch=2, to_epoch=1, epochs=2"),
        ((0, 3), ValueError, r"from_epoch=0, to_epoch=3, epochs=2"),
        ((-1, 1), ValueError, r"from_epoch=-1, to_epoch=1, epochs=2"),
        ((1, 2), TrialFailed, r"no training checkpoint at .*epoch_0001\.pt to resume from_epoch=1"),
    ]
    for (lo, hi), cls, msg in cases:
        with pytest.raises(cls, match=msg) as e:
            vpr.run_trial_rung("forestsnet", {}, FIXED, DATA, seed=0, from_epoch=lo, to_epoch=hi, **kw)
        assert "\n" not in str(e.value)
    (tmp_path / "ck").mkdir()
    vpr.rung_checkpoint_path(tmp_path / "ck", 1).write_bytes(b"torn")
    with pytest.raises(TrialFailed, match=r"epoch_0001\.pt: cannot read the training checkpoint"):
        vpr.run_trial_rung("forestsnet", {}, FIXED, DATA, seed=0, from_epoch=1, to_epoch=2, **kw)


def test_resuming_with_other_settings_is_a_failed_trial(tmp_path):
    kw = {"reference": REFERENCE, "run_dir": tmp_path / "run", "checkpoint_dir": tmp_path / "ck"}
    vpr.run_trial_rung("forestsnet", {"lr": 1e-3}, FIXED, DATA, seed=0, from_epoch=0, to_epoch=1, **kw)
    with pytest.raises(TrialFailed, match="lr=0.001 in the checkpoint, 0.002 now") as e:
        vpr.run_trial_rung("forestsnet", {"lr": 2e-3}, FIXED, DATA, seed=0, from_epoch=1, to_epoch=2, **kw)
    assert "\n" not in str(e.value)
    # a checkpoint found under another epoch's name is refused too
    ck = load_checkpoint(vpr.rung_checkpoint_path(tmp_path / "ck", 1))
    save_checkpoint(vpr.rung_checkpoint_path(tmp_path / "ck", 3), ck)
    with pytest.raises(TrialFailed, match="is at epoch 1, not from_epoch=3"):
        vpr.run_trial_rung(
            "forestsnet", {"lr": 1e-3}, {**FIXED, "epochs": 4}, DATA, seed=0, from_epoch=3, to_epoch=4, **kw
        )
