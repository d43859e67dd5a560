"""Activation and weight binarizers (quantizers) with straight-through gradients.

Every binarizer is an ``nn.Module`` wrapping a ``torch.autograd.Function`` whose
docstring gives the forward and the backward formula and the source. Each module
has a ``precision`` attribute (bits per value at deployment) and a ``name``.

Sign maps 0 to +1 (``torch.sign(0)`` is 0, which is not a binary value), see
``sign_pm1``.

Activation binarizers also carry ``pad_value``: the value a binary conv pads its
binarized input with (+1, a legal level of every binarizer here, so the conv stays
XNOR/popcount-deployable; 0 for the full-precision ``none``).

Weight binarizers carry ``scale_kind`` ("none", "layer" or "channel": how many
32-bit scales the deployed layer stores) and ``encode``/``decode``: ``encode(w)``
gives the integer codes and 32-bit scales written to a packed file, and
``decode(codes, scales)`` rebuilds the binarized weight bit for bit (the forward
pass computes it with the same float32 operations).

Lookup by name: ``get_activation_binarizer(name, bits=1)``,
``get_weight_binarizer(name, bits=1)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor, nn

__all__ = [
    "sign_pm1",
    "ActivationBinarizer",
    "PReluActivation",
    "RSign",
    "WeightBinarizer",
    "ACTIVATION_BINARIZERS",
    "WEIGHT_BINARIZERS",
    "get_activation_binarizer",
    "get_weight_binarizer",
]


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


# --------------------------------------------------------------------------- #
# autograd Functions: activations
# --------------------------------------------------------------------------- #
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


class ApproxSignFn(torch.autograd.Function):
    """ApproxSign (Bi-Real Net, Liu et al. 2018, Eq. 5).

    forward:  y = +1 if x >= 0 else -1
    backward: dL/dx = dL/dy * (2 - 2|x|) if |x| <= 1 else 0
    """

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        ctx.save_for_backward(x)
        return sign_pm1(x)

    @staticmethod
    def backward(ctx, g: Tensor) -> Tensor:
        (x,) = ctx.saved_tensors
        return g * (2.0 - 2.0 * x.abs()).clamp_min(0.0)


class LeakyTanhFn(torch.autograd.Function):
    """Leaky tanh sign (Larq's leaky_tanh gradient; Geiger et al. 2020).

    forward:  y = +1 if x >= 0 else -1
    backward: dL/dx = dL/dy * (1 if |x| <= 1 else 0.2)
    """

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        ctx.save_for_backward(x)
        return sign_pm1(x)

    @staticmethod
    def backward(ctx, g: Tensor) -> Tensor:
        (x,) = ctx.saved_tensors
        # 0.2 g + 0.8 g 1[|x| <= 1]
        return _band(g, x, 1.0).mul_(0.8).add_(g, alpha=0.2)


def _leaky_sign_grad(g: Tensor, x: Tensor) -> Tensor:
    """g times the slope of ForestsNet Eq. 3: 1 on |x| <= 1, 0.2 on 1 < |x| <= 2, 0.1 beyond.

    = 0.8 g 1[|x| <= 1] + 0.1 g 1[|x| <= 2] + 0.1 g
    """
    return _band(g, x, 1.0).mul_(0.8).add_(_band(g, x, 2.0), alpha=0.1).add_(g, alpha=0.1)


class LeakySignFn(torch.autograd.Function):
    """Leaky Sign, binary reading (ForestsNet Eq. 3 as the gradient; vprsearch default).

    forward:  y = +1 if x >= 0 else -1          (1-bit activations)
    backward: dL/dx = dL/dy * s(x),  s = 1 on |x| <= 1, 0.2 on 1 < |x| <= 2,
              0.1 on |x| > 2 (the slopes of Eq. 3)
    """

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        ctx.save_for_backward(x)
        return sign_pm1(x)

    @staticmethod
    def backward(ctx, g: Tensor) -> Tensor:
        (x,) = ctx.saved_tensors
        return _leaky_sign_grad(g, x)


class LeakySignEq3Fn(torch.autograd.Function):
    """Leaky Sign, literal reading of ForestsNet Eq. 3 (real-valued output, 32 bit).

    forward (continuous, alpha = 0.2 on 1 < |x| <= 2, 0.1 beyond):
        y = x                                  if |x| <= 1
        y = sgn(x) * (1 + 0.2 (|x| - 1))       if 1 < |x| <= 2
        y = sgn(x) * (1.2 + 0.1 (|x| - 2))     if |x| > 2
    backward: dL/dx = dL/dy * s(x), s = 1, 0.2, 0.1 on those pieces.
    """

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        ctx.save_for_backward(x)
        a = x.abs()
        mag = torch.where(a <= 1, a, torch.where(a <= 2, 1 + 0.2 * (a - 1), 1.2 + 0.1 * (a - 2)))
        return torch.where(x >= 0, mag, -mag)

    @staticmethod
    def backward(ctx, g: Tensor) -> Tensor:
        (x,) = ctx.saved_tensors
        return _leaky_sign_grad(g, x)


class DorefaActFn(torch.autograd.Function):
    """DoReFa activation quantizer (Zhou et al. 2016, Eq. 3 of DoReFa-Net), k bits.

    forward:  y = round(clip(x, 0, 1) * (2^k - 1)) / (2^k - 1)
    backward: dL/dx = dL/dy * 1[0 <= x <= 1]
    """

    @staticmethod
    def forward(ctx, x: Tensor, bits: int) -> Tensor:
        ctx.save_for_backward(x)
        n = float(2**bits - 1)
        return torch.round(x.clamp(0.0, 1.0) * n) / n

    @staticmethod
    def backward(ctx, g: Tensor):
        (x,) = ctx.saved_tensors
        return g * ((x >= 0) & (x <= 1)).to(g.dtype), None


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
# autograd Functions: weights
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


# --------------------------------------------------------------------------- #
# modules
# --------------------------------------------------------------------------- #
class ActivationBinarizer(nn.Module):
    """Base class: ``precision`` bits per activation, ``pad_value`` for binary convs."""

    name: str = ""
    precision: int = 1
    pad_value: float = 1.0

    def extra_repr(self) -> str:
        return f"name={self.name}, precision={self.precision}"


class _FnActivation(ActivationBinarizer):
    fn: Callable[..., Tensor]

    def forward(self, x: Tensor) -> Tensor:
        return type(self).fn(x)


class SteSign(_FnActivation):
    __doc__ = SteSignFn.__doc__
    name, fn = "ste_sign", SteSignFn.apply


class ApproxSign(_FnActivation):
    __doc__ = ApproxSignFn.__doc__
    name, fn = "approx_sign", ApproxSignFn.apply


class LeakyTanh(_FnActivation):
    __doc__ = LeakyTanhFn.__doc__
    name, fn = "leaky_tanh", LeakyTanhFn.apply


class LeakySign(_FnActivation):
    __doc__ = LeakySignFn.__doc__
    name, fn = "leaky_sign", LeakySignFn.apply


class LeakySignEq3(_FnActivation):
    __doc__ = LeakySignEq3Fn.__doc__
    name, fn, precision = "leaky_sign_eq3", LeakySignEq3Fn.apply, 32


class DorefaActivation(ActivationBinarizer):
    __doc__ = DorefaActFn.__doc__
    name = "dorefa"

    def __init__(self, bits: int = 1) -> None:
        super().__init__()
        self.precision = _check_bits(bits, "activation_bits")

    def forward(self, x: Tensor) -> Tensor:
        return DorefaActFn.apply(x, self.precision)


class ReluActivation(ActivationBinarizer):
    """Full-precision twin's activation ("none"), ReLU: forward y = max(x, 0),
    backward dL/dx = dL/dy * 1[x > 0].

    The twin of a binary ResNet uses ReLU where the binary net binarizes
    (docs/architecture.md, "The full-precision twin"); padding is then the usual zero padding.
    """

    name, precision, pad_value = "none", 32, 0.0

    def forward(self, x: Tensor) -> Tensor:
        return torch.relu(x)


class PReluActivation(ActivationBinarizer):
    """Full-precision twin's activation for ``block: reactnet`` ("prelu"), per channel.

    forward:  y = x if x > 0 else beta_c * x       (He et al. 2015; beta_c init 0.25)
    backward: dL/dx = dL/dy * (1 if x > 0 else beta_c),
              dL/dbeta_c = sum over channel c of dL/dy * x * 1[x <= 0]
    Zero padding, 32 bit. Built by the block (it needs the channel count), not by name.
    """

    name, precision, pad_value = "prelu", 32, 0.0

    def __init__(self, channels: int, init: float = 0.25) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.full((channels,), float(init)))  # beta [C]

    def forward(self, x: Tensor) -> Tensor:
        return torch.nn.functional.prelu(x, self.weight)  # [B, C, H, W]


class RSign(ActivationBinarizer):
    """ReActSign (ReActNet, Liu et al. 2020, Eq. 1): a learnable threshold per channel.

    forward:  y = A(x - alpha_c)   (A: the wrapped activation binarizer; for sign,
              y = +1 if x >= alpha_c else -1, vprsearch's sign(0) = +1 convention;
              ReActNet writes x > alpha_c, which differs only at x = alpha_c)
    backward: dL/dx = dL/dy * A'(x - alpha_c),
              dL/dalpha_c = - sum over channel c of dL/dy * A'(x - alpha_c)
    alpha_c init 0 (ReActNet's LearnableBias). ``precision`` and ``pad_value`` are
    A's, so a binary A keeps the conv XNOR-deployable (the threshold is a
    per-channel 32-bit number, folded into the comparison at deployment).
    For the full-precision twin A is ``PReluActivation``, as in ReActNet's real-valued
    network (Liu et al. 2020).
    """

    def __init__(self, channels: int, inner: ActivationBinarizer) -> None:
        super().__init__()
        self.inner = inner
        self.threshold = nn.Parameter(torch.zeros(channels))  # alpha [C]
        self.name = f"rsign({inner.name})"
        self.precision, self.pad_value = inner.precision, inner.pad_value

    def forward(self, x: Tensor) -> Tensor:
        return self.inner(x - self.threshold[None, :, None, None])  # [B, C, H, W]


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


def _check_bits(bits: int, key: str) -> int:
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 8:
        raise ValueError(f"{key} must be an int in 1..8, got {bits!r}")
    return bits


ACTIVATION_BINARIZERS: dict[str, type[ActivationBinarizer]] = {
    "ste_sign": SteSign,
    "approx_sign": ApproxSign,
    "dorefa": DorefaActivation,
    "leaky_tanh": LeakyTanh,
    "leaky_sign": LeakySign,
    "leaky_sign_eq3": LeakySignEq3,
    "none": ReluActivation,
}

WEIGHT_BINARIZERS: dict[str, type[WeightBinarizer]] = {
    "ste_sign": SteSignWeight,
    "magnitude_aware_sign": MagnitudeAwareSign,
    "dorefa": DorefaWeight,
    "none": IdentityWeight,
}

# binarizers whose precision is set by ``bits``; the others ignore it
_BITS_AWARE = {"dorefa"}


def get_activation_binarizer(name: str, bits: int = 1) -> ActivationBinarizer:
    """A new activation binarizer module by name (``bits`` used by ``dorefa`` only)."""
    if name not in ACTIVATION_BINARIZERS:
        raise ValueError(f"unknown activation binarizer {name!r}; allowed: {sorted(ACTIVATION_BINARIZERS)}")
    cls = ACTIVATION_BINARIZERS[name]
    return cls(bits) if name in _BITS_AWARE else cls()


def get_weight_binarizer(name: str, bits: int = 1) -> WeightBinarizer:
    """A new weight binarizer module by name (``bits`` used by ``dorefa`` only)."""
    if name not in WEIGHT_BINARIZERS:
        raise ValueError(f"unknown weight binarizer {name!r}; allowed: {sorted(WEIGHT_BINARIZERS)}")
    cls = WEIGHT_BINARIZERS[name]
    return cls(bits) if name in _BITS_AWARE else cls()
