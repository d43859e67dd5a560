"""The study's device settings: checked before the run folder exists, carried by each task.

``Study(device=, precision=, deterministic=, trials_per_gpu=)`` (``vprsearch run
--device ... --precision ... --deterministic --trials-per-gpu K``) are runtime
settings like ``threads_per_worker``: they are not part of the space (its
fingerprint stays the same, so a run can be resumed on another machine with other
settings); they travel with each task as ``task["runtime"]``
(:mod:`vprsearch.runtime`) and win over the space's own ``device``/``precision``/
``deterministic`` in ``fixed:``. The run's settings are recorded in the journal's
meta (``runtime``) and the leaderboard's run block; each trial's metrics record the
device and precision it actually used.

Torch is imported (through :mod:`vprsearch.device`) only when a device setting is
given here or in the space, or when a parallel model run on a machine that shows
NVIDIA GPUs would otherwise put every worker on ``cuda:0`` (:func:`_default_spread`:
one worker per GPU instead); any other run without settings is exactly as before.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

from ..runtime import RUNTIME_KEYS

if TYPE_CHECKING:
    from ..device import DevicePlan
    from ..space.core import Space

__all__ = ["default_gpu_workers", "plan_study_devices", "task_runtime"]


def plan_study_devices(
    space: Space,
    *,
    executor: str,
    workers: int,
    scheduler: str | None,
    device: str | None = None,
    precision: str | int | None = None,
    deterministic: bool | None = None,
    trials_per_gpu: int = 1,
) -> DevicePlan | None:
    """The run's :class:`~vprsearch.device.DevicePlan`, or None when nothing is set.

    The settings given win over the space's ``fixed:`` ones. Raises (one line)
    :class:`~vprsearch.device.DeviceError` or
    :class:`~vprsearch.executors.gpus.GpuPlanError`, both ValueErrors.
    """
    settings = _settings(space, device, precision, deterministic)
    if settings is None and trials_per_gpu == 1:
        spread = _default_spread(space, executor, workers, scheduler)
        if spread is None:
            return None
        trials_per_gpu = spread
    settings = settings or dict.fromkeys(RUNTIME_KEYS)
    from ..device import plan_devices

    return plan_devices(
        settings["device"],
        settings["precision"],
        settings["deterministic"],
        executor=executor,
        workers=workers,
        trials_per_gpu=trials_per_gpu,
        remote=executor == "dask" and scheduler is not None,
    )


def _default_spread(space: Space, executor: str, workers: int, scheduler: str | None) -> int | None:
    """Trials per GPU when a parallel model run names no device on a machine with GPUs.

    ``auto`` alone would put every worker on ``cuda:0``; like Ray Tune or Syne Tune, the
    run then gets one worker per GPU instead, round robin, ``ceil(workers / GPUs)`` on
    each (so no run that used to start is refused). None (nothing set, as before) for
    a serial run, one worker, an existing Dask scheduler's workers, a function space,
    or fewer than two GPUs; torch is imported only when this machine shows NVIDIA GPUs.
    """
    if executor == "serial" or workers < 2 or scheduler is not None or "model" not in space.objective:
        return None
    if not nvidia_gpus_present():
        return None
    from ..device import visible_cuda_ids

    gpus = len(visible_cuda_ids())
    return None if gpus < 2 else -(-workers // gpus)


def nvidia_gpus_present() -> bool:
    """Whether this machine shows NVIDIA GPUs, without importing torch: a non-empty
    ``CUDA_VISIBLE_DEVICES`` (not ``-1``), else the driver's ``/proc/driver/nvidia/gpus``."""
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    if visible is not None:
        return bool(visible.strip()) and not visible.strip().startswith("-1")
    try:
        return any(os.scandir("/proc/driver/nvidia/gpus"))
    except OSError:
        return False


def _settings(space: Space, device: Any, precision: Any, deterministic: Any) -> dict | None:
    """The run's device settings, the given ones over the space's ``fixed:``; None if none."""
    fixed = dict(getattr(space, "fixed", None) or {})
    given = {"device": device, "precision": precision, "deterministic": deterministic}
    settings = {k: given[k] if given[k] is not None else fixed.get(k) for k in RUNTIME_KEYS}
    return None if all(v is None for v in settings.values()) else settings


def default_gpu_workers(space: Space, flags: dict[str, Any], default: int) -> int:
    """Workers when ``--workers`` is not given: on a CUDA run one per GPU slot (GPUs x
    trials per GPU) instead of one per core; ``default`` otherwise (nothing set: as before)."""
    settings = _settings(space, flags.get("device"), flags.get("precision"), flags.get("deterministic"))
    trials_per_gpu = flags.get("trials_per_gpu") or 1
    if settings is None and trials_per_gpu == 1:
        return default
    from ..device import gpu_slots

    slots = gpu_slots((settings or {}).get("device"), trials_per_gpu)
    return default if slots is None else max(1, min(default, slots))


def task_runtime(plan: DevicePlan | None, device: Any, precision: Any, deterministic: Any) -> dict[str, Any] | None:
    """What each task carries: the settings given to the study, as the plan checked them
    (those left to the space's ``fixed:`` the objective reads itself)."""
    if plan is None:
        return None
    checked = plan.task_settings()
    out = {
        k: checked[k]
        for k, v in (("device", device), ("precision", precision), ("deterministic", deterministic))
        if v is not None
    }
    return out or None
