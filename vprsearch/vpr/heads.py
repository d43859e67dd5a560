"""The training-only place classifier head.

Descriptors are L2-normalised, so a plain linear head ``W d`` has logits bounded
by ``|W|`` and starts near uniform (``log(num_places)`` loss) for hundreds of
steps. The head is therefore a scaled cosine classifier (NormFace, Wang et al.
2017; the CosFace head of CosPlace without the margin):

    logits_k = s * cos(w_k, d) = s * (w_k / |w_k|) . d,      s = 16 (learnable)

It is used only to train the descriptor by cross-entropy over training places
(ForestsNet §5.1.2) and is excluded from the deployed size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["CosineClassifier"]


class CosineClassifier(nn.Module):
    """``s * normalize(W) @ normalize(d)``: [B, D] -> [B, num_places]."""

    def __init__(self, dim: int, num_places: int, scale: float = 16.0):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(num_places, dim) / dim**0.5)  # [P, D]
        self.scale = nn.Parameter(torch.tensor(float(scale)))

    @property
    def in_features(self) -> int:
        return self.weight.shape[1]

    @property
    def out_features(self) -> int:
        return self.weight.shape[0]

    def forward(self, d: Tensor) -> Tensor:
        return self.scale * F.linear(F.normalize(d, dim=1), F.normalize(self.weight, dim=1))
