"""Devices and precisions: checked settings with one-line errors, exact binary codes in
bfloat16, and training that is unchanged on the CPU in precision 32."""

from __future__ import annotations

import pytest
import torch

from vprsearch.data.batches import TrainBatches
from vprsearch.data.loader import load_data
from vprsearch.device import (
    DeviceError,
    autocast,
    check_precision,
    grad_scaler,
    resolve_device,
)
from vprsearch.objectives.vpr import trial as vpr
from vprsearch.study import TrialFailed
from vprsearch.vpr.build import build_model
from vprsearch.vpr.layers import BinaryConv2d
from vprsearch.vpr.train.loop import train_model

no_gpu = pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
CPU = torch.device("cpu")
# the fixed settings of a trial that trains in about a second
TINY_TRIAL = {
    "image_size": [32, 32],
    "epochs": 1,
    "width": 8,
    "stem": "small",
    "depth": 18,
    "descriptor_dim": 32,
    "mixer_layers": 1,
    "batch_size": 16,
}


def test_cpu_and_auto_resolve_on_a_cpu_machine():
    assert resolve_device("cpu") == CPU and resolve_device(" CPU ") == CPU
    if not torch.cuda.is_available() and not torch.backends.mps.is_available():
        assert resolve_device("auto") == CPU and resolve_device(None) == CPU


@no_gpu
@pytest.mark.parametrize("spec", ["cuda", "cuda:0", "cuda:3"])
def test_cuda_without_a_gpu_is_one_line(spec):
    with pytest.raises(DeviceError, match=rf"device '{spec}': no CUDA GPU is visible .*allowed here: auto, cpu") as e:
        resolve_device(spec)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "spec, message",
    [("tpu", "unknown; allowed: auto, cpu, cuda, cuda:N, mps"), ("cuda:x", "the GPU index must be an integer")],
)
def test_unknown_devices_are_one_line(spec, message):
    with pytest.raises(DeviceError, match=message):
        resolve_device(spec)


def test_precisions_are_checked_against_the_device():
    assert check_precision("32", CPU) == "32" and check_precision(32, CPU) == "32"
    assert check_precision("BF16", CPU) == "bf16"
    with pytest.raises(DeviceError, match="precision '16-mixed' needs a CUDA device, not cpu"):
        check_precision("16-mixed", CPU)
    with pytest.raises(DeviceError, match="precision '64': unknown; allowed: 32, bf16, 16-mixed"):
        check_precision("64", CPU)
    assert grad_scaler(CPU, "32") is None and grad_scaler(CPU, "bf16") is None


@pytest.mark.parametrize("weights", ["dorefa", "magnitude_aware_sign", "ste_sign"])
def test_binary_conv_gives_the_same_codes_in_bf16(weights):
    """+-1 inputs times +-1 weights sum integers (|sum| <= 9 * 8 = 72 < 256), exact in bf16;
    a positive per-channel scale does not change a sign."""
    torch.manual_seed(0)
    layer = BinaryConv2d(8, 16, activation_binarizer="ste_sign", weight_binarizer=weights).eval()
    x = torch.randn(4, 8, 12, 12)
    with torch.no_grad():
        y32 = layer(x)
        with autocast(CPU, "bf16"):
            y16 = layer(x)
    assert y16.dtype == torch.bfloat16
    # an integer sum of 0 comes out as +-1e-8 of float32 rounding in either precision: the
    # codes are compared where the sum is not zero (|y| at least half the smallest step)
    nonzero = y32.abs() > 0.5 * y32.abs()[y32.abs() > 1e-4].min()
    assert nonzero.float().mean() > 0.8
    assert torch.equal(torch.sign(y32)[nonzero], torch.sign(y16.float())[nonzero])
    rel = ((y16.float() - y32).abs()[nonzero] / y32.abs()[nonzero]).max()
    assert rel < 1e-2  # only the scale is rounded (bf16 keeps 8 significant bits)


def _tiny(seed=0):
    data = load_data({"dataset": "synthetic", "places": 12}, (32, 32), seed=seed)
    torch.manual_seed(seed)
    model = build_model(
        "forestsnet",
        {"depth": 18, "width": 8, "stem": "small", "descriptor_dim": 32, "mixer_layers": 1, "image_size": [32, 32]},
    )
    return data, model


def test_cpu_precision_32_is_the_training_of_before():
    data, a = _tiny()
    _, b = _tiny()
    kw = dict(lr=1e-3, batch_size=16, epochs=2, seed=3, loss="multi_similarity", images_per_place=2)
    sa = train_model(a, data.train, **kw)
    sb = train_model(b, data.train, device="cpu", precision="32", **kw)
    assert sa.epoch_losses == sb.epoch_losses
    for (ka, va), (_, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(va, vb), ka


def test_bf16_training_on_the_cpu_follows_the_float32_curve():
    data, a = _tiny()
    _, b = _tiny()
    kw = dict(lr=1e-3, batch_size=16, epochs=2, seed=3, loss="multi_similarity", images_per_place=2)
    s32 = train_model(a, data.train, **kw)
    s16 = train_model(b, data.train, precision="bf16", **kw)
    assert all(torch.isfinite(torch.tensor(s16.epoch_losses)))
    for l32, l16 in zip(s32.epoch_losses, s16.epoch_losses):
        assert l16 == pytest.approx(l32, rel=0.1)  # stated tolerance: 10 % per epoch
    assert next(b.parameters()).dtype == torch.float32  # parameters stay float32


def test_batches_live_on_their_device():
    data, _ = _tiny()
    batches = TrainBatches(data.train, 8, images_per_place=2, device="cpu", generator=torch.Generator().manual_seed(0))
    x, labels = next(iter(batches))
    assert x.device == CPU and labels.device == CPU and batches.images.device == CPU


@no_gpu
def test_a_trial_on_a_missing_gpu_fails_in_one_line(tmp_path):
    fixed = {**TINY_TRIAL, "device": "cuda:1"}
    with pytest.raises(TrialFailed, match="device 'cuda:1': no CUDA GPU is visible"):
        vpr.run_trial(
            "forestsnet",
            {"lr": 1e-3},
            fixed,
            {"dataset": "synthetic", "places": 12},
            0,
            reference={"mode": "fixed"},
            run_dir=tmp_path,
        )


def test_a_trial_records_its_device_and_precision(tmp_path, monkeypatch):
    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    fixed = {**TINY_TRIAL, "device": "cpu", "precision": "bf16"}
    out = vpr.run_trial(
        "forestsnet",
        {"lr": 1e-3},
        fixed,
        {"dataset": "synthetic", "places": 12},
        0,
        reference={"mode": "fixed"},
        run_dir=tmp_path,
    )
    assert out["device"] == "cpu" and out["precision"] == "bf16"
