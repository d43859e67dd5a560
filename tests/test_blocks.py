"""Block layouts (paper, bireal, reactnet): shapes, gradient flow, formulas, twin, errors."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from vprsearch.vpr import build_model
from vprsearch.vpr.binarizers.activation import PReluActivation, ReluActivation, RSign
from vprsearch.vpr.binarizers.weight import IdentityWeight
from vprsearch.vpr.build import full_precision_twin_config
from vprsearch.vpr.layers import BLOCKS, BinaryConv2d, BinaryResidualUnit, RPReLU, avgpool_downsample
from vprsearch.vpr.resnet import BinaryResNet, BiRealBasicBlock

TINY = {"depth": 18, "width": 4, "stem": "small", "image_size": [16, 16], "descriptor_dim": 32, "mixer_layers": 1}
CAPS = {
    "depth": 3,
    "width": 8,
    "descriptor_dim": 32,
    "capsule_dim": 8,
    "primary_types": 2,
    "primary_grid": 2,
    "downsample": 2,
    "activation_binarizer": "ste_sign",
    "weight_binarizer": "ste_sign",
}


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("depth", [18, 50])
@pytest.mark.parametrize("stem,stage1_stride,out_stage", [("small", 1, 3), ("small", 2, 3), ("imagenet", 1, 4)])
@pytest.mark.parametrize("hw", [(32, 64), (64, 64), (30, 45)])
def test_forward_shapes(
    block: str, depth: int, stem: str, stage1_stride: int, out_stage: int, hw: tuple[int, int]
) -> None:
    torch.manual_seed(0)
    net = BinaryResNet(depth, 4, stem, out_stage, block=block, stage1_stride=stage1_stride).eval()
    with torch.no_grad():
        y = net(torch.randn(2, 3, *hw))
    stride = (4 if stem == "imagenet" else 1) * stage1_stride * 2 ** (out_stage - 1)
    ch = 4 * 2 ** (out_stage - 1) * (4 if depth == 50 else 1)
    assert tuple(y.shape) == (2, ch, -(-hw[0] // stride), -(-hw[1] // stride))  # ceil division
    assert net.feature_shape(hw) == tuple(y.shape[1:])


@pytest.mark.parametrize("block", BLOCKS)
def test_aggregated_shape_reaches_the_issue_resolutions(block: str) -> None:
    # the issue-11 prototype: 3x3 stride-1 stem, width 16, three stride-2 stages
    cfg = {**TINY, "width": 16, "block": block, "stage1_stride": 2, "out_stage": 3}
    m = build_model("forestsnet", {**cfg, "image_size": [32, 64]}, None)
    assert m.aggregated_shape == (64, 4, 8)
    assert m.aggregated_shape_at((64, 64)) == (64, 8, 8)
    # stem small, out_stage 3, stage1_stride 1: 16x16 / 8x16; out_stage 4: 8x8 / 4x8
    m = build_model("forestsnet", {**TINY, "block": block, "out_stage": 4, "image_size": [64, 64]}, None)
    assert m.aggregated_shape == (32, 8, 8) and m.aggregated_shape_at((32, 64)) == (32, 4, 8)
    with torch.no_grad():
        assert m.backbone(torch.randn(1, 3, 64, 64)).shape[1:] == m.aggregated_shape
    c = build_model("capsnet", {**CAPS, "block": block}, None)
    assert c.aggregated_shape_at((32, 64)) == (16, 8, 16)
    with torch.no_grad():
        assert tuple(c.primary_conv(c.features(torch.randn(1, 3, 32, 64))).shape[1:]) == (16, 8, 16)


def _dead_parameters(m: torch.nn.Module, x: torch.Tensor) -> list[str]:
    """Names of parameters whose gradient is missing, non-finite or all zero after one backward."""
    m.train()
    d = m(x)  # [B, D]
    (d * torch.randn(d.shape, generator=torch.Generator().manual_seed(1))).sum().backward()
    return [
        n
        for n, p in m.named_parameters()
        if p.grad is None or not torch.isfinite(p.grad).all() or not p.grad.abs().sum() > 0
    ]


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("twin", [False, True])
@pytest.mark.parametrize("depth,stage1_stride", [(18, 1), (18, 2), (50, 1)])
def test_every_parameter_gets_a_gradient_forestsnet(block: str, twin: bool, depth: int, stage1_stride: int) -> None:
    torch.manual_seed(0)
    # out_stage 3: a 2x2 map at stage1_stride 2 (a 1x1 map would leave the mixer's LayerNorm constant)
    cfg = {**TINY, "depth": depth, "block": block, "stage1_stride": stage1_stride, "out_stage": 3}
    if twin:
        cfg = full_precision_twin_config("forestsnet", cfg)
    m = build_model("forestsnet", cfg, None)
    assert _dead_parameters(m, torch.randn(4, 3, 16, 16)) == []


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("twin", [False, True])
def test_every_parameter_gets_a_gradient_capsnet(block: str, twin: bool) -> None:
    torch.manual_seed(0)
    cfg = {**CAPS, "block": block}
    if twin:
        cfg = full_precision_twin_config("capsnet", cfg)
    m = build_model("capsnet", cfg, None)
    assert _dead_parameters(m, torch.randn(4, 3, 16, 16)) == []


def test_layout_modules() -> None:
    paper = BinaryResNet(18, 4, "small", 3, block="paper").layer2[0]
    assert isinstance(paper.conv1.bn, torch.nn.BatchNorm2d) and not hasattr(paper, "bn1")
    bireal = BinaryResNet(18, 4, "small", 3, block="bireal").layer2[0]
    assert isinstance(bireal, BiRealBasicBlock) and bireal.conv1.bn is None
    assert isinstance(bireal.bn1, torch.nn.BatchNorm2d) and bireal.bn1.num_features == 8  # after the conv
    assert [type(m).__name__ for m in bireal.downsample] == ["AvgPool2d", "Conv2d", "FoldedBatchNorm2d"]
    assert isinstance(bireal.act1, torch.nn.Identity) and bireal.conv1.act.name == "leaky_sign"
    react = BinaryResNet(18, 4, "small", 3, block="reactnet").layer2[0]
    assert isinstance(react.conv1.act, RSign) and react.conv1.act.threshold.shape == (4,)  # input channels
    assert isinstance(react.act1, RPReLU) and react.act1.weight.shape == (8,)
    # torchvision-like names
    sd = BinaryResNet(18, 4, "small", 3, block="reactnet").state_dict()
    for k in (
        "layer2.0.conv1.weight",
        "layer2.0.bn1.running_var",
        "layer2.0.downsample.1.weight",
        "layer2.0.conv1.act.threshold",
        "layer2.0.act2.shift_out",
        "layer1.1.bn2.weight",
    ):
        assert k in sd, k


@pytest.mark.parametrize("block", ["bireal", "reactnet"])
def test_binary_convs_see_only_pm1(monkeypatch: pytest.MonkeyPatch, block: str) -> None:
    from vprsearch.vpr import layers

    torch.manual_seed(0)
    net = BinaryResNet(18, 4, "small", 4, "leaky_sign", "dorefa", block=block)
    fp = {id(m.weight) for m in net.modules() if isinstance(m, torch.nn.Conv2d)}
    seen = []
    real = layers.F.conv2d

    def spy(x, w, *args, **kwargs):  # noqa: ANN001, ANN202
        if id(w) not in fp:
            seen.append(x.detach())
        return real(x, w, *args, **kwargs)

    monkeypatch.setattr(layers.F, "conv2d", spy)
    net(torch.randn(2, 3, 16, 16))
    assert len(seen) == sum(isinstance(m, BinaryConv2d) for m in net.modules()) == 16
    assert all(set(x.unique().tolist()) == {-1.0, 1.0} for x in seen)


def _sign(x: torch.Tensor) -> torch.Tensor:
    return torch.where(x >= 0, 1.0, -1.0)


def _randomise(m: torch.nn.Module) -> None:
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for name, p in m.named_parameters():
            p.copy_(torch.randn(p.shape, generator=g) * (0.3 if "threshold" in name or "shift" in name else 1.0))
        for mod in m.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.copy_(torch.randn(mod.num_features, generator=g))
                mod.running_var.copy_(torch.rand(mod.num_features, generator=g) + 0.5)


def _bn(bn: torch.nn.BatchNorm2d, x: torch.Tensor) -> torch.Tensor:
    a = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return (x - bn.running_mean[:, None, None]) * a[:, None, None] + bn.bias[:, None, None]


def _bconv(x: torch.Tensor, conv: BinaryConv2d, stride: int) -> torch.Tensor:
    """Binary conv by hand: +1 padding, DoReFa weights E|w| sign(w)."""
    w = conv.weight.abs().mean() * _sign(conv.weight)
    return F.conv2d(F.pad(x, (1, 1, 1, 1), value=1.0), w, stride=stride)


def _rprelu(r: RPReLU, x: torch.Tensor) -> torch.Tensor:
    g, b, z = (t[:, None, None] for t in (r.shift_in, r.weight, r.shift_out))
    return torch.where(x > g, x - g + z, b * (x - g) + z)


@pytest.mark.parametrize("block", ["bireal", "reactnet"])
def test_basic_block_formula(block: str) -> None:
    """Eval-mode block output against the layout's formula written out by hand."""
    torch.manual_seed(0)
    blk = BinaryResNet(18, 4, "small", 3, block=block).layer2[0].eval()  # 4 -> 8 channels, stride 2
    _randomise(blk)
    x = torch.randn(2, 4, 7, 9)
    with torch.no_grad():
        y = blk(x)
        a1 = blk.conv1.act.threshold[:, None, None] if block == "reactnet" else 0.0
        a2 = blk.conv2.act.threshold[:, None, None] if block == "reactnet" else 0.0
        post1 = (lambda t: _rprelu(blk.act1, t)) if block == "reactnet" else (lambda t: t)
        post2 = (lambda t: _rprelu(blk.act2, t)) if block == "reactnet" else (lambda t: t)
        pooled = F.avg_pool2d(x, 2, 2, ceil_mode=True, count_include_pad=False)  # [2, 4, 4, 5]
        sc = _bn(blk.downsample[2], F.conv2d(pooled, blk.downsample[1].weight))
        h = post1(_bn(blk.bn1, _bconv(_sign(x - a1), blk.conv1, 2)) + sc)
        expect = post2(_bn(blk.bn2, _bconv(_sign(h - a2), blk.conv2, 1)) + h)
    assert y.shape == (2, 8, 4, 5)
    torch.testing.assert_close(y, expect, rtol=1e-4, atol=1e-4)


