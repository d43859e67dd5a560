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

Stopping and resuming (multi-fidelity rungs: ``stop_epoch``, ``resume``), the
:class:`TrainStats` a call returns and the :class:`TrainCheckpoint` it can leave:
:mod:`vprsearch.vpr.train.state` (re-exported here). The settings, their checks, the LR
schedule, the two-stage swap and the weight average: :mod:`vprsearch.vpr.train.recipe`.

``device`` and ``precision`` (:mod:`vprsearch.device`): the model, the training images
(moved once per call, not per batch) and augmentation live on the device; forward
passes run under autocast for ``bf16`` / ``16-mixed`` while the descriptors, losses,
parameters and optimiser state stay float32. On the CPU in precision 32 nothing changes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import nullcontext

import torch
import torch.nn.functional as F
from torch import nn

from ...data.batches import TrainBatches
from ...data.norm import InputNorm
from ...data.sets import TrainSet
from ...device import autocast, check_precision, grad_scaler, resolve_device
from ...errors import VprsearchError
from ..losses import multi_similarity_loss, pair_masks, similarity_distillation_loss
from .recipe import Ema, Settings, lr_factor, real_activations
from .state import TrainCheckpoint, TrainStats, check_recipe, epoch_range, to_cpu

__all__ = ["TrainingDiverged", "train_model"]

# the older private names, which tests import


class TrainingDiverged(RuntimeError, VprsearchError):
    """The training loss became NaN or infinite."""


