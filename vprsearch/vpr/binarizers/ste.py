"""Straight-through building blocks shared by the activation and the weight binarizers.

``sign_pm1`` (sign with sign(0) = +1), the clipped gradient band 1[|x| <= t] and the STE
sign itself (:class:`SteSignFn`, used for activations and weights alike), and the check
of a k-bit setting. The binarizers: :mod:`vprsearch.vpr.binarizers.activation`,
:mod:`vprsearch.vpr.binarizers.weight` (both re-exported by :mod:`vprsearch.vpr.binarizers`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["sign_pm1", "SteSignFn"]


def sign_pm1(x: Tensor) -> Tensor:
    """sign(x) in {-1, +1} with sign(0) = +1 (ForestsNet Eq. 1: 1 if x >= 0).

    copysign(1, x + 0) is ~10x faster than torch.where on CPU; adding +0.0 turns
    -0.0 into +0.0 so that sign(-0) = +1 too.
    """
    return torch.ones_like(x).copysign_(x.add(0.0))


def _above(t: float) -> float:
    """The float32 just above t, so that a strict |x| < _above(t) means |x| <= t."""
    return float(np.nextafter(np.float32(t), np.float32(np.inf)))


_HARDTANH_BACKWARD = torch.ops.aten.hardtanh_backward


def _band(g: Tensor, x: Tensor, t: float) -> Tensor:
    """g * 1[|x| <= t] in one pass (aten's hardtanh_backward keeps g where -b < x < b)."""
    b = _above(t)
    return _HARDTANH_BACKWARD(g, x, -b, b)


class SteSignFn(torch.autograd.Function):
    """STE sign (Courbariaux et al. 2016; ForestsNet Eqs. 1-2).

    forward:  y = +1 if x >= 0 else -1
    backward: dL/dx = dL/dy * 1[|x| <= t_clip],  t_clip = 1
    """

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        ctx.save_for_backward(x)
        return sign_pm1(x)

    @staticmethod
    def backward(ctx, g: Tensor) -> Tensor:
        (x,) = ctx.saved_tensors
        return _band(g, x, 1.0)


def _check_bits(bits: int, key: str) -> int:
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 8:
        raise ValueError(f"{key} must be an int in 1..8, got {bits!r}")
    return bits


# binarizers whose precision is set by ``bits``; the others ignore it
_BITS_AWARE = {"dorefa"}