def test_paper_block_formula_unchanged() -> None:
    """paper: h = conv1(x) + shortcut(x), y = conv2(h) + h, conv = conv(pad(A(BN(x)), +1), B(W))."""
    torch.manual_seed(0)
    blk = BinaryResNet(18, 4, "small", 3, block="paper").layer2[0].eval()
    _randomise(blk)
    x = torch.randn(2, 4, 8, 8)
    with torch.no_grad():
        sc = _bn(blk.downsample[1], F.conv2d(x, blk.downsample[0].weight, stride=2))
        h = _bconv(_sign(_bn(blk.conv1.bn, x)), blk.conv1, 2) + sc
        expect = _bconv(_sign(_bn(blk.conv2.bn, h)), blk.conv2, 1) + h
        torch.testing.assert_close(blk(x), expect, rtol=1e-4, atol=1e-4)


def test_rprelu_hand_values() -> None:
    r = RPReLU(2)
    with torch.no_grad():
        r.shift_in.copy_(torch.tensor([1.0, -0.5]))  # gamma
        r.weight.copy_(torch.tensor([0.25, 2.0]))  # beta
        r.shift_out.copy_(torch.tensor([0.5, -1.0]))  # zeta
    x = torch.tensor([[[[3.0, 0.0]], [[0.5, -1.5]]]], requires_grad=True)  # [1, 2, 1, 2]
    y = r(x)
    # ch0: 3 > 1: 3 - 1 + 0.5 = 2.5; 0 <= 1: 0.25 (0 - 1) + 0.5 = 0.25
    # ch1: 0.5 > -0.5: 0.5 + 0.5 - 1 = 0; -1.5 <= -0.5: 2 (-1.5 + 0.5) - 1 = -3
    assert y.tolist() == [[[[2.5, 0.25]], [[0.0, -3.0]]]]
    y.sum().backward()
    assert x.grad.tolist() == [[[[1.0, 0.25]], [[1.0, 2.0]]]]
    assert r.shift_in.grad.tolist() == [-1.25, -3.0]  # -(1 + beta) per channel
    assert r.weight.grad.tolist() == [-1.0, -1.0]  # sum of (x - gamma) where x <= gamma
    assert r.shift_out.grad.tolist() == [2.0, 2.0]


