"""Binary ResNet-18/34/50 and their full-precision twins (ForestsNet §3.1).

Module names follow torchvision (``conv1, bn1, layer1..layer4``; blocks with
``conv1, conv2[, conv3], downsample``), so torchvision's stem, block-conv and
downsample weights have a slot of the same name and shape. The block convs are
``BinaryConv2d`` (BatchNorm -> binarize -> binary conv, Fig. 3), so each block
conv's BatchNorm sits in front of it (``conv1.bn``: over the conv's *input*)
instead of torchvision's ``bn1`` after it.

Reading chosen so the binary net trains (stated here as DESIGN.md asks):

* Basic block (ResNet-18/34), Bi-Real Net style (Liu et al. 2018): a real-valued
  shortcut around *each* binary conv,
      h = conv1(x) + shortcut(x),   y = conv2(h) + h,
  shortcut = identity, or the full-precision ``downsample`` (1x1 conv stride s + BN,
  torchvision layout; ForestsNet: "during downsampling ... standard full-precision
  convolutional layers"). Sign throws the magnitude away; the real shortcuts carry it.
* Bottleneck (ResNet-50): y = conv3(conv2(conv1(x)) [+ h when conv2 keeps the shape])
  + shortcut(x). The 1x1 convs change the channel count, so only conv2 (3x3, stride 1)
  gets its own real shortcut; the block shortcut is torchvision's.
* Stem: full precision, conv1 -> bn1 -> ReLU (-> max-pool for ``stem="imagenet"``).

The full-precision twin is the same network with activation binarizer ``none``
(ReLU) and weight binarizer ``none`` (identity), with zero padding.
"""
from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from .layers import BinaryConv2d, FoldedBatchNorm2d

__all__ = ["BinaryResNet", "BasicBlock", "Bottleneck", "LAYERS", "STEMS"]

# blocks per stage (He et al. 2016, Table 1)
LAYERS: dict[int, tuple[int, int, int, int]] = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3), 50: (3, 4, 6, 3)}
STEMS = ("imagenet", "small")


def _conv_out(n: int, k: int, s: int, p: int) -> int:
    return (n + 2 * p - k) // s + 1


class _Binarizers:
    """Names and bits of the two binarizers, to build one BinaryConv2d after another."""

    def __init__(self, act: str, weight: str, act_bits: int, weight_bits: int) -> None:
        self.act, self.weight, self.act_bits, self.weight_bits = act, weight, act_bits, weight_bits

    def conv(self, cin: int, cout: int, k: int, stride: int = 1) -> BinaryConv2d:
        return BinaryConv2d(
            cin, cout, k, stride, k // 2, self.act, self.weight,
            activation_bits=self.act_bits, weight_bits=self.weight_bits,
        )


def _downsample(cin: int, cout: int, stride: int) -> nn.Sequential | None:
    """Full-precision 1x1 conv + BN shortcut (torchvision ``downsample.0/.1``), or None."""
    if stride == 1 and cin == cout:
        return None
    return nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), FoldedBatchNorm2d(cout))


class BasicBlock(nn.Module):
    """h = conv1(x) + shortcut(x); y = conv2(h) + h  (Bi-Real style, see module doc)."""

    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int, b: _Binarizers) -> None:
        super().__init__()
        self.conv1 = b.conv(cin, planes, 3, stride)
        self.conv2 = b.conv(planes, planes, 3, 1)
        self.downsample = _downsample(cin, planes, stride)

    def forward(self, x: Tensor) -> Tensor:
        sc = x if self.downsample is None else self.downsample(x)  # [B, planes, H', W']
        h = self.conv1(x) + sc
        return self.conv2(h) + h


