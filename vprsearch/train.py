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

Stopping and resuming (multi-fidelity rungs): ``epochs`` always defines the schedule
(the LR warm-up and cosine, the ``two_stage`` switch at ``floor(two_stage * epochs)``);
``stop_epoch`` ends the call after that many epochs and ``resume`` (a
:class:`TrainCheckpoint`) continues from one, so epochs [0, a) then [a, b) of the same
``epochs`` equal [0, b) in one call, bit-identical on the CPU. A checkpoint holds the
raw weights, the optimiser, LR scheduler and grad-scaler states, the batch /
augmentation generator's state, the global torch RNG state, the EMA average and the
TrainStats so far; :func:`save_checkpoint` / :func:`load_checkpoint` write and read it
(``torch.save``, read back with ``weights_only=True``, written atomically).

``device`` and ``precision`` (:mod:`vprsearch.device`): the model, the training images
(moved once per call, not per batch) and augmentation live on the device; forward
passes run under autocast for ``bf16`` / ``16-mixed`` while the descriptors, losses,
parameters and optimiser state stay float32. On the CPU in precision 32 nothing changes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .data.loader import InputNorm, TrainBatches, TrainSet
from .device import autocast, check_precision, grad_scaler, resolve_device
from .errors import VprsearchError
from .fileio import atomic_path
from .vpr.binarizers import ActivationBinarizer
from .vpr.losses import LOSSES, multi_similarity_loss, pair_masks, similarity_distillation_loss

__all__ = [
    "TrainingDiverged",
    "TrainStats",
    "TrainCheckpoint",
    "train_model",
    "save_checkpoint",
    "load_checkpoint",
    "OPTIMIZERS",
    "SCHEDULES",
]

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
    # the state after the last epoch run, when train_model was given stop_epoch or resume
    checkpoint: TrainCheckpoint | None = field(default=None, repr=False, compare=False)

    def _progress(self) -> dict:
        """The figures a checkpoint carries (everything but the checkpoint itself)."""
        return {
            "epochs": int(self.epochs),
            "steps": int(self.steps),
            "seconds": float(self.seconds),
            "epoch_losses": [float(v) for v in self.epoch_losses],
            "final_train_accuracy": self.final_train_accuracy,
            "epoch_scores": [float(v) for v in self.epoch_scores],
        }


CHECKPOINT_VERSION = 1
_CHECKPOINT_FIELDS = (
    "epoch",
    "epochs",
    "recipe",
    "model",
    "optimizer",
    "scheduler",
    "generator",
    "torch_rng",
    "ema",
    "scaler",
    "stats",
)


