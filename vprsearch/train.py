"""Training one descriptor model on place images.

Cross-entropy over the training places through the model's ``classifier`` head
(ForestsNet §5.1.2: Adam with momentum 0.9, i.e. beta1 = 0.9, beta2 = 0.999, and
the searched learning rate; the paper uses 1e-4). Batches hold several images per
place (``images_per_place``); ``epochs`` is the fidelity. Deterministic for a
given seed on CPU. A loss that goes NaN or infinite ends training at once with
:class:`TrainingDiverged`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from .data.loader import TrainBatches, TrainSet

__all__ = ["TrainingDiverged", "TrainStats", "train_model"]


class TrainingDiverged(RuntimeError):
    """The training loss became NaN or infinite."""


@dataclass
class TrainStats:
    epochs: int
    steps: int
    seconds: float
    epoch_losses: list[float] = field(default_factory=list)
    final_train_accuracy: float | None = None


def train_model(model: nn.Module, train: TrainSet, *, lr: float, batch_size: int, epochs: int,
                seed: int, images_per_place: int = 4, augment: bool = True,
                weight_decay: float = 0.0) -> TrainStats:
    """Train ``model`` (which has ``.classifier``) in place; return the loss per epoch."""
    if model.classifier is None:
        raise ValueError("the model has no classifier head: build it with num_places")
    if epochs < 0 or batch_size < 2 or lr <= 0:
        raise ValueError(f"need epochs >= 0, batch_size >= 2, lr > 0; got epochs={epochs}, "
                         f"batch_size={batch_size}, lr={lr}")
    gen = torch.Generator().manual_seed(int(seed))
    ipp = max(1, min(int(images_per_place), int(batch_size)))
    batches = TrainBatches(train, int(batch_size), images_per_place=ipp, augment=augment,
                           generator=gen)
    opt = torch.optim.Adam(model.parameters(), lr=lr, betas=(0.9, 0.999),
                           weight_decay=weight_decay)
    model.train()
    t0 = time.perf_counter()
    stats = TrainStats(epochs=0, steps=0, seconds=0.0)
    for epoch in range(int(epochs)):
        total, count, correct = 0.0, 0, 0
        for images, labels in batches:                       # [B,3,H,W] float, [B] int64
            logits = model.classifier(model(images))           # [B, num_places]
            loss = F.cross_entropy(logits, labels)
            if not math.isfinite(loss.item()):
                raise TrainingDiverged(f"training loss is {loss.item()} at epoch {epoch + 1}, "
                                       f"step {stats.steps + 1} (lr={lr:g})")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            stats.steps += 1
            total += loss.item() * labels.numel()
            count += labels.numel()
            correct += int((logits.argmax(1) == labels).sum())
        stats.epochs = epoch + 1
        stats.epoch_losses.append(total / max(count, 1))
        stats.final_train_accuracy = correct / max(count, 1)
    stats.seconds = time.perf_counter() - t0
    return stats
