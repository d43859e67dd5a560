"""Binarizers: forward values and gradients against the formulas in vpr/binarizers.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vprsearch.vpr.binarizers import (
    ACTIVATION_BINARIZERS,
    WEIGHT_BINARIZERS,
    get_activation_binarizer,
    get_weight_binarizer,
)
from vprsearch.vpr.binarizers.activation import PReluActivation, RSign
from vprsearch.vpr.binarizers.ste import sign_pm1

# points inside and outside every break (+-1, +-2), the breaks themselves, and 0
X = np.array([-3.0, -2.5, -2.0, -1.5, -1.0, -0.5, -0.25, 0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])


def _run(binarizer, x: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, dL/dx, upstream g) for L = sum(g * y) with a random g."""
    g = np.random.default_rng(seed).normal(size=x.shape)
    xt = torch.tensor(x, dtype=torch.float32, requires_grad=True)
    y = binarizer(xt)
    (y * torch.tensor(g, dtype=torch.float32)).sum().backward()
    return y.detach().numpy(), xt.grad.numpy(), g


def np_sign(x: np.ndarray) -> np.ndarray:
    return np.where(x >= 0, 1.0, -1.0)


def test_sign_maps_zero_to_plus_one() -> None:
    assert sign_pm1(torch.tensor([0.0, -0.0, -1e-9, 1e-9])).tolist() == [1.0, 1.0, -1.0, 1.0]


def test_ste_sign() -> None:
    b = get_activation_binarizer("ste_sign")
    y, dx, g = _run(b, X)
    np.testing.assert_array_equal(y, np_sign(X))
    np.testing.assert_allclose(dx, g * (np.abs(X) <= 1), rtol=1e-6)
    assert b.precision == 1


def test_approx_sign() -> None:
    y, dx, g = _run(get_activation_binarizer("approx_sign"), X)
    np.testing.assert_array_equal(y, np_sign(X))
    expect = g * np.where(np.abs(X) <= 1, 2 - 2 * np.abs(X), 0.0)
    np.testing.assert_allclose(dx, expect, rtol=1e-6, atol=1e-7)
    # at x = 0.5 the slope is 1, at 0.25 it is 1.5
    i = list(X).index(0.25)
    assert dx[i] == pytest.approx(1.5 * g[i], rel=1e-6)


@pytest.mark.parametrize("bits", [1, 2, 3])
def test_dorefa_activation(bits: int) -> None:
    x = np.array([-0.5, 0.0, 0.1, 0.2, 0.4, 0.5, 0.6, 0.8, 1.0, 1.5])
    b = get_activation_binarizer("dorefa", bits=bits)
    y, dx, g = _run(b, x)
    n = 2**bits - 1
    np.testing.assert_allclose(y, np.round(np.clip(x, 0, 1) * n) / n, rtol=1e-6)
    np.testing.assert_allclose(dx, g * ((x >= 0) & (x <= 1)), rtol=1e-6)
    assert b.precision == bits
    assert len(np.unique(y)) <= 2**bits


def test_leaky_tanh() -> None:
    y, dx, g = _run(get_activation_binarizer("leaky_tanh"), X)
    np.testing.assert_array_equal(y, np_sign(X))
    np.testing.assert_allclose(dx, g * np.where(np.abs(X) <= 1, 1.0, 0.2), rtol=1e-6)


def _eq3_slope(x: np.ndarray) -> np.ndarray:
    a = np.abs(x)
    return np.where(a <= 1, 1.0, np.where(a <= 2, 0.2, 0.1))


def test_leaky_sign_slopes_at_named_points() -> None:
    pts = np.array([0.5, 1.5, 2.5, -0.5, -1.5, -2.5])
    xt = torch.tensor(pts, dtype=torch.float32, requires_grad=True)
    y = get_activation_binarizer("leaky_sign")(xt)
    y.sum().backward()
    np.testing.assert_allclose(xt.grad.numpy(), [1.0, 0.2, 0.1, 1.0, 0.2, 0.1], rtol=1e-6)
    assert y.tolist() == [1, 1, 1, -1, -1, -1]


