"""``vprsearch train``: train and evaluate one configuration into a run folder.

``vprsearch train --space S --set lr=0.003 --set code=bits ...`` pins every parameter the
space searches and runs that configuration as a one-trial run (``vprsearch run`` does the
same when ``--set`` pins everything): the same checks before anything is written, the
same run folder (journal, ``leaderboard.json``, the trial's packed model, the test-split
figures of the best trial), so ``leaderboard``, ``export``, ``evaluate`` and ``--resume``
work on it as on any run. A parameter left unpinned is refused by name: a configuration
to retrain is a whole one (the best of a run, one from a paper).
"""

from __future__ import annotations

import argparse

from .common import UsageError, parse_assignments

__all__ = ["train_args"]


def _unpinned(space_path: str, sets: dict) -> list[str]:
    """The space's searched parameters that ``--set`` leaves open (the file checked first)."""
    from ..space.core import Space
    from ..space.file import SpaceError

    try:
        space = Space.from_yaml(space_path)
    except SpaceError as e:
        raise UsageError(str(e)) from None
    return [p.name for p in space.params if p.name not in sets]


def train_args(args: argparse.Namespace) -> argparse.Namespace:
    """``vprsearch train``'s flags checked (every parameter pinned) and turned into those of the
    one-trial ``vprsearch run`` (no optimizer, budget or fidelity flags: the run chooses them)."""
    if args.resume is None:
        if not args.space:
            raise UsageError("give --space FILE with --set for every parameter it searches (or --resume RUN_DIR)")
        missing = _unpinned(args.space, parse_assignments(args.set, "--set"))
        if missing:
            given = " ".join(f"--set {name}=VALUE" for name in missing)
            raise UsageError(
                f"vprsearch train trains one configuration: {args.space} also searches {missing}; "
                f"give {given} (or search them with vprsearch run)"
            )
    for name in ("optimizer", "budget", "fidelity", "min_epochs", "max_epochs", "eta"):
        setattr(args, name, None)
    args.opt = []
    return args
