"""CapsNet descriptor (ROADL-VPRSI §3.1, Eqs. 1-5; Sabour, Frosst & Hinton 2017).

Architecture (``forward(x [B,3,H,W]) -> [B, descriptor_dim]``, unit L2 norm):

1. ``depth`` conv layers of ``width`` channels, 3x3; the first ``downsample`` of
   them have stride 2. Layer 0 is full precision (conv -> BN -> ReLU, like a
   ResNet stem). Layers 1..depth-1 are ``BinaryConv2d`` (BN -> activation
   binarizer -> binarized-weight conv, +1 padding); with both binarizers "none"
   that is BN -> ReLU -> float conv, so the full-precision twin is the same
   network with the same parameter count. That is ``block="paper"`` (default);
   ``block="bireal"`` / ``"reactnet"`` make every binary conv (layers 1.. and the
   primary conv) a ``layers.BinaryResidualUnit``: y = BN(conv(A(x))) + shortcut(x)
   (reactnet: RSign for A and RPReLU after the addition), shortcut = x, or 2x2
   avg-pool -> 1x1 FP conv -> BN where stride or channels change (the primary conv,
   width -> primary_types x primary_dim, always has the 1x1 conv); layer 0 is then
   conv -> BN without the ReLU (as Bi-Real Net's stem).
2. Primary capsules: a ``BinaryConv2d`` to ``primary_types x primary_dim``
   channels, adaptive average pooling to a ``primary_grid x primary_grid`` map
   (bounds the number of capsules, N = primary_types * primary_grid^2, whatever
   the image size, so routing stays affordable on CPU), reshaped into N capsules
   u_i of ``primary_dim`` (8) values, squashed.
3. Predictions (Eq. 1, read as Sabour's u_hat_{j|i} = W_ij u_i; the paper's
   index on u is a misprint): one learned matrix W_ij [capsule_dim x primary_dim]
   per (primary i, output j).
4. Dynamic routing, ``routing_iters`` iterations (Sabour's Procedure 1):
   b_ij = 0;  repeat: c_ij = softmax_j(b_ij) (over OUTPUT capsules, Eq. 2),
   s_j = sum_i c_ij u_hat_{j|i} (Eq. 3), v_j = squash(s_j) (Eq. 4),
   b_ij += u_hat_{j|i} . v_j (Eq. 5; skipped after the last iteration, where it
   would not be used).
5. Descriptor = concat(v_1..v_K) (K = descriptor_dim / capsule_dim), L2-normalised.

``classifier``: ``CosineClassifier(descriptor_dim, num_places)`` trained
with cross-entropy on the training places; training only (None when
``num_places`` is None), not part of the deployed descriptor model.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .heads import CosineClassifier
from .layers import BinaryConv2d, BinaryResidualUnit, check_block

__all__ = ["squash", "dynamic_routing", "CapsNetDescriptor", "capsnet_config_keys"]


def squash(s: Tensor, dim: int = -1, eps: float = 1e-8) -> Tensor:
    """Sabour et al. 2017 Eq. 1: v = (|s|^2 / (1 + |s|^2)) * s / |s|.

    ROADL-VPRSI Eq. 4 misprints it as |s|^2 s / (1 + |s|^2 |s|) (the |s| belongs
    under s, not inside the denominator's sum). ``eps`` goes inside the norm,
    |s| = sqrt(sum s^2 + eps), so s = 0 gives v = 0 with finite gradients.
    Output length is < 1.
    """
    n2 = (s * s).sum(dim=dim, keepdim=True)  # |s|^2, [..., 1, ...]
    return (n2 / (1.0 + n2)) * s / torch.sqrt(n2 + eps)


def dynamic_routing(u_hat: Tensor, iters: int, eps: float = 1e-8) -> tuple[Tensor, Tensor]:
    """Routing by agreement (Sabour et al. 2017, Procedure 1; ROADL Eqs. 2-5).

    u_hat: predictions [B, N_in, K, D_c]. Returns (v [B, K, D_c], c [B, N_in, K]),
    c being the coupling coefficients of the last iteration (each row sums to 1
    over the K output capsules).
    """
    if iters < 1:
        raise ValueError(f"routing iters must be >= 1, got {iters}")
    b = u_hat.new_zeros(u_hat.shape[:3])  # [B, N_in, K] logits, initialised to 0
    for r in range(iters):
        c = torch.softmax(b, dim=2)  # [B, N_in, K], over output capsules (Eq. 2)
        s = (c.unsqueeze(-1) * u_hat).sum(dim=1)  # [B, K, D_c] (Eq. 3)
        v = squash(s, dim=-1, eps=eps)  # [B, K, D_c] (Eq. 4)
        if r < iters - 1:
            b = b + (u_hat * v.unsqueeze(1)).sum(dim=-1)  # agreement u_hat . v (Eq. 5)
    return v, c


def _positive_int(name: str, value: object, minimum: int = 1) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"CapsNetDescriptor: {name} must be an int >= {minimum}, got {value!r}")
    return value


def _check_gamma(branch_gamma: object) -> None:
    if isinstance(branch_gamma, bool) or not isinstance(branch_gamma, (int, float)) or not 0 <= branch_gamma <= 1:
        raise ValueError(f"branch_gamma must be a number in [0, 1], got {branch_gamma!r}")


def _check_capsules(descriptor_dim: int, capsule_dim: int) -> None:
    if descriptor_dim % capsule_dim:
        raise ValueError(
            f"CapsNetDescriptor: descriptor_dim ({descriptor_dim}) must be a multiple of "
            f"capsule_dim ({capsule_dim}): descriptor = K capsules of capsule_dim values"
        )


def _stem(width: int, stride: int, block: str) -> nn.Module:
    """Layer 0: a full precision stem, conv -> BN -> ReLU; no ReLU for bireal/reactnet
    (their first unit binarizes the stem output directly: sign(ReLU(x)) = +1)."""
    stem: list[nn.Module] = [nn.Conv2d(3, width, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(width)]
    if block == "paper":
        stem.append(nn.ReLU(inplace=True))
    return nn.Sequential(*stem)


def _binary_conv(
    block: str,
    cin: int,
    cout: int,
    s: int,
    activation_binarizer: str,
    weight_binarizer: str,
    activation_bits: int,
    weight_bits: int,
) -> nn.Module:
    """A 3x3 binary layer: a plain binary conv (``paper``) or a residual unit (bireal, reactnet)."""
    bits = {"activation_bits": activation_bits, "weight_bits": weight_bits}
    if block == "paper":
        return BinaryConv2d(cin, cout, 3, s, 1, activation_binarizer, weight_binarizer, **bits)
    return BinaryResidualUnit(cin, cout, 3, s, block, activation_binarizer, weight_binarizer, **bits)


class CapsNetDescriptor(nn.Module):
    """Convs -> primary capsules -> dynamic routing -> K capsules -> L2 descriptor.

    See the module docstring. ``forward(x, return_routing=True)`` also returns a
    dict with ``coupling`` [B, N, K] (last routing iteration), ``capsules``
    [B, K, capsule_dim] (before the L2 normalisation) and ``primary`` [B, N, primary_dim].
    """

    def __init__(
        self,
        depth: int = 3,
        width: int = 32,
        routing_iters: int = 3,
        descriptor_dim: int = 256,
        capsule_dim: int = 16,
        activation_binarizer: str = "none",
        weight_binarizer: str = "none",
        num_places: int | None = None,
        primary_dim: int = 8,
        primary_types: int = 8,
        primary_grid: int = 4,
        downsample: int = 3,
        activation_bits: int = 1,
        weight_bits: int = 1,
        squash_eps: float = 1e-8,
        block: str = "paper",
        branch_gamma: float = 1.0,
    ) -> None:
        super().__init__()
        self.block = check_block(block)
        _check_gamma(branch_gamma)
        depth = _positive_int("depth", depth)
        width = _positive_int("width", width)
        self.routing_iters = _positive_int("routing_iters", routing_iters)
        descriptor_dim = _positive_int("descriptor_dim", descriptor_dim)
        capsule_dim = _positive_int("capsule_dim", capsule_dim)
        self.primary_dim = _positive_int("primary_dim", primary_dim)
        primary_types = _positive_int("primary_types", primary_types)
        self.primary_grid = _positive_int("primary_grid", primary_grid)
        downsample = _positive_int("downsample", downsample, minimum=0)
        _check_capsules(descriptor_dim, capsule_dim)
        if num_places is not None:
            _positive_int("num_places", num_places)
        self.descriptor_dim = descriptor_dim
        self.capsule_dim = capsule_dim
        self.num_capsules = descriptor_dim // capsule_dim  # K
        self.num_primary = primary_types * self.primary_grid**2  # N
        self.squash_eps = float(squash_eps)
        self.binary = activation_binarizer != "none" or weight_binarizer != "none"

        strides = [2 if i < downsample else 1 for i in range(depth)]
        binarize = (activation_binarizer, weight_binarizer, activation_bits, weight_bits)
        # made in this order (stem, units, primary conv): the order the seeded init draws in
        stem = _stem(width, strides[0], block)
        units = [_binary_conv(block, width, width, strides[i], *binarize) for i in range(1, depth)]
        self.features = nn.Sequential(stem, *units)
        self.primary_conv = _binary_conv(block, width, primary_types * self.primary_dim, 1, *binarize)
        for m in self.modules():  # bireal / reactnet: each binary branch starts small (resnet.py)
            if isinstance(m, BinaryResidualUnit):
                nn.init.constant_(m.bn.weight, float(branch_gamma))
        self._strides = strides
        self._primary_channels = primary_types * self.primary_dim
        # W_ij [N, K, D_c, primary_dim]; std 1/sqrt(primary_dim) keeps |u_hat| ~ |u|
        self.route_weight = nn.Parameter(
            torch.randn(self.num_primary, self.num_capsules, capsule_dim, self.primary_dim)
            / math.sqrt(self.primary_dim)
        )
        self.classifier: nn.Module | None = None if num_places is None else CosineClassifier(descriptor_dim, num_places)

    def aggregated_shape_at(self, image_size: tuple[int, int]) -> tuple[int, int, int]:
        """(C, h, w) of the primary-conv map for (H, W) input, before its pooling to
        ``primary_grid`` x ``primary_grid`` (3x3 convs, pad 1: h = ceil(h / stride))."""
        h, w = (int(v) for v in image_size)
        for s in self._strides:
            h, w = (h - 1) // s + 1, (w - 1) // s + 1
        return self._primary_channels, h, w

    def primary_capsules(self, x: Tensor) -> Tensor:
        """Squashed primary capsules u [B, N, primary_dim] of images x [B, 3, H, W]."""
        f = self.primary_conv(self.features(x))  # [B, T*P, h, w]
        f = F.adaptive_avg_pool2d(f, self.primary_grid)  # [B, T*P, g, g]
        bsz = f.shape[0]
        f = f.view(bsz, -1, self.primary_dim, self.primary_grid, self.primary_grid)  # [B, T, P, g, g]
        u = f.permute(0, 1, 3, 4, 2).reshape(bsz, self.num_primary, self.primary_dim)  # [B, N, P]
        return squash(u, dim=-1, eps=self.squash_eps)

    def forward(self, x: Tensor, return_routing: bool = False) -> Tensor | tuple[Tensor, dict[str, Tensor]]:
        if x.dim() != 4 or x.shape[1] != 3:
            raise ValueError(f"CapsNetDescriptor expects images [B, 3, H, W], got shape {tuple(x.shape)}")
        u = self.primary_capsules(x)  # [B, N, P]
        u_hat = torch.einsum("nkdp,bnp->bnkd", self.route_weight, u)  # [B, N, K, D_c] (Eq. 1)
        v, c = dynamic_routing(u_hat, self.routing_iters, eps=self.squash_eps)  # [B,K,D_c], [B,N,K]
        desc = F.normalize(v.flatten(1), dim=1)  # [B, K*D_c], unit norm
        if return_routing:
            return desc, {"coupling": c, "capsules": v, "primary": u}
        return desc

    def extra_repr(self) -> str:
        return (
            f"descriptor_dim={self.descriptor_dim}, capsules={self.num_capsules}x{self.capsule_dim}, "
            f"primary={self.num_primary}x{self.primary_dim}, routing_iters={self.routing_iters}, "
            f"binary={self.binary}, block={self.block}"
        )


def capsnet_config_keys() -> dict[str, Any]:
    """The config keys of ``build_model("capsnet", config)``: the parameters of
    :class:`CapsNetDescriptor` other than ``num_places``, with their defaults (None: required)."""
    sig = inspect.signature(CapsNetDescriptor.__init__)
    return {
        k: (None if p.default is inspect.Parameter.empty else p.default)
        for k, p in sig.parameters.items()
        if k not in ("self", "num_places") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    }