@dataclass
class TrainCheckpoint:
    """Everything :func:`train_model` needs to continue a schedule after ``epoch`` epochs.

    Every tensor is on the CPU (a resumed call moves them to its device). ``model`` holds
    the raw weights the optimiser was updating, never the EMA average (that is ``ema``:
    ``{"state": state_dict, "updates": int}``, or None without ``ema``). ``recipe``
    records the training settings that define the schedule and the batches (lr, epochs,
    seed, batch_size, ...); resuming with any of them changed is refused. ``stats`` is
    the :class:`TrainStats` so far (``seconds`` summed over the calls).
    """

    epoch: int  # epochs done = the 0-based index of the next one
    epochs: int  # the schedule's length (the max fidelity)
    recipe: dict[str, Any]
    model: dict[str, torch.Tensor]  # raw weights, state_dict
    optimizer: dict[str, Any]  # optimiser.state_dict()
    scheduler: dict[str, Any]  # LambdaLR.state_dict() (step count; the lambda is rebuilt)
    generator: torch.Tensor  # uint8 [N]: the batch / augmentation generator's state
    torch_rng: torch.Tensor  # uint8 [M]: torch.get_rng_state() (global CPU stream)
    ema: dict[str, Any] | None
    scaler: dict[str, Any] | None  # GradScaler.state_dict() under 16-mixed, else None
    stats: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """Plain containers and tensors only (what ``torch.load(weights_only=True)`` reads)."""
        return {"version": CHECKPOINT_VERSION, **{k: getattr(self, k) for k in _CHECKPOINT_FIELDS}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainCheckpoint:
        if not isinstance(d, dict) or d.get("version") != CHECKPOINT_VERSION:
            version = d.get("version") if isinstance(d, dict) else type(d).__name__
            raise ValueError(f"not a training checkpoint of version {CHECKPOINT_VERSION} (found {version!r})")
        missing = [k for k in _CHECKPOINT_FIELDS if k not in d]
        if missing:
            raise ValueError(f"training checkpoint lacks {', '.join(missing)}")
        return cls(**{k: d[k] for k in _CHECKPOINT_FIELDS})


def save_checkpoint(path: str | Path, ckpt: TrainCheckpoint) -> Path:
    """Write ``ckpt`` to ``path`` atomically (a temporary file beside it, fsync, os.replace).

    A reader sees the old file or the new one, never a torn one; parent folders are made.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(ckpt.to_dict(), tmp)
    return path


def load_checkpoint(path: str | Path) -> TrainCheckpoint:
    """Read a checkpoint written by :func:`save_checkpoint` (``weights_only=True``, on the CPU).

    ValueError (one line, naming the file) when it is not a readable checkpoint;
    FileNotFoundError when there is none.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no training checkpoint at {path}")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
        return TrainCheckpoint.from_dict(d)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds on a bad file
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{path}: cannot read the training checkpoint: {msg}") from None


def _to_cpu(obj: Any) -> Any:
    """A deep copy of nested dicts / lists / tuples with every tensor detached on the CPU."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().to("cpu", copy=True)
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_cpu(v) for v in obj)
    return obj


def _epoch_range(epochs: int, stop_epoch: int | None, resume: TrainCheckpoint | None) -> tuple[int, int]:
    """[start, stop) of this call, checked (ValueError naming the values)."""
    start = 0 if resume is None else int(resume.epoch)
    stop = int(epochs) if stop_epoch is None else int(stop_epoch)
    if resume is not None and int(resume.epochs) != int(epochs):
        raise ValueError(f"resume: the checkpoint's schedule has epochs={resume.epochs}, this call epochs={epochs}")
    if not 0 <= start < stop <= int(epochs) and (stop_epoch is not None or resume is not None):
        raise ValueError(
            f"need start_epoch < stop_epoch <= epochs; got start_epoch={start} "
            f"({'the checkpoint' if resume is not None else 'no checkpoint'}), "
            f"stop_epoch={stop}, epochs={epochs}"
        )
    return start, stop


def _check_recipe(saved: dict[str, Any], now: dict[str, Any]) -> None:
    """ValueError naming every training setting that differs from the checkpoint's."""
    diff = [
        f"{k}={saved.get(k)!r} in the checkpoint, {now.get(k)!r} now"
        for k in sorted(set(saved) | set(now))
        if saved.get(k) != now.get(k)
    ]
    if diff:
        raise ValueError("resume: the training settings differ from the checkpoint's: " + "; ".join(diff))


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


def train_model(
    model: nn.Module,
    train: TrainSet,
    *,
    lr: float,
    batch_size: int,
    epochs: int,
    seed: int,
    images_per_place: int = 4,
    augment: bool = True,
    weight_decay: float = 0.0,
    loss: str = "cross_entropy",
    optimizer: str = "adam",
    schedule: str = "constant",
    warmup_epochs: float = 0.0,
    ema: float = 0.0,
    input_norm: InputNorm | None = None,
    augment_options: dict | None = None,
    positive_radius: int | None = None,
    ms_alpha: float = 2.0,
    ms_beta: float = 50.0,
    ms_base: float = 0.5,
    ms_epsilon: float = 0.1,
    two_stage: float = 0.0,
    teacher: nn.Module | None = None,
    distill_weight: float = 0.0,
    epoch_hook: Callable[[int, nn.Module], float] | None = None,
    device: str | torch.device = "cpu",
    precision: str = "32",
    stop_epoch: int | None = None,
    resume: TrainCheckpoint | None = None,
) -> TrainStats:
    """Train ``model`` in place (module docstring); return the loss per epoch.

    ``epoch_hook(epoch, model)``, if given, is called after each epoch (with the EMA
    weights in place when ``ema`` > 0, the model in eval mode) and its return values are
    ``TrainStats.epoch_scores``; training resumes with the raw weights afterwards.

    Rungs: this call runs epochs [start, stop) of the ``epochs``-long schedule, where
    start = ``resume.epoch`` (0 without ``resume``) and stop = ``stop_epoch`` (default
    ``epochs``); start < stop <= epochs, else ValueError. ``resume`` loads the raw
    weights, optimiser, scheduler, generator, global RNG, EMA and stats of the checkpoint
    into this call (``model`` need only have the same architecture; its own weights are
    replaced), and refuses a checkpoint made with other training settings. With either
    argument, ``TrainStats.checkpoint`` is the state after epoch ``stop`` (raw weights),
    whose stats are cumulative (``epochs`` = stop, every epoch's loss, summed seconds).
    At the end of every call, the last included, the model holds what is to be
    evaluated: the EMA weights when ``ema`` > 0 (the raw ones otherwise), in eval mode.
    Without ``stop_epoch`` and ``resume`` nothing differs from a plain call.
    """
    _check_choice("loss", loss, LOSSES)
    _check_choice("optimizer", optimizer, OPTIMIZERS)
    _check_choice("schedule", schedule, SCHEDULES)
    if loss == "cross_entropy" and getattr(model, "classifier", None) is None:
        raise ValueError("the model has no classifier head: build it with num_places")
    if epochs < 0 or batch_size < 2 or lr <= 0:
        raise ValueError(
            f"need epochs >= 0, batch_size >= 2, lr > 0; got epochs={epochs}, batch_size={batch_size}, lr={lr}"
        )
    if not 0.0 <= two_stage < 1.0 or not 0.0 <= ema < 1.0:
        raise ValueError(f"need 0 <= two_stage < 1 and 0 <= ema < 1; got {two_stage}, {ema}")
    start, stop = _epoch_range(int(epochs), stop_epoch, resume)
    recipe = {
        "lr": float(lr),
        "batch_size": int(batch_size),
        "epochs": int(epochs),
        "seed": int(seed),
        "images_per_place": int(images_per_place),
        "augment": bool(augment),
        "weight_decay": float(weight_decay),
        "loss": loss,
        "optimizer": optimizer,
        "schedule": schedule,
        "warmup_epochs": float(warmup_epochs),
        "ema": float(ema),
        "input_norm": None if input_norm is None else input_norm.to_dict(),
        "augment_options": None if augment_options is None else dict(augment_options),
        "positive_radius": positive_radius,
        "ms": [float(ms_alpha), float(ms_beta), float(ms_base), float(ms_epsilon)],
        "two_stage": float(two_stage),
        "teacher": teacher is not None,
        "distill_weight": float(distill_weight),
    }
    if resume is not None:
        _check_recipe(resume.recipe, recipe)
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
    batches = TrainBatches(
        train,
        int(batch_size),
        images_per_place=ipp,
        augment=augment,
        generator=gen,
        input_norm=input_norm,
        augment_options=augment_options,
        positive_radius=positive_radius if metric else None,
        with_positions=True,
        device=dev,
    )
    params = [p for n, p in model.named_parameters() if not (metric and n.startswith("classifier."))]
    cls = torch.optim.AdamW if optimizer == "adamw" else torch.optim.Adam
    opt = cls(params, lr=lr, betas=(0.9, 0.999), weight_decay=weight_decay)
    total_steps = int(epochs) * len(batches)
    warmup = int(round(float(warmup_epochs) * len(batches)))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _lr_factor(s, total_steps, warmup, schedule))
    averager = _Ema(model, float(ema)) if ema > 0 else None
    scaler = grad_scaler(dev, prec)
    real_epochs = int(math.floor(float(two_stage) * int(epochs)))
    if teacher is not None:
        teacher.eval()
    stats = TrainStats(epochs=0, steps=0, seconds=0.0)
    if resume is not None:
        _restore(resume, model, opt, sched, gen, averager, scaler, dev)
        stats = TrainStats(**resume.stats)
    seconds_before = stats.seconds
    t0 = time.perf_counter()
    for epoch in range(start, stop):
        model.train()
        with real_activations(model) if epoch < real_epochs else nullcontext():
            total, count, correct = _one_epoch(
                model,
                batches,
                opt,
                sched,
                averager,
                stats,
                epoch,
                lr,
                metric=metric,
                tolerance=train.tolerance,
                positive_radius=positive_radius or 0,
                ms=(ms_alpha, ms_beta, ms_base, ms_epsilon),
                teacher=teacher,
                distill_weight=distill_weight,
                precision=(dev, prec, scaler),
            )
        stats.epochs = epoch + 1
        stats.epoch_losses.append(total / max(count, 1))
        stats.final_train_accuracy = None if metric else correct / max(count, 1)
        if epoch_hook is not None:
            stats.epoch_scores.append(_scored(model, averager, lambda m: epoch_hook(epoch + 1, m)))  # noqa: B023  (called at once)
    stats.seconds = seconds_before + (time.perf_counter() - t0)
    if stop_epoch is not None or resume is not None:  # before the EMA replaces the raw weights
        stats.checkpoint = TrainCheckpoint(
            epoch=stop,
            epochs=int(epochs),
            recipe=recipe,
            model=_to_cpu(model.state_dict()),
            optimizer=_to_cpu(opt.state_dict()),
            scheduler=_to_cpu(sched.state_dict()),
            generator=gen.get_state().clone(),
            torch_rng=torch.get_rng_state().clone(),
            ema=None if averager is None else {"state": _to_cpu(averager.state), "updates": int(averager.updates)},
            scaler=None if scaler is None else _to_cpu(scaler.state_dict()),
            stats=stats._progress(),
        )
    if averager is not None:
        averager.copy_to(model)
    model.eval()
    return stats


