"""The rules of a run folder that hold before a study opens it: what it is, and whether
a resume may go on.

:func:`run_space` rebuilds the space a run started with, from its journal's meta;
:func:`check_resume` (the one resume check) refuses a changed space, optimizer or seed,
or a lower budget; :func:`same_run` tells whether a folder already holds this very run
(so the same command twice resumes). Also the run folder's small conventions: the
lock file's name, the default folder of a run, ``--keep-models``.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

from ..space.core import Space
from .trial import StudyError

__all__ = ["LOCK_FILE", "ResumeMismatch", "check_resume", "default_run_dir", "parse_keep", "run_space", "same_run"]

LOCK_FILE = "driver.lock"


def run_space(run_dir: str | Path, meta: dict[str, Any]) -> Space:
    """The space a run started with, parameter order included, from its journal ``meta``.

    Journals keep the order in ``param_order``. Older ones stored the space with
    sorted keys; there ``space.yaml`` (written in the run's own order) gives it.
    Raises :class:`StudyError` when the order cannot be recovered.
    """
    run_dir = Path(run_dir)
    try:
        space = Space.from_dict(meta["space"], source=str(run_dir / "space.yaml"))
        order = meta.get("param_order")
        if order is None:
            import yaml  # a journal from before param_order: space.yaml has the order

            order = list(yaml.safe_load((run_dir / "space.yaml").read_text())["params"])
        return space.reordered(order)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise StudyError(
            f"cannot resume {run_dir}: the space it started with cannot be "
            f"recovered from its journal ({type(e).__name__}: {e})"
        ) from None


def default_run_dir(space: Space, optimizer: str, seed: int, root: str | Path = "runs") -> Path:
    """``runs/<space>-<optimizer>-s<seed>-<YYYYmmdd-HHMMSS>``."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path(root) / f"{space.name}-{optimizer.replace(':', '_')}-s{seed}-{stamp}"


def parse_keep(v: str | int) -> int | None:
    """``all`` -> None (keep every model), ``none`` -> 0, ``best`` -> 1, N -> N."""
    if v == "all":
        return None
    if v == "none":
        return 0
    if v == "best":
        return 1
    try:
        n = int(v)
    except (TypeError, ValueError):
        raise ValueError(f"keep_models must be best, all, none or a count, got {v!r}") from None
    if n < 0:
        raise ValueError(f"keep_models must be >= 0, got {n}")
    return n


class ResumeMismatch(StudyError):
    """A resume that would change the run. ``key`` names what differs (``space``,
    ``optimizer``, ``seed`` or ``budget``); ``saved`` is the run's value, ``given`` the
    resume's, so a caller (the CLI) can word the refusal in its own terms."""

    def __init__(self, message: str, key: str, saved: Any, given: Any) -> None:
        super().__init__(message)
        self.key, self.saved, self.given = key, saved, given


def check_resume(
    run_dir: Path,
    meta: dict[str, Any],
    space: Space,
    optimizer: str,
    seed: int,
    budget: int,
    *,
    saved: Space | None = None,
) -> None:
    """Refuse a resume that would change the run: its space, optimizer or seed, or a lower budget.

    ``meta``: the journal's, read before anything is written; ``saved``: the run's space
    when the caller has it already (else read with :func:`run_space`). Raises
    :class:`ResumeMismatch` (a :class:`StudyError`), or :class:`StudyError` when the
    run's space cannot be recovered.
    """
    saved = run_space(run_dir, meta) if saved is None else saved
    if saved.fingerprint() != space.fingerprint():
        diff = "; ".join(saved.differences(space)[:8])
        raise ResumeMismatch(
            f"cannot resume {run_dir}: the space changed since the run started ({diff})", "space", saved, space
        )
    for k, mine in (("optimizer", optimizer), ("seed", seed)):
        if meta.get(k) != mine:
            raise ResumeMismatch(
                f"cannot resume {run_dir}: it was started with {k}={meta.get(k)!r}, not {mine!r}", k, meta.get(k), mine
            )
    if budget < meta["budget"]:
        raise ResumeMismatch(
            f"cannot resume {run_dir} with budget {budget}: it was "
            f"started with budget {meta['budget']} (a resume can only raise it)",
            "budget",
            meta["budget"],
            budget,
        )


def same_run(
    meta: dict[str, Any], space: Space, optimizer: str, options: dict[str, Any], seed: int, budget: int
) -> bool:
    """Whether a journal's ``meta`` is the run these settings would start (the same
    command given again over an existing run folder carries it on)."""
    return (
        meta.get("fingerprint") == space.fingerprint()
        and meta.get("optimizer") == optimizer
        and meta.get("optimizer_options") == options
        and meta.get("seed") == seed
        and meta.get("budget") == budget
    )
