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

:func:`plan_devices` is the driver's side: it checks a run's device settings on this
machine before anything is written and, for a CUDA run with several workers, gives
each worker its own GPU (:mod:`vprsearch.executors.gpus`).
"""

from __future__ import annotations

import os
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from typing import Any

import torch

from .errors import VprsearchError
from .executors.gpus import GpuPlanError, visible_gpu_ids, worker_gpus

__all__ = [
    "DETERMINISTIC_CUBLAS",
    "DEVICES",
    "PRECISIONS",
    "DeviceError",
    "DevicePlan",
    "autocast",
    "check_precision",
    "device_name",
    "gpu_slots",
    "grad_scaler",
    "plan_devices",
    "resolve_device",
    "visible_cuda_ids",
]

DEVICES = ("auto", "cpu", "cuda", "cuda:N", "mps")
PRECISIONS = ("32", "bf16", "16-mixed")
# cuBLAS needs a fixed workspace for deterministic matmuls (CUDA >= 10.2), read when
# cuBLAS starts: set in a worker's environment before its interpreter starts
DETERMINISTIC_CUBLAS = {"CUBLAS_WORKSPACE_CONFIG": ":4096:8"}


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
            raise DeviceError(
                "device 'mps': this torch build or machine has no Apple GPU; "
                f"allowed here: {', '.join(available_devices())}"
            )
        return torch.device("mps")
    if s == "cuda" or s.startswith("cuda:"):
        index = 0
        if s != "cuda":
            tail = s.split(":", 1)[1]
            if not tail.isdigit():
                raise DeviceError(f"device {spec!r}: the GPU index must be an integer, e.g. cuda:0")
            index = int(tail)
        if not torch.cuda.is_available():
            raise DeviceError(
                f"device {spec!r}: no CUDA GPU is visible (torch {torch.__version__}, "
                f"CUDA build: {torch.version.cuda or 'none'}); allowed here: "
                f"{', '.join(available_devices())}"
            )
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
            raise DeviceError(
                f"precision 'bf16': {torch.cuda.get_device_name(device)} has no bfloat16; use 16-mixed or 32"
            )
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
    """A readable name for the leaderboard: ``cpu``, ``cuda:0 (NVIDIA H100 ...)``, and
    for a worker pinned to one GPU ``cuda:0 (NVIDIA H100 ..., CUDA_VISIBLE_DEVICES=1)``."""
    if device.type == "cuda":
        pinned = os.environ.get("CUDA_VISIBLE_DEVICES")
        where = "" if pinned is None else f", CUDA_VISIBLE_DEVICES={pinned}"
        return f"{device} ({torch.cuda.get_device_name(device)}{where})"
    return str(device)


def visible_cuda_ids() -> list[str]:
    """The GPUs this process sees, as ``CUDA_VISIBLE_DEVICES`` entries ([] without CUDA)."""
    if not torch.cuda.is_available():
        return []
    return visible_gpu_ids(torch.cuda.device_count(), os.environ.get("CUDA_VISIBLE_DEVICES"))


@dataclass(frozen=True)
class DevicePlan:
    """A run's device settings, checked on the driver's machine, and each worker's GPU.

    ``device``: the setting every trial gets (``auto``, ``cpu``, ``cuda``, ``cuda:N``,
    ``mps``); ``resolved``: what it is here (``cpu``, ``cuda``, ``mps``, or ``remote``
    for an existing Dask scheduler, whose workers resolve it themselves);
    ``worker_gpus``: each worker's ``CUDA_VISIBLE_DEVICES`` (None: not pinned);
    ``gpu_resource``: Dask tasks ask for ``resources={"GPU": 1}``.
    """

    device: str
    resolved: str
    precision: str
    deterministic: bool
    trials_per_gpu: int = 1
    worker_gpus: tuple[str, ...] | None = None
    gpu_resource: bool = False

    def worker_env(self) -> list[dict[str, str]] | None:
        """Each worker's extra environment (its GPU; cuBLAS's workspace when deterministic)."""
        extra = DETERMINISTIC_CUBLAS if self.deterministic and self.resolved in ("cuda", "remote") else {}
        if self.worker_gpus is None:
            return None
        return [{"CUDA_VISIBLE_DEVICES": g, **extra} for g in self.worker_gpus]

    def task_settings(self) -> dict[str, Any]:
        """What each task carries (``vprsearch.runtime``)."""
        return {"device": self.device, "precision": self.precision, "deterministic": self.deterministic}

    def to_dict(self) -> dict[str, Any]:
        """JSON for the journal's meta and the leaderboard's run block."""
        return {
            "device": self.device,
            "resolved": self.resolved,
            "precision": self.precision,
            "deterministic": self.deterministic,
            "trials_per_gpu": self.trials_per_gpu,
            "worker_gpus": None if self.worker_gpus is None else list(self.worker_gpus),
        }


def gpu_slots(device: str | None, trials_per_gpu: int = 1) -> int | None:
    """How many trials may run at once on this machine's GPUs for a ``device`` setting
    (visible GPUs x ``trials_per_gpu``; ``cuda:N``: ``trials_per_gpu``), None off CUDA."""
    spec = "auto" if device is None else str(device).strip().lower()
    if not (spec in ("auto", "cuda") or spec.startswith("cuda:")) or not torch.cuda.is_available():
        return None
    if spec.startswith("cuda:"):
        return trials_per_gpu
    return len(visible_cuda_ids()) * trials_per_gpu


def _check_spec(spec: str) -> str:
    """A device setting's form, without looking at this machine (an existing Dask cluster's)."""
    if spec in ("auto", "cpu", "mps", "cuda"):
        return spec
    if spec.startswith("cuda:"):
        if not spec.split(":", 1)[1].isdigit():
            raise DeviceError(f"device {spec!r}: the GPU index must be an integer, e.g. cuda:0")
        return spec
    raise DeviceError(f"device {spec!r}: unknown; allowed: {', '.join(DEVICES)}")


def plan_devices(
    device: str | None = None,
    precision: str | int | None = None,
    deterministic: bool | None = None,
    *,
    executor: str = "serial",
    workers: int = 1,
    trials_per_gpu: int = 1,
    remote: bool = False,
) -> DevicePlan:
    """Check a run's device settings on this machine and pin its workers to GPUs.

    ``device`` (default ``auto``), ``precision`` (default ``32``): refused in one line
    (:class:`DeviceError`) where this machine cannot give them: CUDA without a GPU,
    ``cuda:3`` on a one-GPU machine, ``bf16`` where unsupported, ``16-mixed`` off
    CUDA. A CUDA run (``cuda``, or ``auto`` with a GPU here) on the ``process`` or a
    private ``dask`` executor gets one GPU per worker (:func:`~vprsearch.executors.gpus.worker_gpus`;
    :class:`~vprsearch.executors.gpus.GpuPlanError` when ``workers`` exceeds
    GPUs x ``trials_per_gpu``); ``cuda:N`` keeps every worker on GPU N, so at most
    ``trials_per_gpu`` workers. ``remote`` (an existing Dask scheduler): only the
    names are checked here, the workers resolve the device; CUDA tasks ask for a
    ``GPU`` resource. ``auto`` is resolved without creating a CUDA context here.
    """
    if not (isinstance(trials_per_gpu, int) and not isinstance(trials_per_gpu, bool) and trials_per_gpu >= 1):
        raise GpuPlanError(f"--trials-per-gpu must be an integer >= 1, got {trials_per_gpu!r}")
    spec = _check_spec("auto" if device is None else str(device).strip().lower())
    det = bool(deterministic)
    if remote:
        p = str("32" if precision is None else precision).strip().lower()
        if p not in PRECISIONS:
            raise DeviceError(f"precision {precision!r}: unknown; allowed: {', '.join(PRECISIONS)}")
        cuda = spec.startswith("cuda")
        if p == "16-mixed" and spec in ("cpu", "mps"):
            raise DeviceError(f"precision '16-mixed' needs a CUDA device, not {spec}; use bf16 or 32")
        return DevicePlan(spec, "remote", p, det, trials_per_gpu, None, cuda)
    if spec == "auto" and torch.cuda.is_available():
        dev = torch.device("cuda", 0)  # not resolve_device: current_device() would start CUDA here
    else:
        dev = resolve_device(spec)
    p = check_precision("32" if precision is None else precision, dev)
    gpus = None
    if dev.type == "cuda" and executor != "serial":
        if spec.startswith("cuda:"):
            if workers > trials_per_gpu:
                raise GpuPlanError(
                    f"--workers {workers} on device {spec} (one GPU): at most "
                    f"--trials-per-gpu {trials_per_gpu} worker(s); lower --workers "
                    f"or give --device cuda to use every visible GPU"
                )
        else:
            gpus = tuple(worker_gpus(workers, visible_cuda_ids(), trials_per_gpu))
    return DevicePlan(
        spec, dev.type, p, det, trials_per_gpu, gpus, gpu_resource=executor == "dask" and gpus is not None
    )
