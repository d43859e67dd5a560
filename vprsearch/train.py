"""Training one descriptor model on place images.

Two recipes share this loop (``loss``):

* ``multi_similarity`` (default of the trial): VPR's metric-learning recipe
  (GSV-Cities / MixVPR, which ForestsNet builds on). Batches of P places x K images;
  on sequence data a place is a frame, its K images are the frame under the other
  conditions and its neighbours within ``positive_radius`` frames, and frames within the
  tolerance are never negatives (``vpr.losses``). Multi-similarity loss with its miner
  (Wang et al. 2019) on the unit-norm descriptors; no classifier.
* ``cross_entropy``: the scaled cosine classifier over training places (``classifier``
  head), the reading of ForestsNet §5.1.2.

Optimiser ``adamw`` (default; decoupled weight decay, Loshchilov & Hutter 2019) or
``adam`` (ForestsNet §5.1.2: beta1 = 0.9, beta2 = 0.999; L2 weight decay). Schedule
``cosine``: linear warm-up over ``warmup_epochs`` then cosine decay to 0 per step, or
``constant``. ``ema`` > 0 keeps an exponential moving average of the weights (decay
min(ema, (1 + t) / (10 + t)) at step t, timm's warm-up) and loads it into the model at
the end: the last epoch's average, never an epoch picked by a noisy validation score.
``two_stage`` in [0, 1): for that fraction of the epochs the 1-bit activation
binarizers are replaced by a clipped identity (binary weights, real activations;
Martinez et al. 2020's two-step scheme), then the binary net trains on. ``teacher`` (a
frozen model) with ``distill_weight`` > 0 adds similarity-matrix distillation
(``vpr.losses.similarity_distillation_loss``). Epochs are the fidelity; deterministic
for a given seed on CPU. A loss that goes NaN or infinite ends training at once with
:class:`TrainingDiverged`.

``device`` and ``precision`` (:mod:`vprsearch.device`): the model, the training images
(moved once per call, not per batch) and augmentation live on the device; forward
passes run under autocast for ``bf16`` / ``16-mixed`` while the descriptors, losses,
parameters and optimiser state stay float32. On the CPU in precision 32 nothing changes.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import Iterator

import torch
import torch.nn.functional as F
from torch import nn

from .data.loader import InputNorm, TrainBatches, TrainSet
from .device import autocast, check_precision, grad_scaler, resolve_device
from .errors import VprsearchError
from .vpr.binarizers import ActivationBinarizer
from .vpr.losses import LOSSES, multi_similarity_loss, pair_masks, similarity_distillation_loss

__all__ = ["TrainingDiverged", "TrainStats", "train_model", "OPTIMIZERS", "SCHEDULES"]

OPTIMIZERS = ("adamw", "adam")
SCHEDULES = ("cosine", "constant")


class TrainingDiverged(RuntimeError, VprsearchError):
    """The training loss became NaN or infinite."""


@dataclass
class TrainStats:
    epochs: int
    steps: int
    seconds: float
    epoch_losses: list[float] = field(default_factory=list)
    final_train_accuracy: float | None = None
    epoch_scores: list[float] = field(default_factory=list)  # from ``epoch_hook``, if given


def _check_choice(key: str, value: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"{key}: unknown value {value!r}; allowed: {', '.join(allowed)}")
    return value


def _lr_factor(step: int, total: int, warmup: int, schedule: str) -> float:
    """Multiplier of the base lr at ``step`` (0-based): linear warm-up, then cosine to 0."""
    if schedule == "constant":
        return 1.0
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))


@contextmanager
def real_activations(model: nn.Module) -> Iterator[int]:
    """Within the block, every 1-bit activation binarizer is a clipped identity (hardtanh).

    Yields how many were replaced; the originals (and their learnt state) come back after.
    """
    swapped: list[tuple[nn.Module, str, nn.Module]] = []
    for parent in list(model.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, ActivationBinarizer) and int(child.precision) == 1:
                swapped.append((parent, name, child))
    for parent, name, child in swapped:
        setattr(parent, name, _ClippedIdentity(child.pad_value))
    try:
        yield len(swapped)
    finally:
        for parent, name, child in swapped:
            setattr(parent, name, child)


class _ClippedIdentity(nn.Hardtanh):
    """clip(x, -1, 1) standing in for a binarizer (keeps its ``pad_value`` for the conv)."""

    precision = 32

    def __init__(self, pad_value: float) -> None:
        super().__init__()
        self.pad_value = pad_value


class _Ema:
    """Exponential moving average of parameters and float buffers (BatchNorm statistics)."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.decay = decay
        self.state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        self.updates = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        for k, v in model.state_dict().items():
            if v.is_floating_point():
                self.state[k].mul_(d).add_(v.detach(), alpha=1 - d)
            else:
                self.state[k].copy_(v)

    def copy_to(self, model: nn.Module) -> None:
        model.load_state_dict(self.state)


