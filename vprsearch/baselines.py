"""The raw-pixel baseline of the VPR field (e.g. VPR-Bench, SeqSLAM's pre-processing).

descriptor = z-normalise(grey(resize(image, 32x16))), compared by cosine: each image
becomes 512 numbers, resized with INTER_AREA, standardised per image and
L2-normalised so that the inner product is the cosine similarity.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["raw_pixel_descriptors"]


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
