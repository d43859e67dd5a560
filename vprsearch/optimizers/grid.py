"""``grid`` — full factorial over the space's grid levels, enumerated lazily.

Levels per parameter come from :meth:`Space.grid_levels` (``grid.points`` per float,
log-spaced where ``log: true``; ints and categoricals by value, thinned evenly). The
grid has ``N = prod_j L_j`` points; point number ``k`` (``0 <= k < N``) is read in
mixed radix, the *first* parameter varying slowest (the order of
``itertools.product(*levels)``)::

    k = sum_j i_j * prod_{l > j} L_l,   level index i_j in [0, L_j)

so nothing of size ``N`` is ever built. ``order: shuffled`` visits ``pi(0), pi(1), ...``
where ``pi`` is a seeded pseudo-random permutation of ``[0, N)`` (a keyed Feistel
network on the next even number of bits, cycle-walked into range), also lazy.

Each candidate's unit-cube point is ``space.encode(level_values)``, so decoding gives
exactly the level values.

Non-ok results are ignored: the grid does not adapt, every point is asked once.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..space.core import Space
from .base import (
    Candidate,
    Optimizer,
    OptimizerError,
    Result,
    register_optimizer,
    seed_sequence,
)
from .options import Option, integer, one_of

__all__ = ["GridSearch", "FeistelPermutation"]

_MASK64 = (1 << 64) - 1


def _splitmix64(z: int) -> int:
    """SplitMix64 finaliser (Steele, Lea & Flood 2014): a fast 64-bit mixing function."""
    z = (z + 0x9E3779B97F4A7C15) & _MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


class FeistelPermutation:
    """A seeded bijection of ``[0, n)`` evaluated one index at a time (O(1) memory).

    A balanced Feistel network on ``2h`` bits (``4^h >= n``) with ``rounds`` keyed
    SplitMix64 round functions is a permutation of ``[0, 4^h)``; values ``>= n`` are
    mapped again ("cycle walking", Black & Rogaway 2002) until they fall in ``[0, n)``,
    which keeps it a permutation of ``[0, n)``. Expected walks per index < 4.
    """

    def __init__(self, n: int, seed_seq: np.random.SeedSequence, rounds: int = 6):
        if n < 1:
            raise ValueError(f"permutation size must be >= 1, got {n}")
        self.n = int(n)
        bits = max(1, (self.n - 1).bit_length())
        self.half = (bits + 1) // 2
        self.half_mask = (1 << self.half) - 1
        # rounds keys of 64 bits each, from the seed sequence
        words = seed_seq.generate_state(2 * rounds, dtype=np.uint32)
        self.keys = [(int(words[2 * r]) << 32) | int(words[2 * r + 1]) for r in range(rounds)]

    def _encrypt(self, x: int) -> int:
        left, right = x >> self.half, x & self.half_mask
        for key in self.keys:
            left, right = right, left ^ (_splitmix64(right ^ key) & self.half_mask)
        return (left << self.half) | right

    def __call__(self, i: int) -> int:
        if not 0 <= i < self.n:
            raise IndexError(f"index {i} outside [0, {self.n})")
        x = self._encrypt(i)
        while x >= self.n:
            x = self._encrypt(x)
        return x


@register_optimizer("grid")
class GridSearch(Optimizer):
    """Full factorial grid over ``space.grid_levels()``; lexicographic or shuffled."""

    description = "full factorial grid over the space's levels (lexicographic or shuffled)"
    option_spec = {
        "order": Option(
            "lexicographic",
            "lexicographic (first parameter slowest, like "
            "itertools.product) or shuffled (a seeded permutation of the grid)",
            one_of(("lexicographic", "shuffled")),
        ),
        "order_seed": Option(
            None,
            "seed of the shuffled order (default: the run seed); runs "
            "with other seeds but one order_seed visit the same points, e.g. "
            "to repeat the first N configurations of a table with more "
            "training seeds",
            integer(0, none=True),
        ),
    }
    failure_policy = "non-ok results are ignored: the grid does not adapt, each point is asked once"

    def __init__(self, space: Space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)  # checks the options
        order = self.options["order"]
        order_seed = self.options["order_seed"]
        self.levels = space.grid_levels()
        self.radices = [len(lv) for lv in self.levels]
        self.size = int(np.prod(self.radices, dtype=object))  # exact, may exceed int64
        # a stream of its own (key 1), so the base rng stays untouched
        perm_seed = self.seed if order_seed is None else int(order_seed)
        self._perm = FeistelPermutation(self.size, seed_sequence(perm_seed, 1)) if order == "shuffled" else None
        self.index = 0  # next position in visiting order
        if self.budget is not None and self.budget < self.size:
            warnings.warn(
                f"grid search on space {space.name!r}: the grid has {self.size} points "
                f"(levels per parameter {dict(zip(space.names, self.radices))}) but the "
                f"budget is {self.budget}; only {self.budget} points "
                f"({100 * self.budget / self.size:.3g}%) will be evaluated",
                stacklevel=2,
            )

    def level_indices(self, k: int) -> list[int]:
        """Mixed-radix digits of grid point ``k``, first parameter most significant."""
        digits = []
        for r in reversed(self.radices):
            k, d = divmod(k, r)
            digits.append(d)
        return digits[::-1]

    def point(self, k: int) -> dict[str, Any]:
        """Parameter values of grid point ``k`` (lexicographic numbering)."""
        if not 0 <= k < self.size:
            raise IndexError(f"grid point {k} outside [0, {self.size})")
        return {name: lv[i] for name, lv, i in zip(self.space.names, self.levels, self.level_indices(k))}

    def _ask(self, n: int) -> list[Candidate]:
        out: list[Candidate] = []
        while len(out) < n and self.index < self.size:
            k = self.index if self._perm is None else self._perm(self.index)
            out.append(self._candidate(self.space.encode(self.point(k)), {"grid_index": int(k)}))
            self.index += 1
        return out

    def _tell(self, results: list[Result]) -> None:
        pass  # the grid does not adapt

    def _done(self) -> bool:
        return self.index >= self.size

    def _state(self) -> dict:
        # the permutation is a function of (seed, order), both in the base state
        return {"index": self.index, "size": self.size}

    def _load_state(self, state: dict) -> None:
        if state["size"] != self.size:
            raise OptimizerError(
                f"optimizer 'grid': saved grid has {state['size']} points, this space's grid has {self.size}"
            )
        self.index = int(state["index"])

    def _budget_raised(self, old: int) -> None:
        if self.index >= self.size:
            raise OptimizerError(
                f"optimizer 'grid' cannot use a budget above {old}: every one of its {self.size} points "
                f"has been asked, so it has nothing left to evaluate (raise grid.points for a finer grid)"
            )
