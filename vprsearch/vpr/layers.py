"""Binary convolution, the block layouts' building pieces, a foldable BatchNorm.

``BinaryConv2d`` is the unit of the binary ResNet (ForestsNet §3.1, Fig. 3):
BatchNorm -> activation binarizer -> convolution with binarized weights
(``pre_norm=False`` drops the leading BatchNorm, for the Bi-Real / ReActNet layouts
whose BatchNorm follows the conv). The binarized input is padded explicitly with
the binarizer's ``pad_value`` (+1 for every binary binarizer) and the conv runs
with padding 0, so each output is an XNOR/popcount of +-1 vectors times the weight
scale (deployable as such).

Block layouts (``BLOCKS``, the ``block`` config key of ForestsNet and CapsNet):

* ``paper``: BN -> A -> binary conv (``BinaryConv2d``; ForestsNet §3.1 read literally).
* ``bireal`` (Bi-Real Net, Liu et al. 2018, Fig. 1/3): y = BN(conv(A(x))) + shortcut(x)
  around every binary conv; the shortcut is x, or ``avgpool_downsample`` (2x2 average
  pool stride 2 -> 1x1 full-precision conv -> BN) where the shape changes.
* ``reactnet`` (ReActNet, Liu et al. 2020, Fig. 3): y = RPReLU(BN(conv(RSign(x))) +
  shortcut(x)), RSign = A(x - alpha_c) (``binarizers.RSign``), ``RPReLU`` below.

``BinaryResidualUnit`` is one such unit (used by CapsNet; the ResNet blocks write
the same formula with torchvision's ``conv1, bn1, conv2, bn2`` names).

``FoldedBatchNorm2d`` trains as ``nn.BatchNorm2d``; in eval mode it computes
y = x * a + b with a = gamma / sqrt(var + eps), b = beta - mean * a (the two
numbers per channel that the size accounting counts and the packed file stores),
so a model re-imported from those two numbers gives bit-identical outputs.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .binarizers.activation import ActivationBinarizer, PReluActivation, RSign, get_activation_binarizer
from .binarizers.weight import WeightBinarizer, get_weight_binarizer

__all__ = [
    "BLOCKS",
    "check_block",
    "block_activation",
    "FoldedBatchNorm2d",
    "BinaryConv2d",
    "RPReLU",
    "avgpool_downsample",
    "BinaryResidualUnit",
]

BLOCKS = ("paper", "bireal", "reactnet")


def check_block(block: str) -> str:
    """``block`` if it is a known layout, else a one-line ValueError naming the key."""
    if block not in BLOCKS:
        raise ValueError(f"block must be one of {list(BLOCKS)}, got {block!r}")
    return block


def block_activation(block: str, name: str, channels: int, bits: int = 1) -> ActivationBinarizer:
    """The activation binarizer in front of a binary conv over ``channels`` inputs.

    ``paper``/``bireal``: the binarizer ``name`` itself ("none": ReLU). ``reactnet``:
    RSign(x) = A(x - alpha_c), with A = the binarizer ``name``, or for "none" (the
    full-precision twin) a per-channel PReLU, as in ReActNet's real-valued network
    (Liu et al. 2020; docs/architecture.md, "The full-precision twin").
    """
    act = get_activation_binarizer(name, bits=bits)
    if check_block(block) != "reactnet":
        return act
    return RSign(channels, PReluActivation(channels) if name == "none" else act)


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
    (``pre_norm=False``: y = conv(pad(A(x), ...), B(W), ...), no BatchNorm)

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
        pre_norm: bool = True,
    ) -> None:
        super().__init__()
        for key, v in (("in_ch", in_ch), ("out_ch", out_ch), ("kernel_size", kernel_size), ("stride", stride)):
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"BinaryConv2d: {key} must be a positive int, got {v!r}")
        if not isinstance(padding, int) or padding < 0:
            raise ValueError(f"BinaryConv2d: padding must be an int >= 0, got {padding!r}")
        self.in_ch, self.out_ch = in_ch, out_ch
        self.kernel_size, self.stride, self.padding = kernel_size, stride, padding
        # BatchNorm over the conv's input (``paper``), or None (``bireal``/``reactnet``)
        self.bn: FoldedBatchNorm2d | None = FoldedBatchNorm2d(in_ch) if pre_norm else None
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
        if self.bn is not None:
            x = self.bn(x)
        xb = self.act(x)  # [B, in, H, W], values in the binarizer's levels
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


class RPReLU(nn.Module):
    """RPReLU (ReActNet, Liu et al. 2020, Eq. 3), per channel c:

    y = x - gamma_c + zeta_c            if x > gamma_c
    y = beta_c (x - gamma_c) + zeta_c   if x <= gamma_c
    i.e. y = PReLU_beta(x - gamma) + zeta. Init gamma = zeta = 0, beta = 0.25 (ReActNet's
    code: LearnableBias zeros, nn.PReLU's default). Three 32-bit numbers per channel.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.shift_in = nn.Parameter(torch.zeros(channels))  # gamma [C]
        self.weight = nn.Parameter(torch.full((channels,), 0.25))  # beta [C] (PReLU slope)
        self.shift_out = nn.Parameter(torch.zeros(channels))  # zeta [C]

    def forward(self, x: Tensor) -> Tensor:
        y = F.prelu(x - self.shift_in[None, :, None, None], self.weight)  # [B, C, H, W]
        return y + self.shift_out[None, :, None, None]


def avgpool_downsample(cin: int, cout: int, stride: int) -> nn.Sequential | None:
    """Bi-Real Net's real-valued shortcut where the shape changes, else None.

    downsample.0: AvgPool2d(stride, stride) (Identity for stride 1; ceil mode, so the
    map matches a 3x3 stride-s pad-1 conv on odd sizes too), downsample.1: 1x1
    full-precision conv cin -> cout, downsample.2: BatchNorm (Bi-Real Net, Liu et al. 2018,
    as in its reference code and Larq zoo's BiRealNet).
    """
    if stride == 1 and cin == cout:
        return None
    pool: nn.Module = (
        nn.AvgPool2d(stride, stride, ceil_mode=True, count_include_pad=False) if stride > 1 else nn.Identity()
    )
    return nn.Sequential(pool, nn.Conv2d(cin, cout, 1, bias=False), FoldedBatchNorm2d(cout))


class BinaryResidualUnit(nn.Module):
    """One Bi-Real / ReActNet unit (see the module docstring):

    ``bireal``:   y = BN(conv(A(x))) + shortcut(x)
    ``reactnet``: y = RPReLU(BN(conv(RSign(x))) + shortcut(x))
    shortcut(x) = x, or ``avgpool_downsample`` when stride or channels change.
    Modules: ``conv`` (BinaryConv2d, no pre-BN), ``bn``, ``downsample``, ``act``.
    """

    def __init__(
        self,
        cin: int,
        cout: int,
        kernel_size: int,
        stride: int,
        block: str,
        activation_binarizer: str,
        weight_binarizer: str,
        activation_bits: int = 1,
        weight_bits: int = 1,
    ) -> None:
        super().__init__()
        if check_block(block) == "paper":
            raise ValueError("BinaryResidualUnit is for block 'bireal' or 'reactnet'; 'paper' uses BinaryConv2d")
        self.conv = BinaryConv2d(
            cin,
            cout,
            kernel_size,
            stride,
            kernel_size // 2,
            block_activation(block, activation_binarizer, cin, activation_bits),
            weight_binarizer,
            weight_bits=weight_bits,
            pre_norm=False,
        )
        self.bn = FoldedBatchNorm2d(cout)
        self.downsample = avgpool_downsample(cin, cout, stride)
        self.act: nn.Module = RPReLU(cout) if block == "reactnet" else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        sc = x if self.downsample is None else self.downsample(x)  # [B, cout, H', W']
        return self.act(self.bn(self.conv(x)) + sc)  # [B, cout, H', W']
