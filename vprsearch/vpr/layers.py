"""Binary convolution and a BatchNorm that folds to two numbers per channel.

``BinaryConv2d`` is the unit of the binary ResNet (ForestsNet §3.1, Fig. 3):
BatchNorm -> activation binarizer -> convolution with binarized weights. The
binarized input is padded explicitly with the binarizer's ``pad_value`` (+1 for
every binary binarizer) and the conv runs with padding 0, so each output is an
XNOR/popcount of +-1 vectors times the weight scale (deployable as such).

``FoldedBatchNorm2d`` trains as ``nn.BatchNorm2d``; in eval mode it computes
y = x * a + b with a = gamma / sqrt(var + eps), b = beta - mean * a (the two
numbers per channel that the size accounting counts and the packed file stores),
so a model re-imported from those two numbers gives bit-identical outputs.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .binarizers import (
    ActivationBinarizer,
    WeightBinarizer,
    get_activation_binarizer,
    get_weight_binarizer,
)

__all__ = ["FoldedBatchNorm2d", "BinaryConv2d"]


class FoldedBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d whose eval forward is the folded affine map x * a + b.

    a = gamma / sqrt(running_var + eps),  b = beta - running_mean * a  (per channel).
    After ``load_folded(a, b)`` (re-import) eval uses the stored a, b.
    """

    def __init__(self, num_features: int, eps: float = 1e-5, momentum: float = 0.1) -> None:
        super().__init__(num_features, eps=eps, momentum=momentum)
        self._loaded: tuple[Tensor, Tensor] | None = None

    def folded(self) -> tuple[Tensor, Tensor]:
        """(a, b), each [C], float32."""
        if self._loaded is not None:
            return self._loaded
        a = self.weight * torch.rsqrt(self.running_var + self.eps)  # [C]
        b = self.bias - self.running_mean * a  # [C]
        return a, b

    def load_folded(self, a: Tensor, b: Tensor) -> None:
        """Freeze the eval map to the given (a, b) (used by ``size.load_packed``)."""
        self._loaded = (a.detach().to(torch.float32).clone(), b.detach().to(torch.float32).clone())

    def forward(self, x: Tensor) -> Tensor:
        if self.training:
            return super().forward(x)
        a, b = self.folded()
        # one fused pass; the re-imported model runs the same op on the same (a, b)
        return torch.addcmul(b[None, :, None, None], x, a[None, :, None, None])  # [B, C, H, W]


class BinaryConv2d(nn.Module):
    """BatchNorm -> activation binarizer -> conv2d with binarized weights.

    y = conv(pad(A(BN(x)), p, value=pad_value), B(W), stride, padding=0)

    A: activation binarizer (name or module), B: weight binarizer (name or module);
    its scales (per layer or per output channel) are part of B(W). No bias.
    Attributes for the size accounting: ``weight_precision``, ``activation_precision``,
    ``num_scales``. ``self.weight`` keeps torchvision's name and shape [out, in, k, k].
    """

    def __init__(
        self,
        in_ch: int,
        out_ch: int,
        kernel_size: int = 3,
        stride: int = 1,
        padding: int = 1,
        activation_binarizer: str | ActivationBinarizer = "leaky_sign",
        weight_binarizer: str | WeightBinarizer = "dorefa",
        activation_bits: int = 1,
        weight_bits: int = 1,
    ) -> None:
        super().__init__()
        for key, v in (("in_ch", in_ch), ("out_ch", out_ch), ("kernel_size", kernel_size), ("stride", stride)):
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"BinaryConv2d: {key} must be a positive int, got {v!r}")
        if not isinstance(padding, int) or padding < 0:
            raise ValueError(f"BinaryConv2d: padding must be an int >= 0, got {padding!r}")
        self.in_ch, self.out_ch = in_ch, out_ch
        self.kernel_size, self.stride, self.padding = kernel_size, stride, padding
        self.bn = FoldedBatchNorm2d(in_ch)
        self.act = (
            get_activation_binarizer(activation_binarizer, bits=activation_bits)
            if isinstance(activation_binarizer, str)
            else activation_binarizer
        )
        self.wbin = (
            get_weight_binarizer(weight_binarizer, bits=weight_bits)
            if isinstance(weight_binarizer, str)
            else weight_binarizer
        )
        self.weight = nn.Parameter(torch.empty(out_ch, in_ch, kernel_size, kernel_size))
        nn.init.kaiming_normal_(self.weight, mode="fan_out", nonlinearity="relu")
        self._deployed_weight: Tensor | None = None
        self._deployed_codes: tuple[Tensor, Tensor | None] | None = None

    @property
    def weight_precision(self) -> int:
        return int(self.wbin.precision)

    @property
    def activation_precision(self) -> int:
        return int(self.act.precision)

    @property
    def num_scales(self) -> int:
        return self.wbin.num_scales(self.weight.shape)

    @property
    def is_binary(self) -> bool:
        """True when the weights are quantized (< 32 bits)."""
        return self.weight_precision < 32

    def binarized_weight(self) -> Tensor:
        """B(W), [out, in, k, k] (the stored decoded weight after re-import)."""
        if self._deployed_weight is not None:
            return self._deployed_weight
        return self.wbin(self.weight)

    def packed_codes(self) -> tuple[Tensor, Tensor | None]:
        """(uint8 codes [out, in, k, k], 32-bit scales or None) of B(W), for the packed file."""
        if self._deployed_codes is not None:
            return self._deployed_codes
        return self.wbin.encode(self.weight)

    def load_codes(self, codes: Tensor, scales: Tensor | None) -> None:
        """Freeze B(W) to ``wbin.decode(codes, scales)`` (re-import; inference only)."""
        self._deployed_codes = (codes, scales)
        self.load_deployed_weight(self.wbin.decode(codes, scales))

    def load_deployed_weight(self, w_b: Tensor) -> None:
        """Freeze B(W) to ``w_b`` (decoded from a packed file; inference only)."""
        if tuple(w_b.shape) != tuple(self.weight.shape):
            raise ValueError(f"deployed weight shape {tuple(w_b.shape)} != {tuple(self.weight.shape)}")
        self._deployed_weight = w_b.detach().to(torch.float32).clone()
        with torch.no_grad():
            self.weight.copy_(w_b)

    def forward(self, x: Tensor) -> Tensor:
        xb = self.act(self.bn(x))  # [B, in, H, W], values in the binarizer's levels
        w = self.binarized_weight()  # [out, in, k, k]
        p = self.padding
        if p and self.act.pad_value != 0.0:
            # explicit +1 padding keeps every conv input binary (XNOR-deployable)
            xb = F.pad(xb, (p, p, p, p), value=self.act.pad_value)
            return F.conv2d(xb, w, stride=self.stride)
        return F.conv2d(xb, w, stride=self.stride, padding=p)  # [B, out, H', W']

    def extra_repr(self) -> str:
        return (
            f"{self.in_ch}, {self.out_ch}, kernel_size={self.kernel_size}, stride={self.stride}, "
            f"padding={self.padding}, pad_value={self.act.pad_value}"
        )