class Bottleneck(nn.Module):
    """y = conv3(conv2(conv1(x)) [+ conv1(x)]) + shortcut(x) (see module doc)."""

    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int, b: _Binarizers) -> None:
        super().__init__()
        self.conv1 = b.conv(cin, planes, 1)
        self.conv2 = b.conv(planes, planes, 3, stride)  # stride on the 3x3 (ResNet v1.5)
        self.conv3 = b.conv(planes, planes * 4, 1)
        self.downsample = _downsample(cin, planes * 4, stride)
        self.conv2_residual = stride == 1

    def forward(self, x: Tensor) -> Tensor:
        sc = x if self.downsample is None else self.downsample(x)  # [B, 4 planes, H', W']
        h = self.conv1(x)  # [B, planes, H, W]
        h2 = self.conv2(h)
        if self.conv2_residual:
            h2 = h2 + h
        return self.conv3(h2) + sc


class BinaryResNet(nn.Module):
    """ResNet-18/34/50 backbone returning the feature map [B, C, h, w].

    depth: 18 | 34 | 50; width: channels of the first stage (64 in the paper; stages
    are width, 2w, 4w, 8w, times 4 for ResNet-50); stem: "imagenet" (7x7/2 conv +
    3x3/2 max-pool) or "small" (3x3/1 conv, no pool, for 32-96 px images);
    out_stage: 3 (stop after layer3, as MixVPR crops) or 4. Binarizers by name
    (see ``binarizers``); "none"/"none" is the full-precision twin.
    """

    def __init__(
        self,
        depth: int = 18,
        width: int = 64,
        stem: str = "imagenet",
        out_stage: int = 4,
        activation_binarizer: str = "leaky_sign",
        weight_binarizer: str = "dorefa",
        activation_bits: int = 1,
        weight_bits: int = 1,
    ) -> None:
        super().__init__()
        if depth not in LAYERS:
            raise ValueError(f"depth must be one of {sorted(LAYERS)}, got {depth!r}")
        if stem not in STEMS:
            raise ValueError(f"stem must be one of {list(STEMS)}, got {stem!r}")
        if out_stage not in (3, 4):
            raise ValueError(f"out_stage must be 3 or 4, got {out_stage!r}")
        if isinstance(width, bool) or not isinstance(width, int) or width < 1:
            raise ValueError(f"width must be a positive int, got {width!r}")
        self.depth, self.width, self.stem, self.out_stage = depth, width, stem, out_stage
        block = Bottleneck if depth == 50 else BasicBlock
        b = _Binarizers(activation_binarizer, weight_binarizer, activation_bits, weight_bits)

        if stem == "imagenet":
            self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
            self.maxpool: nn.Module = nn.MaxPool2d(3, 2, 1)
        else:
            self.conv1 = nn.Conv2d(3, width, 3, 1, 1, bias=False)
            self.maxpool = nn.Identity()
        self.bn1 = FoldedBatchNorm2d(width)

        cin = width
        for i, n in enumerate(LAYERS[depth][:out_stage]):
            planes, stride = width * 2**i, 1 if i == 0 else 2
            blocks = []
            for j in range(n):
                blocks.append(block(cin, planes, stride if j == 0 else 1, b))
                cin = planes * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
        self.out_channels = cin
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def feature_shape(self, image_size: tuple[int, int]) -> tuple[int, int, int]:
        """(C, h, w) of the output for an input of (H, W), computed from the strides."""
        h, w = image_size
        if self.stem == "imagenet":
            h, w = _conv_out(h, 7, 2, 3), _conv_out(w, 7, 2, 3)
            h, w = _conv_out(h, 3, 2, 1), _conv_out(w, 3, 2, 1)
        for _ in range(self.out_stage - 1):  # each later stage: 3x3 conv, stride 2, pad 1
            h, w = _conv_out(h, 3, 2, 1), _conv_out(w, 3, 2, 1)
        return self.out_channels, h, w

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(F.relu(self.bn1(self.conv1(x))))  # [B, width, H/4, W/4] (imagenet)
        for i in range(self.out_stage):
            x = getattr(self, f"layer{i + 1}")(x)
        return x  # [B, C, h, w]