def test_leaky_sign() -> None:
    b = get_activation_binarizer("leaky_sign")
    y, dx, g = _run(b, X)
    np.testing.assert_array_equal(y, np_sign(X))
    np.testing.assert_allclose(dx, g * _eq3_slope(X), rtol=1e-6)
    assert b.precision == 1


def test_leaky_sign_eq3_literal() -> None:
    b = get_activation_binarizer("leaky_sign_eq3")
    y, dx, g = _run(b, X)
    a = np.abs(X)
    mag = np.where(a <= 1, a, np.where(a <= 2, 1 + 0.2 * (a - 1), 1.2 + 0.1 * (a - 2)))
    np.testing.assert_allclose(y, np.sign(X) * mag, rtol=1e-6)
    np.testing.assert_allclose(dx, g * _eq3_slope(X), rtol=1e-6)
    assert b.precision == 32
    # continuous at the breaks
    eps = 1e-4
    for br in (1.0, 2.0):
        lo, hi = b(torch.tensor([br - eps, br + eps])).tolist()
        assert abs(hi - lo) < 1e-3


def test_none_activation_is_relu() -> None:
    b = get_activation_binarizer("none")
    y, dx, g = _run(b, X)
    np.testing.assert_allclose(y, np.maximum(X, 0))
    np.testing.assert_allclose(dx, g * (X > 0), rtol=1e-6)
    assert b.precision == 32 and b.pad_value == 0.0


def test_rsign_thresholds_per_channel() -> None:
    # x [B=1, C=2, 1, 3]; alpha = (0.5, -1.0): y = sign(x - alpha_c)
    x = torch.tensor([[[[0.0, 0.5, 1.2]], [[-1.5, -1.0, 0.2]]]], requires_grad=True)
    b = RSign(2, get_activation_binarizer("ste_sign"))
    with torch.no_grad():
        b.threshold.copy_(torch.tensor([0.5, -1.0]))
    y = b(x)
    # by hand: ch0: 0-0.5<0 -> -1, 0.5-0.5=0 -> +1, 0.7 -> +1; ch1: -0.5 -> -1, 0 -> +1, 1.2 -> +1
    assert y.tolist() == [[[[-1.0, 1.0, 1.0]], [[-1.0, 1.0, 1.0]]]]
    g = torch.tensor([[[[1.0, 2.0, 3.0]], [[4.0, 5.0, 6.0]]]])
    (y * g).sum().backward()
    # STE band |x - alpha| <= 1: ch0 shifted (-0.5, 0, 0.7) all in; ch1 (-0.5, 0, 1.2): last out
    assert x.grad.tolist() == [[[[1.0, 2.0, 3.0]], [[4.0, 5.0, 0.0]]]]
    assert b.threshold.grad.tolist() == [-6.0, -9.0]  # minus the channel sums of dL/dx
    assert b.precision == 1 and b.pad_value == 1.0 and b.name == "rsign(ste_sign)"


def test_prelu_twin_activation() -> None:
    x = torch.tensor([[[[-2.0, 3.0]], [[-1.0, 0.5]]]], requires_grad=True)
    b = PReluActivation(2)
    with torch.no_grad():
        b.weight.copy_(torch.tensor([0.25, 0.5]))
    y = b(x)
    assert y.tolist() == [[[[-0.5, 3.0]], [[-0.5, 0.5]]]]
    y.sum().backward()
    assert x.grad.tolist() == [[[[0.25, 1.0]], [[0.5, 1.0]]]]
    assert b.weight.grad.tolist() == [-2.0, -1.0]  # sum of x where x <= 0
    assert b.precision == 32 and b.pad_value == 0.0


# --------------------------------------------------------------------------- weights
def _wrun(name: str, bits: int, w: np.ndarray, seed: int = 1):
    b = get_weight_binarizer(name, bits=bits)
    y, dw, g = _run(b, w, seed)
    return b, y, dw, g


def _weights(seed: int = 0) -> np.ndarray:
    # [out=3, in=2, 2, 2], magnitudes on both sides of 1
    return np.random.default_rng(seed).normal(scale=1.2, size=(3, 2, 2, 2))


