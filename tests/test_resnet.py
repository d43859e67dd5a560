"""Binary ResNets: shapes, binary conv inputs (padding included), the twin, names."""

from __future__ import annotations

import pytest
import torch

from vprsearch.vpr import layers
from vprsearch.vpr.binarizers.activation import ReluActivation
from vprsearch.vpr.binarizers.weight import IdentityWeight
from vprsearch.vpr.layers import BinaryConv2d
from vprsearch.vpr.resnet import BinaryResNet


@pytest.mark.parametrize("depth", [18, 34, 50])
@pytest.mark.parametrize("stem", ["imagenet", "small"])
@pytest.mark.parametrize("hw", [(64, 32), (64, 64), (224, 224)])
def test_output_shapes(depth: int, stem: str, hw: tuple[int, int]) -> None:
    torch.manual_seed(0)
    width = 4
    for out_stage in (3, 4):
        net = BinaryResNet(depth, width, stem, out_stage).eval()
        with torch.no_grad():
            y = net(torch.randn(1, 3, *hw))
        stride = (4 if stem == "imagenet" else 1) * 2 ** (out_stage - 1)
        ch = width * 2 ** (out_stage - 1) * (4 if depth == 50 else 1)
        expect = (1, ch, -(-hw[0] // stride), -(-hw[1] // stride))  # ceil division
        assert tuple(y.shape) == expect
        assert net.feature_shape(hw) == expect[1:]


def _record_convs(
    monkeypatch: pytest.MonkeyPatch, net: torch.nn.Module
) -> list[tuple[torch.Tensor, torch.Tensor, int]]:
    """Record (input, weight, padding) of every conv2d that a BinaryConv2d of ``net`` runs."""
    seen: list[tuple[torch.Tensor, torch.Tensor, int]] = []
    real = layers.F.conv2d
    # full-precision stem/downsample convs run F.conv2d with their own Parameter
    fp_weights = {id(m.weight) for m in net.modules() if isinstance(m, torch.nn.Conv2d)}

    def spy(x, w, *args, **kwargs):  # noqa: ANN001, ANN202
        if id(w) not in fp_weights:
            seen.append((x.detach(), w.detach(), kwargs.get("padding", 0)))
        return real(x, w, *args, **kwargs)

    monkeypatch.setattr(layers.F, "conv2d", spy)
    return seen


@pytest.mark.parametrize("depth", [18, 50])
@pytest.mark.parametrize("act", ["leaky_sign", "ste_sign", "approx_sign", "leaky_tanh"])
def test_binary_convs_see_only_pm1(monkeypatch: pytest.MonkeyPatch, depth: int, act: str) -> None:
    torch.manual_seed(0)
    net = BinaryResNet(depth, 4, "small", 4, act, "dorefa")
    n_binary = sum(isinstance(m, BinaryConv2d) for m in net.modules())
    seen = _record_convs(monkeypatch, net)
    net(torch.randn(2, 3, 16, 16))
    assert len(seen) == n_binary
    for x, w, padding in seen:
        assert padding == 0  # padding is explicit, in the tensor the conv sees
        assert set(x.unique().tolist()) <= {-1.0, 1.0}
        assert w.abs().unique().numel() == 1  # dorefa k=1: E|w| * (+-1), one scale
    # a 3x3 conv's input border is the +1 padding
    x3 = next(x for x, w, _ in seen if w.shape[-1] == 3)
    assert torch.all(x3[:, :, 0, :] == 1) and torch.all(x3[:, :, :, -1] == 1)


def test_k_bit_levels(monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(0)
    net = BinaryResNet(18, 4, "small", 3, "dorefa", "dorefa", activation_bits=2, weight_bits=2)
    seen = _record_convs(monkeypatch, net)
    net(torch.randn(2, 3, 16, 16))
    levels = {0.0, 1 / 3, 2 / 3, 1.0}
    for x, w, _ in seen:
        assert all(min(abs(v - lv) for lv in levels) < 1e-6 for v in x.unique().tolist())
        assert all(min(abs(v - lv) for lv in (-1.0, -1 / 3, 1 / 3, 1.0)) < 1e-6 for v in w.unique().tolist())


def test_twin_has_no_binarizer(monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(0)
    twin = BinaryResNet(18, 4, "small", 4, "none", "none")
    convs = [m for m in twin.modules() if isinstance(m, BinaryConv2d)]
    assert convs and all(isinstance(c.act, ReluActivation) and isinstance(c.wbin, IdentityWeight) for c in convs)
    seen = _record_convs(monkeypatch, twin)
    twin(torch.randn(2, 3, 16, 16))
    # real-valued inputs (ReLU: >= 0, many levels), the latent weights themselves
    for (x, w, padding), c in zip(seen, convs):
        assert x.min() >= 0 and x.unique().numel() > 2
        assert torch.equal(w, c.weight.detach())
        assert padding == c.padding


def test_torchvision_names_and_shapes() -> None:
    sd = BinaryResNet(18, 64, "imagenet").state_dict()
    shapes = {
        "conv1.weight": (64, 3, 7, 7),
        "bn1.weight": (64,),
        "layer1.0.conv1.weight": (64, 64, 3, 3),
        "layer2.0.conv1.weight": (128, 64, 3, 3),
        "layer2.0.downsample.0.weight": (128, 64, 1, 1),
        "layer2.0.downsample.1.running_var": (128,),
        "layer3.1.conv2.weight": (256, 256, 3, 3),
        "layer4.1.conv2.weight": (512, 512, 3, 3),
    }
    for k, s in shapes.items():
        assert tuple(sd[k].shape) == s, k
    sd50 = BinaryResNet(50, 64, "imagenet").state_dict()
    assert tuple(sd50["layer1.0.conv3.weight"].shape) == (256, 64, 1, 1)
    assert tuple(sd50["layer4.0.downsample.0.weight"].shape) == (2048, 1024, 1, 1)


def test_gradients_reach_stem_and_latent_weights() -> None:
    torch.manual_seed(0)
    net = BinaryResNet(18, 4, "small", 4)
    net(torch.randn(2, 3, 16, 16)).square().sum().backward()
    assert net.conv1.weight.grad.abs().sum() > 0
    assert net.layer1[0].conv1.weight.grad.abs().sum() > 0


def test_bad_options_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="depth"):
        BinaryResNet(20)
    with pytest.raises(ValueError, match="stem"):
        BinaryResNet(18, 8, "cifar")
    with pytest.raises(ValueError, match="out_stage"):
        BinaryResNet(18, 8, "small", 5)
