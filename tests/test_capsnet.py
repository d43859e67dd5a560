from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from vprsearch.vpr.capsnet import CapsNetDescriptor, dynamic_routing, squash
from vprsearch.vpr.layers import BinaryConv2d

TINY = dict(depth=2, width=8, routing_iters=3, descriptor_dim=32, capsule_dim=8, primary_types=4, primary_grid=2)


def test_squash_on_hand_vector():
    s = torch.tensor([[3.0, 4.0], [0.0, 0.0]], requires_grad=True)
    v = squash(s, eps=1e-8)
    # |s|^2 = 25: v = 25/26 * s / sqrt(25 + eps)
    expected = 25.0 / 26.0 * torch.tensor([3.0, 4.0]) / np.sqrt(25.0 + 1e-8)
    torch.testing.assert_close(v[0], expected)
    assert float(v[0].detach().norm()) == pytest.approx(25.0 / 26.0, rel=1e-6)
    torch.testing.assert_close(v[1], torch.zeros(2))  # zero vector: no NaN
    v.sum().backward()
    assert torch.isfinite(s.grad).all()


def test_squash_length_is_below_one_and_monotone():
    lengths = torch.tensor([0.1, 1.0, 10.0, 1e3])
    s = lengths[:, None] * torch.tensor([[0.6, 0.8]])
    out = squash(s).norm(dim=-1)
    torch.testing.assert_close(out, lengths**2 / (1 + lengths**2), rtol=1e-5, atol=1e-7)
    assert (out < 1).all() and (out.diff() > 0).all()


def test_dynamic_routing_against_procedure_1():
    g = torch.Generator().manual_seed(0)
    u_hat = torch.randn(2, 5, 3, 4, generator=g)  # [B, N, K, D]
    v, c = dynamic_routing(u_hat, iters=2)
    # by hand: iteration 1 uniform c = 1/K; b = u_hat . v1; iteration 2 c = softmax_K(b)
    s1 = (u_hat / 3.0).sum(dim=1)  # [B, K, D]
    n1 = (s1**2).sum(-1, keepdim=True)
    v1 = n1 / (1 + n1) * s1 / torch.sqrt(n1 + 1e-8)
    b = (u_hat * v1[:, None]).sum(-1)  # [B, N, K]
    c2 = torch.exp(b) / torch.exp(b).sum(dim=2, keepdim=True)
    s2 = (c2[..., None] * u_hat).sum(1)
    n2 = (s2**2).sum(-1, keepdim=True)
    torch.testing.assert_close(c, c2)
    torch.testing.assert_close(v, n2 / (1 + n2) * s2 / torch.sqrt(n2 + 1e-8))
    _, c_one = dynamic_routing(u_hat, iters=1)
    torch.testing.assert_close(c_one, torch.full_like(c_one, 1 / 3))


@pytest.mark.parametrize("binary", [False, True])
def test_routing_sums_to_one_and_capsules_shorter_than_one(binary):
    torch.manual_seed(0)
    kw = dict(activation_binarizer="ste_sign", weight_binarizer="ste_sign") if binary else {}
    model = CapsNetDescriptor(**TINY, **kw).eval()
    x = torch.rand(3, 3, 32, 32)
    desc, info = model(x, return_routing=True)
    c = info["coupling"]
    assert c.shape == (3, model.num_primary, model.num_capsules) == (3, 16, 4)
    torch.testing.assert_close(c.sum(dim=2), torch.ones(3, 16))
    assert (info["capsules"].norm(dim=-1) < 1).all()
    assert (info["primary"].norm(dim=-1) < 1).all()
    torch.testing.assert_close(desc, F.normalize(info["capsules"].flatten(1), dim=1))


@pytest.mark.parametrize("hw", [(64, 64), (64, 32)])
def test_descriptor_shapes(hw):
    torch.manual_seed(1)
    model = CapsNetDescriptor(depth=3, width=8, routing_iters=2, descriptor_dim=64, capsule_dim=16).eval()
    with torch.inference_mode():
        desc = model(torch.rand(2, 3, *hw))
    assert desc.shape == (2, 64)
    torch.testing.assert_close(desc.norm(dim=1), torch.ones(2))
    assert model.num_primary == 8 * 4 * 4  # bounded by the 4x4 pooled grid, not the image


def test_binary_layers_are_binaryconv2d_and_first_conv_is_float():
    model = CapsNetDescriptor(**TINY, activation_binarizer="leaky_sign", weight_binarizer="dorefa")
    binary = [m for m in model.modules() if isinstance(m, BinaryConv2d)]
    assert len(binary) == TINY["depth"] - 1 + 1  # depth-1 feature convs + primary conv
    assert all(m.is_binary for m in binary)
    assert isinstance(model.features[0][0], torch.nn.Conv2d)
    twin = CapsNetDescriptor(**TINY)
    assert not any(m.is_binary for m in twin.modules() if isinstance(m, BinaryConv2d))
    n_params = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert n_params(model) == n_params(twin)  # the twin is the same network


@pytest.mark.parametrize("binary", [False, True])
def test_one_adam_step_lowers_cross_entropy(binary):
    torch.manual_seed(2)
    kw = dict(activation_binarizer="leaky_sign", weight_binarizer="ste_sign") if binary else {}
    model = CapsNetDescriptor(**TINY, num_places=4, **kw)
    x = torch.rand(8, 3, 32, 32)
    y = torch.arange(8) % 4
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def loss_fn() -> torch.Tensor:
        return F.cross_entropy(model.classifier(model(x)), y)

    before = loss_fn()
    opt.zero_grad()
    before.backward()
    opt.step()
    with torch.no_grad():
        after = loss_fn()
    assert float(after) < float(before.detach())


def test_classifier_absent_without_places_and_errors():
    assert CapsNetDescriptor(**TINY).classifier is None
    assert CapsNetDescriptor(**TINY, num_places=5).classifier.out_features == 5
    with pytest.raises(ValueError, match="multiple of capsule_dim"):
        CapsNetDescriptor(depth=2, width=8, routing_iters=1, descriptor_dim=30, capsule_dim=8)
    with pytest.raises(ValueError, match="routing_iters"):
        CapsNetDescriptor(**{**TINY, "routing_iters": 0})
    with pytest.raises(ValueError, match=r"\[B, 3, H, W\]"):
        CapsNetDescriptor(**TINY)(torch.rand(2, 1, 16, 16))
