"""Training batches: seeded tensor augmentation and P places x K images per batch.

:func:`augment` is the photometric and shift augmentation of float images in [0, 1];
:class:`TrainBatches` groups a :class:`~vprsearch.data.loader.TrainSet` by place (or by
route position) into P x K batches, augments and normalises them on the device.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import torch
import torch.nn.functional as F

from .norm import InputNorm
from .sets import TrainSet

__all__ = ["augment", "VPR_AUGMENT", "TrainBatches"]


def augment(
    x: torch.Tensor,
    generator: torch.Generator,
    shift: float = 0.08,
    brightness: float = 0.15,
    contrast: float = 0.2,
    gamma: float = 0.0,
    gradient: float = 0.0,
    noise: float = 0.0,
) -> torch.Tensor:
    """Seeded augmentation of float images in [0, 1], [B, 3, H, W] -> [B, 3, H, W].

    Random crop/shift: reflection-pad by m = round(shift * size) pixels and crop the
    original size at a random offset (integer indexing, much faster on CPU than
    ``grid_sample``); then per image x' = (x - mean(x)) * c + mean(x) + b with
    c ~ U(1 - contrast, 1 + contrast), b ~ U(-brightness, brightness), clipped to [0, 1].
    Per-image z-scoring cancels b and c, so for seasons and illumination three more
    (each off at 0, drawn after the others so the old stream is unchanged):
    gamma x' = x^g, log g ~ U(-gamma, gamma); an illumination gradient
    x' = x * (1 + a * r), r a linear ramp in [-1, 1] across the image in a random
    direction, a ~ U(-gradient, gradient); Gaussian noise of standard deviation
    ~ U(0, noise).
    """
    B, C, H, W = x.shape
    dev = x.device  # random numbers come from the host generator, then move (same stream on any device)
    my, mx = round(shift * H), round(shift * W)
    if my or mx:
        xp = F.pad(x, (mx, mx, my, my), mode="reflect")  # [B, C, H + 2my, W + 2mx]
        oy = torch.randint(0, 2 * my + 1, (B,), generator=generator).to(dev)
        ox = torch.randint(0, 2 * mx + 1, (B,), generator=generator).to(dev)
        rows = (oy[:, None] + torch.arange(H, device=dev))[:, :, None]  # [B, H, 1]
        cols = (ox[:, None] + torch.arange(W, device=dev))[:, None, :]  # [B, 1, W]
        x = xp.permute(0, 2, 3, 1)[torch.arange(B, device=dev)[:, None, None], rows, cols].permute(
            0, 3, 1, 2
        )  # [B, C, H, W]
    u = torch.rand(B, 2, generator=generator).to(dev)  # [B, 2]
    c = (1 + contrast * (2 * u[:, 0] - 1)).view(B, 1, 1, 1)
    b = (brightness * (2 * u[:, 1] - 1)).view(B, 1, 1, 1)
    m = x.mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - m) * c + m + b).clamp(0, 1)
    if gamma > 0:
        g = torch.exp(gamma * (2 * torch.rand(B, generator=generator).to(dev) - 1)).view(B, 1, 1, 1)
        x = x.clamp_min(1e-6) ** g
    if gradient > 0:
        angle = 2 * math.pi * torch.rand(B, generator=generator).to(dev)  # [B]
        a = gradient * (2 * torch.rand(B, generator=generator).to(dev) - 1)  # [B]
        ys = torch.linspace(-1, 1, H, device=dev).view(1, H, 1)
        xs = torch.linspace(-1, 1, W, device=dev).view(1, 1, W)
        ramp = torch.cos(angle).view(B, 1, 1) * xs + torch.sin(angle).view(B, 1, 1) * ys  # [B, H, W]
        x = (x * (1 + a.view(B, 1, 1) * ramp)[:, None]).clamp(0, 1)
    if noise > 0:
        sd = noise * torch.rand(B, 1, 1, 1, generator=generator).to(dev)
        x = (x + sd * torch.randn(x.shape, generator=generator).to(dev)).clamp(0, 1)
    return x.contiguous()


# The photometric strengths of the VPR recipe (``augment: true`` with per-image input norm).
VPR_AUGMENT = {"shift": 0.08, "brightness": 0.15, "contrast": 0.2, "gamma": 0.4, "gradient": 0.3, "noise": 0.03}


class TrainBatches:
    """One epoch of (images float [B, 3, H, W] normalised, labels int64 [B]) in P x K batches.

    Groups of K = ``images_per_place`` images of one place are shuffled and packed
    P = batch_size // K groups per batch. A place's group:

    * by label (``positive_radius`` None or no ``train.positions``): each place's images
      are shuffled and cut into groups of K (the last group of a place may be smaller),
      so every training image is used exactly once per epoch;
    * by route position (sequence data, ``positive_radius`` r >= 0): one group per
      frame, K images drawn without replacement from the images within r frames of it
      (the frame under every condition, and its neighbours), so each epoch visits every
      frame once as an anchor. The labels of a batch are then the anchor frames, and
      ``with_positions=True`` also yields each image's route position [B] for
      :func:`vprsearch.vpr.losses.pair_masks`.

    A last batch of a single image holds it twice (BatchNorm needs two). All randomness
    comes from ``generator`` (default: seeded with 0, on the host); successive epochs
    continue its stream, so they differ and are reproducible. ``device``: where the
    images (moved there once), the batches and the augmentation live. ``input_norm`` (default ImageNet
    constants) maps [0, 1] images to the network input; ``augment_options`` are the
    keyword arguments of :func:`augment`.
    """

    def __init__(
        self,
        train: TrainSet,
        batch_size: int,
        images_per_place: int = 4,
        augment: bool = True,
        generator: torch.Generator | None = None,
        *,
        input_norm: InputNorm | None = None,
        augment_options: dict | None = None,
        positive_radius: int | None = None,
        with_positions: bool = False,
        device: torch.device | str = "cpu",
    ) -> None:
        if int(batch_size) < 1 or int(images_per_place) < 1:
            raise ValueError(
                f"TrainBatches: batch_size and images_per_place must be >= 1, got {batch_size}, {images_per_place}"
            )
        if len(train.images) == 0:
            raise ValueError("TrainBatches: the training set is empty")
        self.train = train
        self.device = torch.device(device)
        self.images = train.images.to(self.device)  # uint8, moved once (not per batch)
        self.k = min(int(images_per_place), int(batch_size))
        self.p = max(1, int(batch_size) // self.k)
        self.augment = augment
        self.augment_options = dict(augment_options or {})
        self.input_norm = input_norm or InputNorm("imagenet")
        self.with_positions = with_positions
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.by_position = positive_radius is not None and train.positions is not None
        if self.by_position:
            pos = train.positions.numpy()
            order = np.argsort(pos, kind="stable")
            sorted_pos = pos[order]
            self.anchors = np.unique(sorted_pos)
            lo = np.searchsorted(sorted_pos, self.anchors - int(positive_radius), side="left")
            hi = np.searchsorted(sorted_pos, self.anchors + int(positive_radius), side="right")
            self.places = [torch.from_numpy(order[a:b].copy()) for a, b in zip(lo, hi)]  # images within r
            self.num_groups = len(self.places)
        else:
            labels = train.labels.numpy()
            order = np.argsort(labels, kind="stable")
            cuts = np.flatnonzero(np.diff(labels[order])) + 1
            self.places = [torch.from_numpy(g) for g in np.split(order, cuts)]  # image indices per place
            self.num_groups = sum(math.ceil(len(g) / self.k) for g in self.places)

    def __len__(self) -> int:
        return math.ceil(self.num_groups / self.p)

    def _epoch_batches(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(image indices [B], labels [B]) per batch of one epoch."""
        g = self.generator
        groups: list[tuple[torch.Tensor, int]] = []
        for place, idx in enumerate(self.places):
            idx = idx[torch.randperm(len(idx), generator=g)]
            if self.by_position:
                groups.append((idx[: self.k], place))
            else:
                groups += [(part, -1) for part in torch.split(idx, self.k)]
        perm = torch.randperm(len(groups), generator=g).tolist()
        groups = [groups[i] for i in perm]
        batches = []
        for i in range(0, len(groups), self.p):
            chunk = groups[i : i + self.p]
            idx = torch.cat([c[0] for c in chunk])
            if self.by_position:
                labels = torch.cat([torch.full((len(c[0]),), c[1], dtype=torch.int64) for c in chunk])
            else:
                labels = self.train.labels[idx]
            batches.append((idx, labels))
        if len(batches[-1][0]) == 1:  # BatchNorm needs two: repeat it (augmentation makes them differ)
            batches[-1] = (batches[-1][0].repeat(2), batches[-1][1].repeat(2))
        return batches

    def __iter__(self) -> Iterator[tuple[torch.Tensor, ...]]:
        for idx, labels in self._epoch_batches():
            on_device = idx.to(self.device)
            x = self.images[on_device].float() / 255.0  # [B, 3, H, W]
            if self.augment:
                x = augment(x, self.generator, **self.augment_options)
            x = self.input_norm.from_unit(x)
            if self.with_positions:
                pos = None if self.train.positions is None else self.train.positions[idx].to(self.device)
                yield x, labels.to(self.device), pos
            else:
                yield x, labels.to(self.device)
