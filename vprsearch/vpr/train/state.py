"""What a training call leaves behind: its figures (:class:`TrainStats`) and, for a rung,
the state to continue from (:class:`TrainCheckpoint`).

Stopping and resuming (multi-fidelity rungs): ``epochs`` always defines the schedule
(the LR warm-up and cosine, the ``two_stage`` switch at ``floor(two_stage * epochs)``);
``stop_epoch`` ends the call after that many epochs and ``resume`` (a
:class:`TrainCheckpoint`) continues from one, so epochs [0, a) then [a, b) of the same
``epochs`` equal [0, b) in one call, bit-identical on the CPU. A checkpoint holds the
raw weights, the optimiser, LR scheduler and grad-scaler states, the batch /
augmentation generator's state, the global torch RNG state, the EMA average and the
TrainStats so far; :func:`save_checkpoint` / :func:`load_checkpoint` write and read it
(``torch.save``, read back with ``weights_only=True``, written atomically).

The training loop itself is :func:`vprsearch.vpr.train.loop.train_model`; this module knows only
the records and the checks of a resumed call's range and settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ...fileio import atomic_path

__all__ = [
    "TrainStats",
    "TrainCheckpoint",
    "save_checkpoint",
    "load_checkpoint",
    "to_cpu",
    "epoch_range",
    "check_recipe",
]


@dataclass
class TrainStats:
    """The figures of one :func:`~vprsearch.vpr.train.loop.train_model` call (cumulative over a resumed schedule)."""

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


def to_cpu(obj: Any) -> Any:
    """A deep copy of nested dicts / lists / tuples with every tensor detached on the CPU."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().to("cpu", copy=True)
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_cpu(v) for v in obj)
    return obj


def epoch_range(epochs: int, stop_epoch: int | None, resume: TrainCheckpoint | None) -> tuple[int, int]:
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


def check_recipe(saved: dict[str, Any], now: dict[str, Any]) -> None:
    """ValueError naming every training setting that differs from the checkpoint's."""
    diff = [
        f"{k}={saved.get(k)!r} in the checkpoint, {now.get(k)!r} now"
        for k in sorted(set(saved) | set(now))
        if saved.get(k) != now.get(k)
    ]
    if diff:
        raise ValueError("resume: the training settings differ from the checkpoint's: " + "; ".join(diff))
