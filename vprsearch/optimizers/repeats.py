"""Which asked points decode to a configuration asked before (a free repeat).

On a discrete (snapped) space many unit-cube points decode to one configuration;
the study answers a repeat from its first trial without an evaluation and hands
the ask back (:meth:`vprsearch.study.loop.PlainLoop._finish_repeat`). An optimizer
that keeps proposing configurations it has seen would spend asks without
evaluations until the study's cap ends it; :class:`RepeatWatch` lets an
optimizer notice that on its own — ``streak`` consecutive asks that were all
repeats — and do something about it (nlopt restarts, the Optuna adapter draws a
random unseen configuration).

The key is the decoded parameter dict as JSON (with ``repr`` for what JSON cannot
write): two points are one configuration exactly when they decode to equal
values, as the study's de-duplication sees them. On a continuous space every
point is new, so nothing here changes an optimizer's behaviour there.
"""

from __future__ import annotations

import json

import numpy as np

from ..space import Space

__all__ = ["RepeatWatch", "config_of", "draw_unseen"]


def config_of(space: Space, x: np.ndarray | list[float]) -> str:
    """The configuration key of unit-cube point ``x`` (clipped into [0, 1], as asked)."""
    u = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return json.dumps(space.decode(u), default=repr)


class RepeatWatch:
    """The configurations asked so far and the current run of consecutive repeats."""

    def __init__(self, space: Space):
        self.space = space
        self.seen: set[str] = set()
        self.streak = 0  # consecutive asks, up to the last, that were repeats

    def is_new(self, x: np.ndarray | list[float]) -> bool:
        """Whether ``x`` decodes to a configuration not asked before (does not record it)."""
        return config_of(self.space, x) not in self.seen

    def add(self, x: np.ndarray | list[float]) -> bool:
        """Record an ask of ``x``; True if its configuration is new."""
        key = config_of(self.space, x)
        new = key not in self.seen
        self.seen.add(key)
        self.streak = 0 if new else self.streak + 1
        return new

    def reset(self) -> None:
        self.seen.clear()
        self.streak = 0


def draw_unseen(watch: RepeatWatch, rng: np.random.Generator, dim: int, tries: int = 64) -> np.ndarray:
    """A uniform point of [0, 1]^dim whose configuration is new, if one of ``tries`` draws is.

    Rejection sampling from ``rng`` (the last draw is returned when all are seen, e.g.
    once the space is exhausted): the point is uniform over the unseen part of the cube.
    """
    x = rng.random(dim)
    for _ in range(tries - 1):
        if watch.is_new(x):
            return x
        x = rng.random(dim)
    return x
