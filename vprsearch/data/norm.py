"""Input normalisation: uint8 or [0, 1] float images -> the network's input.

``normalize`` maps uint8 images to the ImageNet statistics; :class:`InputNorm` is a
model's recorded normalisation (per-image z-score, the training set's channel
statistics, or the ImageNet constants), applied the same way in training and evaluation.
"""

from __future__ import annotations

import torch

from .sets import TrainSet

__all__ = ["MEAN", "STD", "INPUT_NORMS", "InputNorm", "normalize", "per_image_zscore", "dataset_stats"]

# ImageNet channel statistics (RGB, images in [0, 1]): the usual choice for ResNets.
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def normalize(images_uint8: torch.Tensor) -> torch.Tensor:
    """uint8 [B, 3, H, W] -> float32 [B, 3, H, W]: (x / 255 - MEAN) / STD, ImageNet MEAN / STD per channel."""
    x = images_uint8.float() / 255.0
    return _standardize(x)


# the public names spell -ize, as optimizer, binarizer and minimize do; the old spelling stays


def _standardize(x: torch.Tensor) -> torch.Tensor:
    mean = torch.tensor(MEAN, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


INPUT_NORMS = ("per_image", "dataset", "imagenet")


def per_image_zscore(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """float [B, 3, H, W] -> (x - mean(x)) / (std(x) + eps) per image, over C, H and W.

    What makes raw pixels work at all under seasonal change (SeqSLAM's patch
    normalisation, the raw-pixel baseline): it cancels global brightness and contrast.
    """
    m = x.mean(dim=(1, 2, 3), keepdim=True)  # [B, 1, 1, 1]
    s = x.std(dim=(1, 2, 3), keepdim=True)  # [B, 1, 1, 1]
    return (x - m) / (s + eps)


def dataset_stats(images_uint8: torch.Tensor) -> tuple[list[float], list[float]]:
    """Per-channel mean and std of uint8 images [N, 3, H, W] in [0, 1] units (for ``dataset``)."""
    x = images_uint8.double() / 255.0
    mean = x.mean(dim=(0, 2, 3))
    std = x.std(dim=(0, 2, 3)).clamp_min(1e-6)
    return [float(v) for v in mean], [float(v) for v in std]


class InputNorm:
    """The input normalisation of a model: uint8 or [0, 1] float images -> network input.

    ``mode``: ``per_image`` (:func:`per_image_zscore`), ``dataset`` (per-channel mean / std
    measured on the training images, stored as ``mean`` / ``std``) or ``imagenet`` (the
    ImageNet constants, the reading of models exported before input_norm existed).
    ``to_dict()`` is what a trial and an exported model record, ``from_dict`` reads it back,
    so evaluation applies exactly the training transform.
    """

    def __init__(
        self, mode: str = "per_image", mean: list[float] | None = None, std: list[float] | None = None
    ) -> None:
        if mode not in INPUT_NORMS:
            raise ValueError(f"input_norm: unknown value {mode!r}; allowed: {', '.join(INPUT_NORMS)}")
        if mode == "dataset" and (mean is None or std is None or len(mean) != 3 or len(std) != 3):
            raise ValueError("input_norm 'dataset' needs three channel means and stds")
        self.mode = mode
        self.mean = list(MEAN) if mode == "imagenet" else mean
        self.std = list(STD) if mode == "imagenet" else std

    @classmethod
    def for_training(cls, mode: str, train: TrainSet) -> InputNorm:
        """The normalisation of ``mode``, with statistics from ``train`` where it needs them."""
        if mode == "dataset":
            return cls(mode, *dataset_stats(train.images))
        return cls(mode)

    @classmethod
    def from_dict(cls, d: dict | str | None) -> InputNorm:
        if d is None:
            return cls("imagenet")
        if isinstance(d, str):
            return cls(d)
        return cls(d.get("mode", "imagenet"), d.get("mean"), d.get("std"))

    def to_dict(self) -> dict:
        out: dict = {"mode": self.mode}
        if self.mode != "per_image":
            out.update(mean=self.mean, std=self.std)
        return out

    def from_unit(self, x: torch.Tensor) -> torch.Tensor:
        """float images in [0, 1] [B, 3, H, W] -> network input [B, 3, H, W]."""
        if self.mode == "per_image":
            return per_image_zscore(x)
        mean = torch.tensor(self.mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(self.std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
        return (x - mean) / std

    def __call__(self, images_uint8: torch.Tensor) -> torch.Tensor:
        """uint8 [B, 3, H, W] -> network input float32 [B, 3, H, W]."""
        return self.from_unit(images_uint8.float() / 255.0)
