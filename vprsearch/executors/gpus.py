"""Which GPU each worker gets: pure functions, no torch.

With ``N`` visible GPUs and a CUDA run, worker ``i`` (0-based) gets GPU ``i mod N``
as its own ``CUDA_VISIBLE_DEVICES``, set before its interpreter starts (so before
torch can initialise CUDA there); inside the worker that GPU is ``cuda:0``. Round
robin spreads fewer workers than slots over every GPU first. At most
``trials_per_gpu`` workers share one GPU, so ``workers <= N * trials_per_gpu``
(default 1: never two trials on one GPU).

The GPUs are named as the driver sees them: the entries of its own
``CUDA_VISIBLE_DEVICES`` when set (indices, ``GPU-<uuid>`` or ``MIG-<uuid>``), else
``0 .. N-1``, so a driver restricted to GPUs 2 and 3 pins its workers to 2 and 3.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import VprsearchError

__all__ = ["GpuPlanError", "gpu_for_worker", "visible_gpu_ids", "worker_gpus"]


class GpuPlanError(ValueError, VprsearchError):
    """More workers than GPU slots, or no GPU to pin to (one-line message)."""


def visible_gpu_ids(count: int, cuda_visible_devices: str | None) -> list[str]:
    """The ``count`` GPUs a process sees, named as ``CUDA_VISIBLE_DEVICES`` entries.

    ``cuda_visible_devices``: that process's variable (None: unset, every GPU is
    visible, named by index). CUDA stops at the first invalid entry, which
    ``count`` (torch's device count) already reflects, so only the first ``count``
    entries are kept.
    """
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    if cuda_visible_devices is None:
        return [str(i) for i in range(count)]
    entries = [e.strip() for e in cuda_visible_devices.split(",") if e.strip()]
    return entries[:count]


def gpu_for_worker(index: int, gpus: Sequence[str]) -> str:
    """The ``CUDA_VISIBLE_DEVICES`` of worker ``index`` (0-based): round robin over ``gpus``."""
    if not gpus:
        raise GpuPlanError("no GPU to pin a worker to")
    if index < 0:
        raise ValueError(f"worker index must be >= 0, got {index}")
    return gpus[index % len(gpus)]


def worker_gpus(workers: int, gpus: Sequence[str], trials_per_gpu: int = 1) -> list[str]:
    """``CUDA_VISIBLE_DEVICES`` of each of ``workers`` workers (see the module docstring).

    :class:`GpuPlanError` when ``workers > len(gpus) * trials_per_gpu``.
    """
    if not (isinstance(trials_per_gpu, int) and trials_per_gpu >= 1):
        raise GpuPlanError(f"trials per GPU must be an integer >= 1, got {trials_per_gpu!r}")
    if not gpus:
        raise GpuPlanError("no visible GPU to pin the workers to")
    slots = len(gpus) * trials_per_gpu
    if workers > slots:
        raise GpuPlanError(
            f"--workers {workers} on CUDA: {len(gpus)} visible GPU(s) x --trials-per-gpu "
            f"{trials_per_gpu} = {slots} trial(s) at once; lower --workers to {slots} or raise "
            f"--trials-per-gpu to share a GPU"
        )
    return [gpu_for_worker(i, gpus) for i in range(workers)]