def train_model(model: nn.Module, train: TrainSet, *, lr: float, batch_size: int, epochs: int,
                seed: int, images_per_place: int = 4, augment: bool = True,
                weight_decay: float = 0.0, loss: str = "cross_entropy", optimizer: str = "adam",
                schedule: str = "constant", warmup_epochs: float = 0.0, ema: float = 0.0,
                input_norm: InputNorm | None = None, augment_options: dict | None = None,
                positive_radius: int | None = None, ms_alpha: float = 2.0, ms_beta: float = 50.0,
                ms_base: float = 0.5, ms_epsilon: float = 0.1, two_stage: float = 0.0,
                teacher: nn.Module | None = None, distill_weight: float = 0.0,
                epoch_hook: Callable[[int, nn.Module], float] | None = None,
                device: str | torch.device = "cpu", precision: str = "32") -> TrainStats:
    """Train ``model`` in place (module docstring); return the loss per epoch.

    ``epoch_hook(epoch, model)``, if given, is called after each epoch (with the EMA
    weights in place when ``ema`` > 0, the model in eval mode) and its return values are
    ``TrainStats.epoch_scores``; training resumes with the raw weights afterwards.
    """
    _check_choice("loss", loss, LOSSES)
    _check_choice("optimizer", optimizer, OPTIMIZERS)
    _check_choice("schedule", schedule, SCHEDULES)
    if loss == "cross_entropy" and getattr(model, "classifier", None) is None:
        raise ValueError("the model has no classifier head: build it with num_places")
    if epochs < 0 or batch_size < 2 or lr <= 0:
        raise ValueError(f"need epochs >= 0, batch_size >= 2, lr > 0; got epochs={epochs}, "
                         f"batch_size={batch_size}, lr={lr}")
    if not 0.0 <= two_stage < 1.0 or not 0.0 <= ema < 1.0:
        raise ValueError(f"need 0 <= two_stage < 1 and 0 <= ema < 1; got {two_stage}, {ema}")
    dev = resolve_device(device)
    prec = check_precision(precision, dev)
    model.to(dev)
    if teacher is not None:
        teacher.to(dev)
    gen = torch.Generator().manual_seed(int(seed))  # on the host: the same stream on every device
    ipp = max(1, min(int(images_per_place), int(batch_size)))
    metric = loss == "multi_similarity"
    if metric and ipp < 2:
        raise ValueError("loss multi_similarity needs images_per_place >= 2 (a place needs positives)")
    batches = TrainBatches(train, int(batch_size), images_per_place=ipp, augment=augment,
                           generator=gen, input_norm=input_norm, augment_options=augment_options,
                           positive_radius=positive_radius if metric else None, with_positions=True,
                           device=dev)
    params = [p for n, p in model.named_parameters() if not (metric and n.startswith("classifier."))]
    cls = torch.optim.AdamW if optimizer == "adamw" else torch.optim.Adam
    opt = cls(params, lr=lr, betas=(0.9, 0.999), weight_decay=weight_decay)
    total_steps = int(epochs) * len(batches)
    warmup = int(round(float(warmup_epochs) * len(batches)))
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: _lr_factor(s, total_steps, warmup, schedule))
    averager = _Ema(model, float(ema)) if ema > 0 else None
    scaler = grad_scaler(dev, prec)
    real_epochs = int(math.floor(float(two_stage) * int(epochs)))
    if teacher is not None:
        teacher.eval()
    t0 = time.perf_counter()
    stats = TrainStats(epochs=0, steps=0, seconds=0.0)
    for epoch in range(int(epochs)):
        model.train()
        with (real_activations(model) if epoch < real_epochs else nullcontext()):
            total, count, correct = _one_epoch(
                model, batches, opt, sched, averager, stats, epoch, lr, metric=metric,
                tolerance=train.tolerance, positive_radius=positive_radius or 0,
                ms=(ms_alpha, ms_beta, ms_base, ms_epsilon), teacher=teacher,
                distill_weight=distill_weight, precision=(dev, prec, scaler))
        stats.epochs = epoch + 1
        stats.epoch_losses.append(total / max(count, 1))
        stats.final_train_accuracy = None if metric else correct / max(count, 1)
        if epoch_hook is not None:
            stats.epoch_scores.append(_scored(model, averager, lambda m: epoch_hook(epoch + 1, m)))
    if averager is not None:
        averager.copy_to(model)
    model.eval()
    stats.seconds = time.perf_counter() - t0
    return stats


