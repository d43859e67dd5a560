"""Aggregators: feature map [B, C, h, w] -> L2-normalised descriptor [B, D].

* ``avg``: global average pooling, D = C.
* ``gem``: generalised mean (Radenovic et al. 2018), D = C:
  f_c = (mean_{ij} max(x_cij, eps)^p)^(1/p), learnable p (init 3), eps = 1e-6.
* ``cosplace`` (Berton et al. 2022): L2 over channels -> GeM -> Linear(C, D) -> L2.
* ``mixer_forests`` (ForestsNet §3.2, Eqs. 6-9; MixVPR, Ali-bey et al. 2023):
  X in R^{c x n}, n = h w; L blocks X <- X + W2 relu(W1 LN(X)) on each row X^i
  (Eq. 7, LayerNorm as in MixVPR's code; ``layernorm=False`` is Eq. 7 literally),
  W1, W2: n -> n (MixVPR mlp_ratio 1); channel projection c -> d/r (Eq. 9),
  row projection n -> r, flatten to d = descriptor_dim, L2.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["AvgPool", "GeM", "CosPlace", "MixerForests", "FeatureMixer", "build_aggregator", "AGGREGATORS"]


class AvgPool(nn.Module):
    """f = L2(mean_{ij} x_{:ij}); D = C."""

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        self.out_dim = in_channels

    def forward(self, x: Tensor) -> Tensor:
        return F.normalize(x.mean(dim=(2, 3)), dim=1)  # [B, C]


def gem_pool(x: Tensor, p: Tensor, eps: float) -> Tensor:
    """(mean_{ij} clamp(x, eps)^p)^(1/p): [B, C, h, w] -> [B, C]."""
    return x.clamp(min=eps).pow(p).mean(dim=(2, 3)).pow(1.0 / p)


class GeM(nn.Module):
    """f = L2(GeM_p(x)), learnable p (init 3), eps 1e-6; D = C."""

    def __init__(self, in_channels: int, p: float = 3.0, eps: float = 1e-6) -> None:
        super().__init__()
        self.p = nn.Parameter(torch.tensor([float(p)]))
        self.eps = eps
        self.out_dim = in_channels

    def forward(self, x: Tensor) -> Tensor:
        return F.normalize(gem_pool(x, self.p, self.eps), dim=1)  # [B, C]


class CosPlace(nn.Module):
    """f = L2(Linear(GeM(L2_c(x)))) (CosPlace, Berton et al. 2022); D = descriptor_dim."""

    def __init__(self, in_channels: int, descriptor_dim: int) -> None:
        super().__init__()
        self.gem = GeM(in_channels)
        self.fc = nn.Linear(in_channels, descriptor_dim)
        self.out_dim = descriptor_dim

    def forward(self, x: Tensor) -> Tensor:
        g = gem_pool(F.normalize(x, dim=1), self.gem.p, self.gem.eps)  # [B, C]
        return F.normalize(self.fc(g), dim=1)  # [B, D]


class FeatureMixer(nn.Module):
    """One Mixer Forests block (Eq. 7): X <- X + W2 relu(W1 LN(X)), rows of length n."""

    def __init__(self, n: int, mlp_ratio: float = 1.0, layernorm: bool = True) -> None:
        super().__init__()
        hidden = max(1, int(n * mlp_ratio))
        self.norm: nn.Module = nn.LayerNorm(n) if layernorm else nn.Identity()
        self.fc1 = nn.Linear(n, hidden)
        self.fc2 = nn.Linear(hidden, n)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.fc2(F.relu(self.fc1(self.norm(x))))  # [B, c, n]


class MixerForests(nn.Module):
    """Mixer Forests (ForestsNet Eqs. 6-9, MixVPR's feature mixer).

    [B, c, h, w] -> flatten [B, c, n] -> L x FeatureMixer -> channel_proj (c -> d/r)
    over channels -> row_proj (n -> r) over positions -> flatten [B, d] -> L2.
    ``feature_hw`` (h, w) fixes n at construction (the weights are n x n).
    """

    def __init__(
        self,
        in_channels: int,
        feature_hw: tuple[int, int],
        descriptor_dim: int = 1024,
        out_rows: int = 4,
        mixer_layers: int = 4,
        mlp_ratio: float = 1.0,
        layernorm: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(out_rows, int) or out_rows < 1:
            raise ValueError(f"out_rows must be a positive int, got {out_rows!r}")
        if not isinstance(descriptor_dim, int) or descriptor_dim < 1 or descriptor_dim % out_rows:
            raise ValueError(
                f"descriptor_dim ({descriptor_dim!r}) must be a positive multiple of out_rows ({out_rows})"
            )
        if not isinstance(mixer_layers, int) or mixer_layers < 0:
            raise ValueError(f"mixer_layers must be an int >= 0, got {mixer_layers!r}")
        h, w = feature_hw
        self.feature_hw = (int(h), int(w))
        n = h * w
        self.mix = nn.Sequential(*[FeatureMixer(n, mlp_ratio, layernorm) for _ in range(mixer_layers)])
        self.channel_proj = nn.Linear(in_channels, descriptor_dim // out_rows)
        self.row_proj = nn.Linear(n, out_rows)
        self.out_dim = descriptor_dim

    def forward(self, x: Tensor) -> Tensor:
        if tuple(x.shape[2:]) != self.feature_hw:
            raise ValueError(
                f"mixer_forests was built for a {self.feature_hw} feature map (set image_size to the "
                f"training size), got {tuple(x.shape[2:])}"
            )
        z = self.mix(x.flatten(2))  # [B, c, n]
        z = self.channel_proj(z.transpose(1, 2))  # [B, n, d/r]
        z = self.row_proj(z.transpose(1, 2))  # [B, d/r, r]
        return F.normalize(z.flatten(1), dim=1)  # [B, d]


AGGREGATORS = ("avg", "gem", "cosplace", "mixer_forests")


def build_aggregator(
    name: str,
    in_channels: int,
    feature_hw: tuple[int, int],
    descriptor_dim: int = 1024,
    out_rows: int = 4,
    mixer_layers: int = 4,
    layernorm: bool = True,
) -> nn.Module:
    """Aggregator by name; ``avg``/``gem`` ignore descriptor_dim (D = in_channels)."""
    if name == "avg":
        return AvgPool(in_channels)
    if name == "gem":
        return GeM(in_channels)
    if name == "cosplace":
        if not isinstance(descriptor_dim, int) or descriptor_dim < 1:
            raise ValueError(f"descriptor_dim must be a positive int, got {descriptor_dim!r}")
        return CosPlace(in_channels, descriptor_dim)
    if name == "mixer_forests":
        return MixerForests(in_channels, feature_hw, descriptor_dim, out_rows, mixer_layers, layernorm=layernorm)
    raise ValueError(f"unknown aggregator {name!r}; allowed: {list(AGGREGATORS)}")
