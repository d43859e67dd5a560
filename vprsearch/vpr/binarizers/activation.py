"""Activation binarizers (quantizers) with straight-through gradients, in Larq's style.

Every binarizer is an ``nn.Module`` wrapping a ``torch.autograd.Function`` whose
docstring gives the forward and the backward formula and the source. Each module has a
``precision`` attribute (bits per value at deployment), a ``name`` and ``pad_value``:
the value a binary conv pads its binarized input with (+1, a legal level of every
binarizer here, so the conv stays XNOR/popcount-deployable; 0 for the full-precision
``none``). Sign maps 0 to +1 (:func:`vprsearch.vpr.binarizers.ste.sign_pm1`).

Lookup by name: ``get_activation_binarizer(name, bits=1)``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from .ste import _BITS_AWARE, SteSignFn, _band, _check_bits, sign_pm1

__all__ = [
    "ActivationBinarizer",
    "PReluActivation",
    "RSign",
    "ACTIVATION_BINARIZERS",
    "get_activation_binarizer",
]


# --------------------------------------------------------------------------- #
# autograd Functions
# --------------------------------------------------------------------------- #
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


ACTIVATION_BINARIZERS: dict[str, type[ActivationBinarizer]] = {
    "ste_sign": SteSign,
    "approx_sign": ApproxSign,
    "dorefa": DorefaActivation,
    "leaky_tanh": LeakyTanh,
    "leaky_sign": LeakySign,
    "leaky_sign_eq3": LeakySignEq3,
    "none": ReluActivation,
}


def get_activation_binarizer(name: str, bits: int = 1) -> ActivationBinarizer:
    """A new activation binarizer module by name (``bits`` used by ``dorefa`` only)."""
    if name not in ACTIVATION_BINARIZERS:
        raise ValueError(f"unknown activation binarizer {name!r}; allowed: {sorted(ACTIVATION_BINARIZERS)}")
    cls = ACTIVATION_BINARIZERS[name]
    return cls(bits) if name in _BITS_AWARE else cls()