def _restore(
    ckpt: TrainCheckpoint,
    model: nn.Module,
    opt: torch.optim.Optimizer,
    sched: torch.optim.lr_scheduler.LRScheduler,
    gen: torch.Generator,
    averager: _Ema | None,
    scaler: torch.amp.GradScaler | None,
    dev: torch.device,
) -> None:
    """Load a checkpoint's states into a freshly built training loop (see :func:`train_model`)."""
    model.load_state_dict(ckpt.model)
    opt.load_state_dict(ckpt.optimizer)  # moves the moments to the parameters' device
    sched.load_state_dict(ckpt.scheduler)
    gen.set_state(ckpt.generator)
    torch.set_rng_state(ckpt.torch_rng)
    if averager is not None:
        if ckpt.ema is None:
            raise ValueError("resume: the checkpoint has no EMA state")
        averager.state = {k: v.to(dev, copy=True) for k, v in ckpt.ema["state"].items()}
        averager.updates = int(ckpt.ema["updates"])
    if scaler is not None and ckpt.scaler is not None:
        scaler.load_state_dict(ckpt.scaler)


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


def _one_epoch(
    model: nn.Module,
    batches: TrainBatches,
    opt: torch.optim.Optimizer,
    sched: torch.optim.lr_scheduler.LRScheduler,
    averager: _Ema | None,
    stats: TrainStats,
    epoch: int,
    lr: float,
    *,
    metric: bool,
    tolerance: int,
    positive_radius: int,
    ms: tuple[float, float, float, float],
    teacher: nn.Module | None,
    distill_weight: float,
    precision: tuple[torch.device, str, torch.amp.GradScaler | None] | None = None,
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
            loss, _ = multi_similarity_loss(desc, pos, neg, alpha=ms[0], beta=ms[1], base=ms[2], epsilon=ms[3])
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
            raise TrainingDiverged(
                f"training loss is {loss.item()} at epoch {epoch + 1}, step {stats.steps + 1} (lr={lr:g})"
            )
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
