"""Where a trial's tensors live and in which precision it trains.

``device``: ``auto`` (CUDA when present, else Apple ``mps`` when torch has it, else the
CPU), ``cpu``, ``cuda``, ``cuda:N`` or ``mps``. ``precision``:

* ``32``: float32 everywhere (the default; CPU results are exactly those of a run
  without these settings);
* ``bf16``: forward passes under ``torch.autocast(dtype=bfloat16)``; parameters,
  optimiser state and the loss stay float32, so no gradient scaling is needed. The
  binarizers stay exact: the sign of a bfloat16 value is the sign of the float32 one,
  and a binary convolution of +-1 inputs and +-1 weights sums integers, which bfloat16
  holds exactly up to 256 in magnitude (``tests/test_device.py`` checks the codes);
* ``16-mixed``: float16 autocast with a gradient scaler (CUDA only: float16 autocast
  on a CPU is slow and has no scaler worth the name).

Every bad value is a one-line :class:`DeviceError` naming it and what is allowed.
"""
from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext

import torch

from .errors import VprsearchError

__all__ = [
    "DEVICES",
    "PRECISIONS",
    "DeviceError",
    "autocast",
    "check_precision",
    "device_name",
    "grad_scaler",
    "resolve_device",
]

DEVICES = ("auto", "cpu", "cuda", "cuda:N", "mps")
PRECISIONS = ("32", "bf16", "16-mixed")


class DeviceError(ValueError, VprsearchError):
    """A device or precision this machine cannot give."""


def _mps_available() -> bool:
    mps = getattr(torch.backends, "mps", None)
    return bool(mps is not None and mps.is_available())


def resolve_device(spec: str | torch.device | None = "auto") -> torch.device:
    """The ``torch.device`` of a ``device`` setting, checked against this machine."""
    if isinstance(spec, torch.device):
        spec = str(spec)
    s = "auto" if spec is None else str(spec).strip().lower()
    if s == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda", torch.cuda.current_device())
        return torch.device("mps") if _mps_available() else torch.device("cpu")
    if s == "cpu":
        return torch.device("cpu")
    if s == "mps":
        if not _mps_available():
            raise DeviceError("device 'mps': this torch build or machine has no Apple GPU; "
                              f"allowed here: {', '.join(available_devices())}")
        return torch.device("mps")
    if s == "cuda" or s.startswith("cuda:"):
        index = 0
        if s != "cuda":
            tail = s.split(":", 1)[1]
            if not tail.isdigit():
                raise DeviceError(f"device {spec!r}: the GPU index must be an integer, e.g. cuda:0")
            index = int(tail)
        if not torch.cuda.is_available():
            raise DeviceError(f"device {spec!r}: no CUDA GPU is visible (torch {torch.__version__}, "
                              f"CUDA build: {torch.version.cuda or 'none'}); allowed here: "
                              f"{', '.join(available_devices())}")
        n = torch.cuda.device_count()
        if index >= n:
            raise DeviceError(f"device {spec!r}: this machine has {n} visible GPU(s), cuda:0..cuda:{n - 1}")
        return torch.device("cuda", index)
    raise DeviceError(f"device {spec!r}: unknown; allowed: {', '.join(DEVICES)}")


def available_devices() -> list[str]:
    """The device settings this machine accepts."""
    out = ["auto", "cpu"]
    if torch.cuda.is_available():
        out += ["cuda"] + [f"cuda:{i}" for i in range(torch.cuda.device_count())]
    if _mps_available():
        out.append("mps")
    return out


def check_precision(precision: str | int, device: torch.device) -> str:
    """The precision setting as a string, refused where ``device`` cannot run it."""
    p = str(precision).strip().lower()
    if p not in PRECISIONS:
        raise DeviceError(f"precision {precision!r}: unknown; allowed: {', '.join(PRECISIONS)}")
    if p == "16-mixed" and device.type != "cuda":
        raise DeviceError(f"precision '16-mixed' needs a CUDA device, not {device}; use bf16 or 32")
    if p == "bf16":
        if device.type == "cuda" and not torch.cuda.is_bf16_supported():
            raise DeviceError(f"precision 'bf16': {torch.cuda.get_device_name(device)} has no "
                              "bfloat16; use 16-mixed or 32")
        if device.type == "mps":
            raise DeviceError("precision 'bf16' is not supported on mps by this vprsearch; use 32")
    return p


def autocast(device: torch.device, precision: str) -> AbstractContextManager:
    """The autocast context of a precision (a no-op for ``32``)."""
    if precision == "32":
        return nullcontext()
    dtype = torch.bfloat16 if precision == "bf16" else torch.float16
    return torch.autocast(device_type=device.type, dtype=dtype)


def grad_scaler(device: torch.device, precision: str) -> torch.amp.GradScaler | None:
    """A gradient scaler for float16 training (``16-mixed``), else None."""
    return torch.amp.GradScaler(device.type) if precision == "16-mixed" else None


def device_name(device: torch.device) -> str:
    """A readable name for the leaderboard: ``cpu`` or ``cuda:0 (NVIDIA H100 ...)``."""
    if device.type == "cuda":
        return f"{device} ({torch.cuda.get_device_name(device)})"
    return str(device)