def _scored(model: nn.Module, averager: _Ema | None, fn: Callable[[nn.Module], float]) -> float:
    """fn(model) in eval mode with the EMA weights in place, then the raw weights back."""
    raw = {k: v.detach().clone() for k, v in model.state_dict().items()} if averager else None
    if averager is not None:
        averager.copy_to(model)
    model.eval()
    try:
        return float(fn(model))
    finally:
        if raw is not None:
            model.load_state_dict(raw)


def _one_epoch(model: nn.Module, batches: TrainBatches, opt: torch.optim.Optimizer,
               sched: torch.optim.lr_scheduler.LRScheduler, averager: _Ema | None,
               stats: TrainStats, epoch: int, lr: float, *, metric: bool, tolerance: int,
               positive_radius: int, ms: tuple[float, float, float, float],
               teacher: nn.Module | None, distill_weight: float,
               precision: tuple[torch.device, str, torch.amp.GradScaler | None] | None = None
               ) -> tuple[float, int, int]:
    """One pass over ``batches``; returns (summed loss, images, correct top-1 for CE).

    ``precision`` = (device, precision, scaler): forward passes under its autocast; the
    descriptors are cast to float32 before any loss.
    """
    dev, prec, scaler = precision or (torch.device("cpu"), "32", None)
    total, count, correct = 0.0, 0, 0
    for images, labels, positions in batches:  # [B,3,H,W] float, [B] int64, [B] int64 | None
        with autocast(dev, prec):
            desc = model(images)  # [B, D], unit norm
        desc = desc.float()
        if metric:
            pos, neg = pair_masks(labels, positions, tolerance=tolerance, positive_radius=positive_radius)
            loss, _ = multi_similarity_loss(desc, pos, neg, alpha=ms[0], beta=ms[1], base=ms[2],
                                            epsilon=ms[3])
        else:
            with autocast(dev, prec):
                logits = model.classifier(desc)  # [B, num_places]
            logits = logits.float()
            loss = F.cross_entropy(logits, labels)
            correct += int((logits.argmax(1) == labels).sum())
        if teacher is not None and distill_weight > 0:
            with torch.no_grad(), autocast(dev, prec):
                t_desc = teacher(images)  # [B, D_teacher], unit norm
            t_desc = t_desc.float()
            loss = loss + distill_weight * similarity_distillation_loss(desc, t_desc)
        if not math.isfinite(loss.item()):
            raise TrainingDiverged(f"training loss is {loss.item()} at epoch {epoch + 1}, "
                                   f"step {stats.steps + 1} (lr={lr:g})")
        opt.zero_grad(set_to_none=True)
        if scaler is None:
            loss.backward()
            opt.step()
        else:  # float16: scale the loss so small gradients do not underflow
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
        sched.step()
        if averager is not None:
            averager.update(model)
        stats.steps += 1
        total += loss.item() * labels.numel()
        count += labels.numel()
    return total, count, correct