@pytest.mark.parametrize("block", BLOCKS)
def test_twin_has_no_binarizer(block: str) -> None:
    for name, cfg in (("forestsnet", {**TINY, "block": block}), ("capsnet", {**CAPS, "block": block})):
        twin = build_model(name, full_precision_twin_config(name, cfg), None)
        convs = [m for m in twin.modules() if isinstance(m, BinaryConv2d)]
        assert convs and all(isinstance(c.wbin, IdentityWeight) and c.activation_precision == 32 for c in convs)
        if block == "reactnet":
            assert all(isinstance(c.act, RSign) and isinstance(c.act.inner, PReluActivation) for c in convs)
        else:
            assert all(isinstance(c.act, ReluActivation) for c in convs)
        binary = build_model(name, cfg, None)
        assert all(
            c.weight_precision == 1 and c.activation_precision == 1
            for c in binary.modules()
            if isinstance(c, BinaryConv2d)
        )
        # the same network: same parameter names, shapes apart from the twin's PReLU slopes
        extra = {n for n, _ in twin.named_parameters()} - {n for n, _ in binary.named_parameters()}
        assert all(n.endswith("act.inner.weight") for n in extra) and (bool(extra) == (block == "reactnet"))


def test_avgpool_downsample_shapes_and_none() -> None:
    assert avgpool_downsample(4, 4, 1) is None
    ds = avgpool_downsample(4, 8, 1)
    assert isinstance(ds[0], torch.nn.Identity) and ds(torch.randn(1, 4, 5, 5)).shape == (1, 8, 5, 5)
    assert avgpool_downsample(4, 8, 2)(torch.randn(1, 4, 7, 5)).shape == (1, 8, 4, 3)  # ceil, as the 3x3/2 conv


