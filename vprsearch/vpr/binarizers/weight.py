"""Weight binarizers (quantizers) with straight-through gradients, in Larq's style.

Every binarizer is an ``nn.Module`` whose docstring (or its ``torch.autograd.Function``'s)
gives the forward and the backward formula and the source. Each carries ``precision``
(bits per weight at deployment), a ``name``, ``scale_kind`` ("none", "layer" or
"channel": how many 32-bit scales the deployed layer stores) and ``encode``/``decode``:
``encode(w)`` gives the integer codes and 32-bit scales written to a packed file, and
``decode(codes, scales)`` rebuilds the binarized weight bit for bit (the forward pass
computes it with the same float32 operations). Sign maps 0 to +1
(:func:`vprsearch.vpr.binarizers.ste.sign_pm1`).

Lookup by name: ``get_weight_binarizer(name, bits=1)``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .ste import _BITS_AWARE, SteSignFn, _band, _check_bits, sign_pm1

__all__ = ["WeightBinarizer", "WEIGHT_BINARIZERS", "get_weight_binarizer"]


# --------------------------------------------------------------------------- #
# autograd Functions
# --------------------------------------------------------------------------- #
class ScaledSignFn(torch.autograd.Function):
    """alpha * sign(w) with a clipped or plain straight-through gradient.

    forward:  y = alpha * sign(w)      (alpha given, treated as a constant)
    backward: dL/dw = dL/dy * alpha * 1[|w| <= clip]   (clip = None: dL/dw = dL/dy)
    """

    @staticmethod
    def forward(ctx, w: Tensor, alpha: Tensor, clip: float | None, scale_grad: bool) -> Tensor:
        ctx.save_for_backward(w, alpha)
        ctx.clip = clip
        ctx.scale_grad = scale_grad
        return alpha * sign_pm1(w)

    @staticmethod
    def backward(ctx, g: Tensor):
        w, alpha = ctx.saved_tensors
        grad = g * alpha if ctx.scale_grad else g
        if ctx.clip is not None:
            grad = _band(grad, w, ctx.clip)
        return grad, None, None, None


class RoundSteFn(torch.autograd.Function):
    """Q_k of DoReFa-Net: forward round(r (2^k - 1)) / (2^k - 1), backward identity."""

    @staticmethod
    def forward(ctx, r: Tensor, bits: int) -> Tensor:
        n = float(2**bits - 1)
        return torch.round(r * n) / n

    @staticmethod
    def backward(ctx, g: Tensor):
        return g, None


# --------------------------------------------------------------------------- #
# modules
# --------------------------------------------------------------------------- #
class WeightBinarizer(nn.Module):
    """Base class for weight binarizers.

    ``precision``: bits per weight; ``scale_kind``: "none" | "layer" | "channel"
    (32-bit scales stored per layer or per output channel, dim 0 of the weight).
    """

    name: str = ""
    precision: int = 1
    scale_kind: str = "none"

    def num_scales(self, shape: torch.Size | tuple[int, ...]) -> int:
        """Number of 32-bit scales a deployed weight of ``shape`` stores."""
        return {"none": 0, "layer": 1, "channel": int(shape[0])}[self.scale_kind]

    def scales(self, w: Tensor) -> Tensor | None:
        """The 32-bit scales of ``w`` (shape broadcastable to w), or None."""
        return None

    def encode(self, w: Tensor) -> tuple[Tensor, Tensor | None]:
        """Integer codes in [0, 2^precision) (uint8) and scales, from latent ``w``."""
        with torch.no_grad():
            return (w >= 0).to(torch.uint8), self.scales(w)

    def decode(self, codes: Tensor, scales: Tensor | None) -> Tensor:
        """Binarized weight from ``encode``'s output, bit-identical to ``forward``."""
        s = torch.where(codes > 0, 1.0, -1.0).to(torch.float32)
        return s if scales is None else scales * s

    def extra_repr(self) -> str:
        return f"name={self.name}, precision={self.precision}, scales={self.scale_kind}"


class SteSignWeight(WeightBinarizer):
    """STE sign for weights (Courbariaux et al. 2016; ForestsNet Eqs. 1-2).

    forward:  w_b = sign(w) in {-1, +1}
    backward: dL/dw = dL/dw_b * 1[|w| <= 1]
    """

    name = "ste_sign"

    def forward(self, w: Tensor) -> Tensor:
        return SteSignFn.apply(w)


