"""The raw-pixel baseline of the VPR field (e.g. VPR-Bench, SeqSLAM's pre-processing).

descriptor = z-normalize(grey(resize(image, 32x16))), compared by cosine: each image
becomes 512 numbers, resized with INTER_AREA, standardised per image and
L2-normalised so that the inner product is the cosine similarity.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["raw_pixel_descriptors", "LinearMapDescriptor"]


def raw_pixel_descriptors(images_uint8: np.ndarray, size: tuple[int, int] = (32, 16)) -> np.ndarray:
    """uint8 RGB images [N, 3, H, W] -> float32 [N, w*h] unit-norm descriptors (size = (w, h))."""
    images = np.asarray(images_uint8)
    if images.ndim != 4 or images.shape[1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"images must be uint8 [N, 3, H, W], got {images.dtype} {images.shape}")
    out = np.empty((len(images), size[0] * size[1]), dtype=np.float32)
    for i, im in enumerate(images.transpose(0, 2, 3, 1)):
        g = cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2GRAY)
        d = cv2.resize(g, size, interpolation=cv2.INTER_AREA).astype(np.float64).ravel()
        d = (d - d.mean()) / (d.std() + 1e-8)
        out[i] = d / (np.linalg.norm(d) + 1e-12)
    return out


class LinearMapDescriptor(nn.Module):
    """The learned linear baseline: a linear map of the raw-pixel descriptor, L2-normalised.

    x [B, 3, H, W] (network input, any input norm) -> grey (channel mean) -> area-resized
    to 16 x 32 (H x W; ``adaptive_avg_pool2d``, the same as INTER_AREA for an integer
    factor) -> z-scored per image -> flattened (512) -> Linear(512, ``descriptor_dim``)
    -> unit L2 norm. Trained with the models' recipe, it is the floor every trained
    model must beat: a model that does not has not learned places.
    """

    def __init__(self, descriptor_dim: int = 512, size: tuple[int, int] = (16, 32)) -> None:
        super().__init__()
        self.size = size
        self.proj = nn.Linear(size[0] * size[1], descriptor_dim)
        self.descriptor_dim = descriptor_dim
        self.classifier = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g = F.adaptive_avg_pool2d(x.mean(1, keepdim=True), self.size).flatten(1)  # [B, h*w]
        g = (g - g.mean(1, keepdim=True)) / (g.std(1, keepdim=True) + 1e-5)
        return F.normalize(self.proj(g), dim=1)  # [B, D]