def test_unknown_block_is_one_line_error() -> None:
    for name, cfg in (("forestsnet", TINY), ("capsnet", CAPS)):
        with pytest.raises(ValueError, match=r"^block must be one of \['paper', 'bireal', 'reactnet'\], got 'xnor'$"):
            build_model(name, {**cfg, "block": "xnor"}, None)
    with pytest.raises(ValueError, match="stage1_stride must be 1 or 2"):
        build_model("forestsnet", {**TINY, "stage1_stride": 3}, None)
    with pytest.raises(ValueError, match="bireal"):
        BinaryResidualUnit(4, 4, 3, 1, "paper", "ste_sign", "ste_sign")


@pytest.mark.parametrize("block", ["bireal", "reactnet"])
def test_branch_gamma_scales_every_binary_branch_norm(block: str) -> None:
    from vprsearch.vpr.build import build_model

    cfg = dict(
        block=block,
        branch_gamma=0.1,
        width=4,
        stem="small",
        image_size=[16, 16],
        descriptor_dim=16,
        mixer_layers=1,
        out_rows=2,
    )
    m = build_model("forestsnet", cfg)
    gammas = [mod.bn1.weight for mod in m.backbone.modules() if hasattr(mod, "bn2")]
    assert len(gammas) == 8 and all(torch.all(g == 0.1) for g in gammas)
    assert torch.all(m.backbone.bn1.weight == 1.0)  # the stem's BatchNorm is not a branch
    with pytest.raises(ValueError, match="branch_gamma must be a number in \\[0, 1\\]"):
        build_model("forestsnet", {**cfg, "branch_gamma": 2})