class MagnitudeAwareSign(WeightBinarizer):
    """Magnitude-aware sign (Bi-Real Net, Liu et al. 2018, Eq. 6; Larq's version).

    forward:  w_b = alpha_c * sign(w),  alpha_c = mean |w| over output channel c
    backward: dL/dw = dL/dw_b * alpha_c * 1[|w| <= 1]  (alpha_c a constant, as Larq)
    """

    name, scale_kind = "magnitude_aware_sign", "channel"

    def scales(self, w: Tensor) -> Tensor:
        # [out, 1, ..., 1]: one scale per output channel
        return w.detach().abs().mean(dim=tuple(range(1, w.dim())), keepdim=True)

    def forward(self, w: Tensor) -> Tensor:
        return ScaledSignFn.apply(w, self.scales(w), 1.0, True)


class DorefaWeight(WeightBinarizer):
    """DoReFa weight quantizer (Zhou et al. 2016; ForestsNet Eqs. 4-5).

    k = 1: forward w_b = E|w| * sign(w), one scale E|w| per layer (DoReFa-Net
        Sec. 2.3 defines exactly this: a constant scalar for all filters of the layer,
        not XNOR-Net's per-channel scales, so bit-convolution kernels stay usable);
        backward dL/dw = dL/dw_b * 1[|w| <= 1] (clipped STE, E|w| a constant).
        DoReFa-Net itself writes the identity dL/dw = dL/dw_b; the clip is the one of
        BinaryNet / Bi-Real Net / Larq's ste_sign, which stops latent weights from
        drifting where their sign can no longer change (vprsearch issue 11).
    k >= 2 (ForestsNet Eq. 4, affine map to [-1, 1] applied):
        forward w_b = 2 Q_k( tanh(w) / (2 max|tanh(w)|) + 1/2 ) - 1,
        Q_k(r) = round((2^k - 1) r) / (2^k - 1),
        backward (Eq. 5): dL/dw = dw_b/dw * dL/dw_b with Q_k's derivative taken as 1,
        i.e. the exact derivative of 2 (tanh(w) / (2 max|tanh w|) + 1/2) - 1,
        the max term included (as in DoReFa-Net's reference code).
    """

    name = "dorefa"

    def __init__(self, bits: int = 1) -> None:
        super().__init__()
        self.precision = _check_bits(bits, "weight_bits")
        self.scale_kind = "layer" if self.precision == 1 else "none"

    def scales(self, w: Tensor) -> Tensor | None:
        if self.precision != 1:
            return None
        return w.detach().abs().mean().reshape([1] * w.dim())

    def _unit(self, w: Tensor) -> Tensor:
        t = torch.tanh(w)
        return t / (2 * t.abs().max()) + 0.5

    def forward(self, w: Tensor) -> Tensor:
        if self.precision == 1:
            return ScaledSignFn.apply(w, self.scales(w), 1.0, False)
        return 2 * RoundSteFn.apply(self._unit(w), self.precision) - 1

    def encode(self, w: Tensor) -> tuple[Tensor, Tensor | None]:
        if self.precision == 1:
            return super().encode(w)
        with torch.no_grad():
            n = float(2**self.precision - 1)
            return torch.round(self._unit(w) * n).to(torch.uint8), None

    def decode(self, codes: Tensor, scales: Tensor | None) -> Tensor:
        if self.precision == 1:
            return super().decode(codes, scales)
        n = float(2**self.precision - 1)
        # same float32 operations as forward: round(r n) / n, then 2 q - 1
        return 2 * (codes.to(torch.float32) / n) - 1


class IdentityWeight(WeightBinarizer):
    """Full-precision weights ("none"): forward w_b = w, backward dL/dw = dL/dw_b (32 bit)."""

    name, precision = "none", 32

    def forward(self, w: Tensor) -> Tensor:
        return w

    def encode(self, w: Tensor) -> tuple[Tensor, Tensor | None]:
        raise ValueError("weight binarizer 'none' keeps float32 weights; nothing to encode")


WEIGHT_BINARIZERS: dict[str, type[WeightBinarizer]] = {
    "ste_sign": SteSignWeight,
    "magnitude_aware_sign": MagnitudeAwareSign,
    "dorefa": DorefaWeight,
    "none": IdentityWeight,
}


def get_weight_binarizer(name: str, bits: int = 1) -> WeightBinarizer:
    """A new weight binarizer module by name (``bits`` used by ``dorefa`` only)."""
    if name not in WEIGHT_BINARIZERS:
        raise ValueError(f"unknown weight binarizer {name!r}; allowed: {sorted(WEIGHT_BINARIZERS)}")
    cls = WEIGHT_BINARIZERS[name]
    return cls(bits) if name in _BITS_AWARE else cls()
