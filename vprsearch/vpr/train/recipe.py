"""The recipe of a training call, apart from its loop (:mod:`vprsearch.vpr.train.loop`).

:class:`Settings` holds :func:`~vprsearch.vpr.train.loop.train_model`'s training arguments, checks
them and gives the plain ``recipe`` a checkpoint records; :func:`lr_factor` is the LR
schedule (linear warm-up, then cosine to 0); :func:`real_activations` is the first stage
of ``two_stage`` (Martinez et al. 2020: binary weights, real activations); :class:`Ema`
is the weight average (decay min(ema, (1 + t) / (10 + t)) at step t, timm's warm-up).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import nn

from ...data.norm import InputNorm
from ..binarizers.activation import ActivationBinarizer
from ..losses import LOSSES

__all__ = ["OPTIMIZERS", "SCHEDULES", "Settings", "lr_factor", "real_activations", "Ema"]

OPTIMIZERS = ("adamw", "adam")
SCHEDULES = ("cosine", "constant")


def _check_choice(key: str, value: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"{key}: unknown value {value!r}; allowed: {', '.join(allowed)}")
    return value


def lr_factor(step: int, total: int, warmup: int, schedule: str) -> float:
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


class Ema:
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


@dataclass(frozen=True)
class Settings:
    """:func:`train_model`'s training arguments as given: all but the model, data, hook, device and rung."""

    lr: float
    batch_size: int
    epochs: int
    seed: int
    images_per_place: int
    augment: bool
    weight_decay: float
    loss: str
    optimizer: str
    schedule: str
    warmup_epochs: float
    ema: float
    input_norm: InputNorm | None
    augment_options: dict | None
    positive_radius: int | None
    ms_alpha: float
    ms_beta: float
    ms_base: float
    ms_epsilon: float
    two_stage: float
    teacher: nn.Module | None
    distill_weight: float
    channels_last: bool

    @classmethod
    def of(cls, arguments: dict[str, Any]) -> Settings:
        """The fields, picked by name from a dict of :func:`train_model`'s arguments."""
        return cls(**{f.name: arguments[f.name] for f in fields(cls)})

    @property
    def metric(self) -> bool:
        """The metric-learning recipe: P x K batches by place, no classifier."""
        return self.loss == "multi_similarity"

    @property
    def ms(self) -> tuple[float, float, float, float]:
        """The multi-similarity loss's (alpha, beta, base, epsilon)."""
        return (self.ms_alpha, self.ms_beta, self.ms_base, self.ms_epsilon)

    def check(self, model: nn.Module) -> None:
        """ValueError (one line) for a value no recipe accepts."""
        _check_choice("loss", self.loss, LOSSES)
        _check_choice("optimizer", self.optimizer, OPTIMIZERS)
        _check_choice("schedule", self.schedule, SCHEDULES)
        if self.loss == "cross_entropy" and getattr(model, "classifier", None) is None:
            raise ValueError("the model has no classifier head: build it with num_places")
        epochs, batch_size, lr = self.epochs, self.batch_size, self.lr
        if epochs < 0 or batch_size < 2 or lr <= 0:
            raise ValueError(
                f"need epochs >= 0, batch_size >= 2, lr > 0; got epochs={epochs}, batch_size={batch_size}, lr={lr}"
            )
        if not 0.0 <= self.two_stage < 1.0 or not 0.0 <= self.ema < 1.0:
            raise ValueError(f"need 0 <= two_stage < 1 and 0 <= ema < 1; got {self.two_stage}, {self.ema}")

    def group_size(self) -> int:
        """K of the P x K batches, clipped to [1, batch_size]; the metric recipe needs K >= 2."""
        ipp = max(1, min(int(self.images_per_place), int(self.batch_size)))
        if self.metric and ipp < 2:
            raise ValueError("loss multi_similarity needs images_per_place >= 2 (a place needs positives)")
        return ipp

    def recipe(self) -> dict[str, Any]:
        """The settings a checkpoint records, as plain values (a resumed call must match them)."""
        return {
            "lr": float(self.lr),
            "batch_size": int(self.batch_size),
            "epochs": int(self.epochs),
            "seed": int(self.seed),
            "images_per_place": int(self.images_per_place),
            "augment": bool(self.augment),
            "weight_decay": float(self.weight_decay),
            "loss": self.loss,
            "optimizer": self.optimizer,
            "schedule": self.schedule,
            "warmup_epochs": float(self.warmup_epochs),
            "ema": float(self.ema),
            "input_norm": None if self.input_norm is None else self.input_norm.to_dict(),
            "augment_options": None if self.augment_options is None else dict(self.augment_options),
            "positive_radius": self.positive_radius,
            "ms": [float(v) for v in self.ms],
            "two_stage": float(self.two_stage),
            "teacher": self.teacher is not None,
            "distill_weight": float(self.distill_weight),
            # only when on, so a checkpoint of before matches a call that leaves it off
            **({"channels_last": True} if self.channels_last else {}),
        }
