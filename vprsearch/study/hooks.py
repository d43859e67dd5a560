"""End-of-run hooks: what runs after a run's final leaderboard, registered by name.

The study calls the hooks it was given (``Study(finish_hooks=[...])``, and ``"plot"``
with ``plots=True``) with the final leaderboard and the run folder; the study itself
knows no plotting: the package's top registers ``"plot"`` (``vprsearch/__init__.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

__all__ = ["FINISH_HOOKS", "FinishHook", "register_finish_hook"]

FinishHook = Callable[[dict, Path], None]
# name -> hook(leaderboard dict, run folder), run after a run's final leaderboard; the
# top package registers "plot" (vprsearch/__init__.py), so the study imports no plotting
FINISH_HOOKS: dict[str, FinishHook] = {}


def register_finish_hook(name: str, hook: FinishHook) -> FinishHook:
    """Register ``hook(board, run_dir)`` under ``name`` for :class:`~vprsearch.study.Study`'s
    ``finish_hooks`` (a later registration under the same name replaces it)."""
    if not callable(hook):
        raise TypeError(f"finish hook {name!r} must be callable, got {hook!r}")
    FINISH_HOOKS[name] = hook
    return hook
