"""Aggregators: dimensions, unit norm, hand-computed cases, gradient flow."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from vprsearch.vpr.aggregators import AGGREGATORS, MixerForests, build_aggregator
from vprsearch.vpr.forestsnet import ForestsNet


def _feat(seed: int = 0, shape: tuple[int, ...] = (3, 8, 4, 5)) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g)


@pytest.mark.parametrize("name", AGGREGATORS)
def test_dimension_and_unit_norm(name: str) -> None:
    torch.manual_seed(0)
    x = _feat()  # [B=3, C=8, 4, 5]
    agg = build_aggregator(name, 8, (4, 5), descriptor_dim=12, out_rows=3, mixer_layers=2)
    d = agg(x)
    expect = 8 if name in ("avg", "gem") else 12
    assert d.shape == (3, expect) and agg.out_dim == expect
    torch.testing.assert_close(d.norm(dim=1), torch.ones(3))


def test_avg_and_gem_by_hand() -> None:
    x = _feat().abs() + 0.1
    torch.testing.assert_close(build_aggregator("avg", 8, (4, 5))(x), F.normalize(x.mean((2, 3)), dim=1))
    gem = build_aggregator("gem", 8, (4, 5))
    assert gem.p.item() == 3.0 and gem.eps == 1e-6
    by_hand = (x**3).mean((2, 3)) ** (1 / 3)
    torch.testing.assert_close(gem(x), F.normalize(by_hand, dim=1))
    # negative activations are clamped to eps before the power
    xn = -x
    torch.testing.assert_close(gem(xn), F.normalize(torch.full((3, 8), 1e-6), dim=1))


def test_cosplace_by_hand() -> None:
    torch.manual_seed(0)
    x = _feat()
    agg = build_aggregator("cosplace", 8, (4, 5), descriptor_dim=6)
    xn = F.normalize(x, dim=1)
    g = (xn.clamp(min=1e-6) ** 3).mean((2, 3)) ** (1 / 3)
    by_hand = F.normalize(g @ agg.fc.weight.T + agg.fc.bias, dim=1)
    torch.testing.assert_close(agg(x), by_hand)


def test_mixer_with_no_blocks_is_the_two_projections() -> None:
    torch.manual_seed(0)
    x = _feat()  # [B, c=8, h=4, w=5], n = 20
    agg = MixerForests(8, (4, 5), descriptor_dim=12, out_rows=3, mixer_layers=0)
    wc, bc = agg.channel_proj.weight, agg.channel_proj.bias  # [4, 8], [4]
    wr, br = agg.row_proj.weight, agg.row_proj.bias  # [3, 20], [3]
    z = x.flatten(2)  # [B, 8, 20]
    zc = torch.einsum("dc,bcn->bdn", wc, z) + bc[None, :, None]  # [B, 4, 20]
    zr = torch.einsum("rn,bdn->bdr", wr, zc) + br[None, None, :]  # [B, 4, 3]
    torch.testing.assert_close(agg(x), F.normalize(zr.reshape(3, -1), dim=1))


def test_mixer_block_by_hand_and_layernorm_option() -> None:
    torch.manual_seed(0)
    x = _feat()
    for ln in (True, False):
        agg = MixerForests(8, (4, 5), descriptor_dim=12, out_rows=3, mixer_layers=1, layernorm=ln)
        blk = agg.mix[0]
        z = x.flatten(2)  # [B, 8, 20]
        zn = F.layer_norm(z, (20,), blk.norm.weight, blk.norm.bias) if ln else z
        z1 = z + torch.relu(zn @ blk.fc1.weight.T + blk.fc1.bias) @ blk.fc2.weight.T + blk.fc2.bias
        assert blk.fc1.weight.shape == (20, 20)  # mlp_ratio 1
        zc = z1.transpose(1, 2) @ agg.channel_proj.weight.T + agg.channel_proj.bias  # [B, 20, 4]
        zr = zc.transpose(1, 2) @ agg.row_proj.weight.T + agg.row_proj.bias  # [B, 4, 3]
        torch.testing.assert_close(agg(x), F.normalize(zr.flatten(1), dim=1))
        assert any(isinstance(m, torch.nn.LayerNorm) for m in agg.modules()) == ln


def test_mixer_errors() -> None:
    with pytest.raises(ValueError, match="multiple of out_rows"):
        MixerForests(8, (4, 5), descriptor_dim=10, out_rows=4)
    agg = MixerForests(8, (4, 5), descriptor_dim=12, out_rows=3)
    with pytest.raises(ValueError, match="image_size"):
        agg(torch.randn(1, 8, 5, 5))
    with pytest.raises(ValueError, match="allowed"):
        build_aggregator("netvlad", 8, (4, 5))


@pytest.mark.parametrize("name", AGGREGATORS)
def test_gradients_reach_the_backbone(name: str) -> None:
    torch.manual_seed(0)
    net = ForestsNet(18, 4, "small", aggregator=name, mixer_layers=1, descriptor_dim=16, image_size=(16, 16))
    d = net(torch.randn(2, 3, 16, 16))
    (d * torch.randn_like(d)).sum().backward()
    assert net.backbone.conv1.weight.grad.abs().sum() > 0
    assert net.backbone.layer4[-1].conv2.weight.grad.abs().sum() > 0