class _Loop:
    """One call's training machinery on its device: the P x K batches, the optimiser and its
    LR schedule, the weight average and the float16 grad scaler, and the steps that use them."""

    def __init__(self, model: nn.Module, train: TrainSet, s: Settings, device: str | torch.device, precision: str):
        self.model, self.s, self.tolerance = model, s, train.tolerance
        self.dev = resolve_device(device)
        self.prec = check_precision(precision, self.dev)
        # channels_last: NHWC convolutions, ~1.4x a binary ForestsNet's CPU step
        # (benchmarks/models.py --cpu-variants); float sums in another order, so off by default
        self.memory = torch.channels_last if s.channels_last else None
        for net in (model, s.teacher):
            if net is not None:
                net.to(self.dev) if self.memory is None else net.to(self.dev, memory_format=self.memory)
        self.gen = torch.Generator().manual_seed(int(s.seed))  # on the host: the same stream on every device
        self.batches = self._batches(train)
        self.opt = self._optimizer()
        self.sched = self._scheduler()
        self.averager = Ema(model, float(s.ema)) if s.ema > 0 else None
        self.scaler = grad_scaler(self.dev, self.prec)
        # two_stage: epochs [0, real_epochs) train with real activations
        self.real_epochs = int(math.floor(float(s.two_stage) * int(s.epochs)))
        if s.teacher is not None:
            s.teacher.eval()

    def _batches(self, train: TrainSet) -> TrainBatches:
        s = self.s
        return TrainBatches(
            train,
            int(s.batch_size),
            images_per_place=s.group_size(),
            augment=s.augment,
            generator=self.gen,
            input_norm=s.input_norm,
            augment_options=s.augment_options,
            positive_radius=s.positive_radius if s.metric else None,
            with_positions=True,
            device=self.dev,
        )

    def _optimizer(self) -> torch.optim.Optimizer:
        """Adam or AdamW over the parameters (the metric recipe leaves the classifier out)."""
        s = self.s
        params = [p for n, p in self.model.named_parameters() if not (s.metric and n.startswith("classifier."))]
        cls = torch.optim.AdamW if s.optimizer == "adamw" else torch.optim.Adam
        return cls(params, lr=s.lr, betas=(0.9, 0.999), weight_decay=s.weight_decay)

    def _scheduler(self) -> torch.optim.lr_scheduler.LambdaLR:
        """The per-step LR factor of :func:`~vprsearch.vpr.train.recipe.lr_factor` over the whole ``epochs`` schedule."""
        total_steps = int(self.s.epochs) * len(self.batches)
        warmup = int(round(float(self.s.warmup_epochs) * len(self.batches)))
        schedule = self.s.schedule
        return torch.optim.lr_scheduler.LambdaLR(self.opt, lambda step: lr_factor(step, total_steps, warmup, schedule))

    def restore(self, ckpt: TrainCheckpoint) -> None:
        """Load a checkpoint's states into this freshly built loop (see :func:`train_model`)."""
        self.model.load_state_dict(ckpt.model)
        self.opt.load_state_dict(ckpt.optimizer)  # moves the moments to the parameters' device
        self.sched.load_state_dict(ckpt.scheduler)
        self.gen.set_state(ckpt.generator)
        torch.set_rng_state(ckpt.torch_rng)
        if self.averager is not None:
            if ckpt.ema is None:
                raise ValueError("resume: the checkpoint has no EMA state")
            self.averager.state = {k: v.to(self.dev, copy=True) for k, v in ckpt.ema["state"].items()}
            self.averager.updates = int(ckpt.ema["updates"])
        if self.scaler is not None and ckpt.scaler is not None:
            self.scaler.load_state_dict(ckpt.scaler)

    def checkpoint(self, stop: int, recipe: dict, stats: TrainStats) -> TrainCheckpoint:
        """The state after epoch ``stop``, on the CPU; taken before the EMA replaces the raw weights."""
        averager, scaler = self.averager, self.scaler
        return TrainCheckpoint(
            epoch=stop,
            epochs=int(self.s.epochs),
            recipe=recipe,
            model=to_cpu(self.model.state_dict()),
            optimizer=to_cpu(self.opt.state_dict()),
            scheduler=to_cpu(self.sched.state_dict()),
            generator=self.gen.get_state().clone(),
            torch_rng=torch.get_rng_state().clone(),
            ema=None if averager is None else {"state": to_cpu(averager.state), "updates": int(averager.updates)},
            scaler=None if scaler is None else to_cpu(scaler.state_dict()),
            stats=stats._progress(),
        )

    def run_epoch(self, epoch: int, stats: TrainStats) -> None:
        """Train epoch ``epoch`` (0-based; real activations before the two_stage switch), add it to ``stats``."""
        self.model.train()
        with real_activations(self.model) if epoch < self.real_epochs else nullcontext():
            total, count, correct = self._passes(epoch, stats)
        stats.epochs = epoch + 1
        stats.epoch_losses.append(total / max(count, 1))
        stats.final_train_accuracy = None if self.s.metric else correct / max(count, 1)

    def _passes(self, epoch: int, stats: TrainStats) -> tuple[float, int, int]:
        """One pass over the batches; returns (summed loss, images, correct top-1 for CE)."""
        total, count, correct = 0.0, 0, 0
        for images, labels, positions in self.batches:  # [B,3,H,W] float, [B] int64, [B] int64 | None
            loss, hits = self._loss(images, labels, positions)
            if not math.isfinite(loss.item()):
                raise TrainingDiverged(
                    f"training loss is {loss.item()} at epoch {epoch + 1}, step {stats.steps + 1} (lr={self.s.lr:g})"
                )
            self._update(loss)
            stats.steps += 1
            total += loss.item() * labels.numel()
            count += labels.numel()
            correct += hits
        return total, count, correct

    def _loss(
        self, images: torch.Tensor, labels: torch.Tensor, positions: torch.Tensor | None
    ) -> tuple[torch.Tensor, int]:
        """The batch's loss and, for cross-entropy, its correct top-1 count.

        Forward passes run under the precision's autocast; the descriptors are cast to
        float32 before any loss.
        """
        s = self.s
        if self.memory is not None:
            images = images.contiguous(memory_format=self.memory)  # [B, 3, H, W], stored NHWC
        with autocast(self.dev, self.prec):
            desc = self.model(images)  # [B, D], unit norm
        desc = desc.float()
        hits = 0
        if s.metric:
            pos, neg = pair_masks(labels, positions, tolerance=self.tolerance, positive_radius=s.positive_radius or 0)
            alpha, beta, base, epsilon = s.ms
            loss, _ = multi_similarity_loss(desc, pos, neg, alpha=alpha, beta=beta, base=base, epsilon=epsilon)
        else:
            with autocast(self.dev, self.prec):
                logits = self.model.classifier(desc)  # [B, num_places]
            logits = logits.float()
            loss = F.cross_entropy(logits, labels)
            hits = int((logits.argmax(1) == labels).sum())
        if s.teacher is not None and s.distill_weight > 0:
            with torch.no_grad(), autocast(self.dev, self.prec):
                t_desc = s.teacher(images)  # [B, D_teacher], unit norm
            loss = loss + s.distill_weight * similarity_distillation_loss(desc, t_desc.float())
        return loss, hits

    def _update(self, loss: torch.Tensor) -> None:
        """One optimiser step on ``loss``, then the LR schedule and the weight average."""
        self.opt.zero_grad(set_to_none=True)
        if self.scaler is None:
            loss.backward()
            self.opt.step()
        else:  # float16: scale the loss so small gradients do not underflow
            self.scaler.scale(loss).backward()
            self.scaler.step(self.opt)
            self.scaler.update()
        self.sched.step()
        if self.averager is not None:
            self.averager.update(self.model)

    def scored(self, fn: Callable[[nn.Module], float]) -> float:
        """fn(model) in eval mode with the EMA weights in place, then the raw weights back."""
        model, averager = self.model, self.averager
        raw = {k: v.detach().clone() for k, v in model.state_dict().items()} if averager else None
        if averager is not None:
            averager.copy_to(model)
        model.eval()
        try:
            return float(fn(model))
        finally:
            if raw is not None:
                model.load_state_dict(raw)

    def finish(self) -> None:
        """Leave the model as it is to be evaluated: the EMA weights when kept, in eval mode."""
        if self.averager is not None:
            self.averager.copy_to(self.model)
        if self.memory is not None:  # what is evaluated, packed or saved is laid out as always
            self.model.to(memory_format=torch.contiguous_format)
        self.model.eval()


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
    channels_last: bool = False,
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
    ``channels_last``: train in the NHWC memory layout (faster on CPUs, the same model
    up to float rounding); the model is handed back in the usual layout.
    """
    # the first statement: locals() holds exactly the arguments, picked by name
    settings = Settings.of(locals())
    settings.check(model)
    start, stop = epoch_range(int(epochs), stop_epoch, resume)
    recipe = settings.recipe()
    if resume is not None:
        check_recipe(resume.recipe, recipe)
    loop = _Loop(model, train, settings, device, precision)
    stats = TrainStats(epochs=0, steps=0, seconds=0.0)
    if resume is not None:
        loop.restore(resume)
        stats = TrainStats(**resume.stats)
    seconds_before = stats.seconds
    t0 = time.perf_counter()
    for epoch in range(start, stop):
        loop.run_epoch(epoch, stats)
        if epoch_hook is not None:
            stats.epoch_scores.append(loop.scored(lambda m: epoch_hook(epoch + 1, m)))  # noqa: B023  (called at once)
    stats.seconds = seconds_before + (time.perf_counter() - t0)
    if stop_epoch is not None or resume is not None:  # before the EMA replaces the raw weights
        stats.checkpoint = loop.checkpoint(stop, recipe, stats)
    loop.finish()
    return stats