def test_ste_sign_weight() -> None:
    w = _weights()
    b, y, dw, g = _wrun("ste_sign", 1, w)
    np.testing.assert_array_equal(y, np_sign(w))
    np.testing.assert_allclose(dw, g * (np.abs(w) <= 1), rtol=1e-6)
    assert b.num_scales(w.shape) == 0


def test_magnitude_aware_sign_weight() -> None:
    w = _weights()
    b, y, dw, g = _wrun("magnitude_aware_sign", 1, w)
    alpha = np.abs(w).mean(axis=(1, 2, 3), keepdims=True)  # per output channel
    np.testing.assert_allclose(y, alpha * np_sign(w), rtol=1e-6)
    np.testing.assert_allclose(dw, g * alpha * (np.abs(w) <= 1), rtol=1e-5)
    assert b.num_scales(w.shape) == 3


def test_dorefa_weight_one_bit() -> None:
    w = _weights()
    b, y, dw, g = _wrun("dorefa", 1, w)
    np.testing.assert_allclose(y, np.abs(w).mean() * np_sign(w), rtol=1e-6)  # one scale per layer
    np.testing.assert_allclose(dw, g * (np.abs(w) <= 1), rtol=1e-6)  # clipped STE, E|w| a constant
    assert (np.abs(w) > 1).any() and (np.abs(w) <= 1).any()  # both sides of the clip exercised
    assert b.num_scales(w.shape) == 1 and b.precision == 1


@pytest.mark.parametrize("bits", [2, 3])
def test_dorefa_weight_k_bits(bits: int) -> None:
    w = _weights(seed=bits)
    b, y, dw, g = _wrun("dorefa", bits, w)
    n = 2**bits - 1
    t = np.tanh(w)
    m = np.abs(t).max()
    np.testing.assert_allclose(y, 2 * np.round((t / (2 * m) + 0.5) * n) / n - 1, rtol=1e-5, atol=1e-6)
    # Eq. 5 with dQ/dr = 1: d/dw_j sum_i g_i t_i / M, M = |t_m| (m = argmax)
    expect = g * (1 - t**2) / m
    i = np.unravel_index(np.abs(t).argmax(), t.shape)
    expect[i] -= np.sign(t[i]) * (1 - t[i] ** 2) / m**2 * (g * t).sum()
    np.testing.assert_allclose(dw, expect, rtol=1e-4, atol=1e-6)
    assert b.precision == bits and b.num_scales(w.shape) == 0
    assert len(np.unique(y)) <= 2**bits


def test_none_weight_is_identity() -> None:
    w = _weights()
    b, y, dw, g = _wrun("none", 1, w)
    np.testing.assert_allclose(y, w, rtol=1e-6)
    np.testing.assert_allclose(dw, g, rtol=1e-6)
    assert b.precision == 32


@pytest.mark.parametrize(
    "name,bits", [("ste_sign", 1), ("magnitude_aware_sign", 1), ("dorefa", 1), ("dorefa", 2), ("dorefa", 4)]
)
def test_encode_decode_is_bit_identical(name: str, bits: int) -> None:
    torch.manual_seed(0)
    w = torch.randn(5, 4, 3, 3)
    b = get_weight_binarizer(name, bits=bits)
    codes, scales = b.encode(w)
    assert codes.dtype == torch.uint8 and int(codes.max()) < 2**b.precision
    assert (0 if scales is None else scales.numel()) == b.num_scales(w.shape)
    assert torch.equal(b.decode(codes, scales), b(w))


def test_every_binarizer_has_docstring_and_precision() -> None:
    for name, cls in {**ACTIVATION_BINARIZERS, **WEIGHT_BINARIZERS}.items():
        m = cls()
        doc = (cls.__doc__ or "").lower()
        assert "forward" in doc and "backward" in doc, name
        assert m.precision in (1, 32), name


def test_unknown_names_list_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match="leaky_sign"):
        get_activation_binarizer("leaky")
    with pytest.raises(ValueError, match="magnitude_aware_sign"):
        get_weight_binarizer("xnor")
    with pytest.raises(ValueError, match="weight_bits"):
        get_weight_binarizer("dorefa", bits=0)
