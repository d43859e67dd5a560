"""Binary ResNet-18/34/50 and their full-precision twins (ForestsNet §3.1).

Module names follow torchvision (``conv1, bn1, layer1..layer4``; blocks with
``conv1, conv2[, conv3], downsample``), so torchvision's stem, block-conv and
downsample weights have a slot of the same name and shape. The block convs are
``BinaryConv2d`` (BatchNorm -> binarize -> binary conv, Fig. 3), so each block
conv's BatchNorm sits in front of it (``conv1.bn``: over the conv's *input*)
instead of torchvision's ``bn1`` after it.

Reading chosen so the binary net trains (stated here: ForestsNet §3.1 does not say
where BatchNorm and the shortcuts sit):

* Basic block (ResNet-18/34), Bi-Real Net style (Liu et al. 2018): a real-valued
  shortcut around *each* binary conv,
      h = conv1(x) + shortcut(x),   y = conv2(h) + h,
  shortcut = identity, or the full-precision ``downsample`` (1x1 conv stride s + BN,
  torchvision layout; ForestsNet: "during downsampling ... standard full-precision
  convolutional layers"). Sign throws the magnitude away; the real shortcuts carry it.
* Bottleneck (ResNet-50): y = conv3(conv2(conv1(x)) [+ h when conv2 keeps the shape])
  + shortcut(x). The 1x1 convs change the channel count, so only conv2 (3x3, stride 1)
  gets its own real shortcut; the block shortcut is torchvision's.
* Stem: full precision, conv1 -> bn1 -> ReLU (-> max-pool for ``stem="imagenet"``);
  for ``bireal``/``reactnet`` conv1 -> bn1 (-> max-pool), no ReLU, as Bi-Real Net's
  and ReActNet's code and Larq zoo's BiRealNet: their first block binarizes the stem
  output with no BatchNorm in between, and sign(ReLU(x)) would be +1 everywhere.

That is ``block="paper"`` (the default). The other layouts (``layers.BLOCKS``):

* ``block="bireal"`` (Bi-Real Net, Liu et al. 2018): the BatchNorm moves after the
  binary conv, torchvision's ``bn1``/``bn2`` names,
      h = bn1(conv1(A(x))) + shortcut(x),   y = bn2(conv2(A(h))) + h,
  shortcut = identity, or ``downsample`` = 2x2 avg-pool (stride 2) -> 1x1 FP conv ->
  BN (``layers.avgpool_downsample``).
* ``block="reactnet"`` (ReActNet, Liu et al. 2020): bireal with RSign in front of
  each conv (A(x - alpha_c), learnable per-channel threshold) and RPReLU after
  each addition (``act1``, ``act2``):
      h = act1(bn1(conv1(RSign(x))) + shortcut(x)),  y = act2(bn2(conv2(RSign(h))) + h).
* Bottleneck with bireal/reactnet (neither paper defines one): each conv is
  A -> conv -> BN [-> RPReLU]; conv2 (3x3) gets its own real shortcut (identity, or
  a parameter-free 2x2 avg-pool when strided), the block gets ``downsample`` as above:
      h1 = act1(bn1(conv1(A(x)))),  h2 = act2(bn2(conv2(A(h1))) + pool(h1)),
      y = act3(bn3(conv3(A(h2))) + shortcut(x)).

The full-precision twin is the same network with activation binarizer ``none``
(ReLU; PReLU after the learnable threshold for ``reactnet``) and weight binarizer
``none`` (identity), with zero padding.

Resolution: ``stem="small"`` (3x3 stride 1, no pool) and ``stage1_stride`` (1, as
torchvision, or 2) set the map size. Total stride = stem (4 imagenet, 1 small) x
stage1_stride x 2^(out_stage - 1); e.g. 32x64 input, small stem, stage1_stride 2,
out_stage 3 gives a 4x8 map (the issue-11 prototype: stride-1 stem, three
stride-2 stages), and 8x8 at 64x64.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from .layers import (
    BinaryConv2d,
    FoldedBatchNorm2d,
    RPReLU,
    avgpool_downsample,
    block_activation,
    check_block,
)

__all__ = [
    "BinaryResNet",
    "BasicBlock",
    "Bottleneck",
    "BiRealBasicBlock",
    "BiRealBottleneck",
    "LAYERS",
    "STEMS",
]

# blocks per stage (He et al. 2016, Table 1)
LAYERS: dict[int, tuple[int, int, int, int]] = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3), 50: (3, 4, 6, 3)}
STEMS = ("imagenet", "small")


def _conv_out(n: int, k: int, s: int, p: int) -> int:
    return (n + 2 * p - k) // s + 1


class _Binarizers:
    """Block layout, names and bits of the two binarizers, to build one conv after another."""

    def __init__(self, act: str, weight: str, act_bits: int, weight_bits: int, block: str = "paper") -> None:
        self.act, self.weight, self.act_bits, self.weight_bits = act, weight, act_bits, weight_bits
        self.block = check_block(block)

    def conv(self, cin: int, cout: int, k: int, stride: int = 1) -> BinaryConv2d:
        """``paper``: BN -> A -> conv; ``bireal``: A -> conv; ``reactnet``: RSign -> conv."""
        return BinaryConv2d(
            cin,
            cout,
            k,
            stride,
            k // 2,
            block_activation(self.block, self.act, cin, self.act_bits),
            self.weight,
            weight_bits=self.weight_bits,
            pre_norm=self.block == "paper",
        )

    def post(self, channels: int) -> nn.Module:
        """What follows an addition: RPReLU for ``reactnet``, else nothing."""
        return RPReLU(channels) if self.block == "reactnet" else nn.Identity()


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


class BiRealBasicBlock(nn.Module):
    """h = act1(bn1(conv1(A(x))) + shortcut(x)); y = act2(bn2(conv2(A(h))) + h).

    ``bireal``: act = identity, A = the activation binarizer; ``reactnet``: act =
    RPReLU, A = RSign (see module doc).
    """

    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int, b: _Binarizers) -> None:
        super().__init__()
        self.conv1 = b.conv(cin, planes, 3, stride)
        self.bn1 = FoldedBatchNorm2d(planes)
        self.act1 = b.post(planes)
        self.conv2 = b.conv(planes, planes, 3, 1)
        self.bn2 = FoldedBatchNorm2d(planes)
        self.act2 = b.post(planes)
        self.downsample = avgpool_downsample(cin, planes, stride)

    def forward(self, x: Tensor) -> Tensor:
        sc = x if self.downsample is None else self.downsample(x)  # [B, planes, H', W']
        h = self.act1(self.bn1(self.conv1(x)) + sc)  # [B, planes, H', W']
        return self.act2(self.bn2(self.conv2(h)) + h)  # [B, planes, H', W']


class BiRealBottleneck(nn.Module):
    """h1 = act1(bn1(conv1(A(x)))); h2 = act2(bn2(conv2(A(h1))) + pool(h1));
    y = act3(bn3(conv3(A(h2))) + shortcut(x))  (see module doc)."""

    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int, b: _Binarizers) -> None:
        super().__init__()
        self.conv1 = b.conv(cin, planes, 1)
        self.bn1 = FoldedBatchNorm2d(planes)
        self.act1 = b.post(planes)
        self.conv2 = b.conv(planes, planes, 3, stride)
        self.bn2 = FoldedBatchNorm2d(planes)
        self.act2 = b.post(planes)
        self.conv3 = b.conv(planes, planes * 4, 1)
        self.bn3 = FoldedBatchNorm2d(planes * 4)
        self.act3 = b.post(planes * 4)
        # conv2's own shortcut: same channels, so a parameter-free avg-pool when strided
        self.conv2_shortcut: nn.Module = (
            nn.AvgPool2d(stride, stride, ceil_mode=True, count_include_pad=False) if stride > 1 else nn.Identity()
        )
        self.downsample = avgpool_downsample(cin, planes * 4, stride)

    def forward(self, x: Tensor) -> Tensor:
        sc = x if self.downsample is None else self.downsample(x)  # [B, 4 planes, H', W']
        h1 = self.act1(self.bn1(self.conv1(x)))  # [B, planes, H, W]
        h2 = self.act2(self.bn2(self.conv2(h1)) + self.conv2_shortcut(h1))  # [B, planes, H', W']
        return self.act3(self.bn3(self.conv3(h2)) + sc)  # [B, 4 planes, H', W']


def _init_branch_norms(net: nn.Module, gamma: float) -> None:
    """Start every binary branch's closing BatchNorm at scale ``gamma`` (bireal / reactnet).

    y = gamma * BN(conv(A(x))) + x: at init a binary branch adds noise of the size of
    its BN output to the real-valued stream, and eight such branches drown the stem's
    signal (on Nordland a random binary ForestsNet-18 gets Recall@1 0.03, and 0.025
    after one epoch, against 0.10 with gamma 0.1). A small gamma starts
    the network as that skeleton and lets each branch grow in as it learns, as
    zero-initialised residual BatchNorms do for ResNets (Goyal et al. 2017, "Accurate,
    large minibatch SGD", §5.1).
    """
    for m in net.modules():
        if isinstance(m, (BiRealBasicBlock, BiRealBottleneck)):
            for name in ("bn1", "bn2", "bn3"):
                bn = getattr(m, name, None)
                if isinstance(bn, nn.BatchNorm2d):
                    nn.init.constant_(bn.weight, gamma)


class BinaryResNet(nn.Module):
    """ResNet-18/34/50 backbone returning the feature map [B, C, h, w].

    depth: 18 | 34 | 50; width: channels of the first stage (64 in the paper; stages
    are width, 2w, 4w, 8w, times 4 for ResNet-50); stem: "imagenet" (7x7/2 conv +
    3x3/2 max-pool) or "small" (3x3/1 conv, no pool, for 32-96 px images);
    out_stage: 3 (stop after layer3, as MixVPR crops) or 4. Binarizers by name
    (see ``binarizers``); "none"/"none" is the full-precision twin. block: "paper" |
    "bireal" | "reactnet" (module doc). stage1_stride: stride of layer1's first
    block, 1 (torchvision) or 2 (one more halving, e.g. the issue-11 prototype).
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
        block: str = "paper",
        stage1_stride: int = 1,
        branch_gamma: float = 1.0,
    ) -> None:
        super().__init__()
        check_block(block)
        if isinstance(branch_gamma, bool) or not isinstance(branch_gamma, (int, float)) or not 0 <= branch_gamma <= 1:
            raise ValueError(f"branch_gamma must be a number in [0, 1], got {branch_gamma!r}")
        if depth not in LAYERS:
            raise ValueError(f"depth must be one of {sorted(LAYERS)}, got {depth!r}")
        if stem not in STEMS:
            raise ValueError(f"stem must be one of {list(STEMS)}, got {stem!r}")
        if out_stage not in (3, 4):
            raise ValueError(f"out_stage must be 3 or 4, got {out_stage!r}")
        if isinstance(width, bool) or not isinstance(width, int) or width < 1:
            raise ValueError(f"width must be a positive int, got {width!r}")
        if stage1_stride not in (1, 2) or isinstance(stage1_stride, bool):
            raise ValueError(f"stage1_stride must be 1 or 2, got {stage1_stride!r}")
        self.depth, self.width, self.stem, self.out_stage = depth, width, stem, out_stage
        self.block, self.stage1_stride = block, stage1_stride
        if block == "paper":
            unit: type[nn.Module] = Bottleneck if depth == 50 else BasicBlock
        else:
            unit = BiRealBottleneck if depth == 50 else BiRealBasicBlock
        b = _Binarizers(activation_binarizer, weight_binarizer, activation_bits, weight_bits, block)

        if stem == "imagenet":
            self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
            self.maxpool: nn.Module = nn.MaxPool2d(3, 2, 1)
        else:
            self.conv1 = nn.Conv2d(3, width, 3, 1, 1, bias=False)
            self.maxpool = nn.Identity()
        self.bn1 = FoldedBatchNorm2d(width)

        cin = width
        for i, n in enumerate(LAYERS[depth][:out_stage]):
            planes, stride = width * 2**i, stage1_stride if i == 0 else 2
            blocks = []
            for j in range(n):
                blocks.append(unit(cin, planes, stride if j == 0 else 1, b))
                cin = planes * unit.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
        self.out_channels = cin
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        if block != "paper":
            _init_branch_norms(self, float(branch_gamma))

    def feature_shape(self, image_size: tuple[int, int]) -> tuple[int, int, int]:
        """(C, h, w) of the output for an input of (H, W), computed from the strides."""
        h, w = image_size
        if self.stem == "imagenet":
            h, w = _conv_out(h, 7, 2, 3), _conv_out(w, 7, 2, 3)
            h, w = _conv_out(h, 3, 2, 1), _conv_out(w, 3, 2, 1)
        strides = [self.stage1_stride] + [2] * (self.out_stage - 1)
        for s in strides:  # each stage's first 3x3 conv, pad 1
            h, w = _conv_out(h, 3, s, 1), _conv_out(w, 3, s, 1)
        return self.out_channels, h, w

    def forward(self, x: Tensor) -> Tensor:
        x = self.bn1(self.conv1(x))  # [B, width, H/2, W/2] (imagenet), [B, width, H, W] (small)
        if self.block == "paper":
            x = F.relu(x)
        x = self.maxpool(x)  # [B, width, H/4, W/4] (imagenet)
        for i in range(self.out_stage):
            x = getattr(self, f"layer{i + 1}")(x)
        return x  # [B, C, h, w]
