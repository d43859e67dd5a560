"""``random`` and ``sobol`` — the honest baselines.

* ``random``: ``x ~ U([0, 1]^d)`` i.i.d., drawn with the optimizer's ``self.rng``
  (numpy PCG64 seeded from the run seed).
* ``sobol``: scrambled Sobol' points (``scipy.stats.qmc.Sobol(d, scramble=True)``,
  Owen-type scrambling with a seed derived from the run seed). Sobol' balance
  properties hold for the first ``2^m`` points (each of the ``2^m`` equal bins of any
  one coordinate holds one point); with another budget the points are still a good
  low-discrepancy design, only without that exact balance. This is documented, not
  warned about (scipy's own warning is silenced: asks come in any sizes).

Both ignore results (non-ok included): neither adapts.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar

import numpy as np
from scipy.stats import qmc

from ..space.core import Space
from .base import (
    Candidate,
    Optimizer,
    OptimizerError,
    Result,
    register_optimizer,
    seed_sequence,
)
from .options import Option, integer

__all__ = ["RandomSearch", "SobolSearch"]


@register_optimizer("random")
class RandomSearch(Optimizer):
    """Uniform random search on the unit cube."""

    description = "uniform random search on the unit cube"
    option_spec: ClassVar[dict[str, Option]] = {}
    failure_policy = "results are ignored (non-ok included): random search does not adapt"

    # Points are drawn and decoded BLOCK at a time (Space.decode_block, bit for bit
    # Space.decode) and handed out in order: the same points as drawing each ask's
    # rng.random((n, d)), since the generator's doubles come in the same order either
    # way; the state saved is the generator's as of the points handed out (the block's
    # start advanced by their draws), so a resume goes on exactly as before.
    BLOCK = 256

    def __init__(self, space: Space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)
        self._rows: list[tuple[np.ndarray, dict[str, Any]]] = []  # the block's points and decoded params
        self._served = 0  # of them handed out
        self._block_state: Any = None  # the generator's state before the block was drawn

    def _ask(self, n: int) -> list[Candidate]:
        # the base's generator is always a PCG64 (default_rng), which can be wound on (advance)
        out = []
        for i in range(n):
            if self._served == len(self._rows):
                left = n - i if self.budget is None else self.budget - self.n_asked - i
                self._draw(max(n - i, min(self.BLOCK, left)))
            x, params = self._rows[self._served]
            self._served += 1
            out.append(Candidate(x, params, self._next_id, {}))
            self._next_id += 1
        return out

    def _draw(self, m: int) -> None:
        """The next ``m`` points, drawn in one go and decoded as a block (all in [0, 1): finite, unclipped)."""
        self._block_state = self.rng.bit_generator.state
        xs = self.rng.random((m, self.dim))
        self._rows = [(x.copy(), params) for x, params in zip(xs, self.space.decode_block(xs))]
        self._served = 0

    def state_dict(self) -> dict:
        """The base state with the generator's as of the points handed out (:attr:`BLOCK`)."""
        state = super().state_dict()
        if self._served < len(self._rows):
            assert self._block_state is not None
            bg: Any = type(self.rng.bit_generator)()
            bg.state = self._block_state
            bg.advance(self._served * self.dim)  # one 64-bit draw per double
            state["rng"] = bg.state
        return state

    def _load_state(self, state: dict) -> None:
        self._rows, self._served, self._block_state = [], 0, None  # the loaded generator draws the next ones

    def _tell(self, results: list[Result]) -> None:
        pass


@register_optimizer("sobol")
class SobolSearch(Optimizer):
    """Scrambled Sobol' sequence (scipy's QMC); points in sequence order."""

    description = "scrambled Sobol' low-discrepancy sequence (scipy.stats.qmc)"
    option_spec: ClassVar[dict[str, Option]] = {
        "scramble_seed": Option(
            None,
            "seed of the scrambling (default: the run seed); runs with other seeds but "
            "one scramble_seed visit the same points, e.g. to repeat the first N points "
            "of a design with more training seeds",
            integer(0, none=True),
        ),
    }
    failure_policy = "results are ignored (non-ok included): the Sobol' sequence does not adapt"

    def __init__(self, space: Space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)
        if self.dim > qmc.Sobol.MAXDIM:
            raise OptimizerError(
                f"optimizer 'sobol': scipy's Sobol' supports at most "
                f"{qmc.Sobol.MAXDIM} dimensions, the space has {self.dim}"
            )
        self.n_drawn = 0
        self._engine = self._new_engine()

    def _new_engine(self) -> qmc.Sobol:
        # scrambling from its own stream (key 1), so the base rng is never touched
        scramble_seed = self.options["scramble_seed"]
        seed = self.seed if scramble_seed is None else int(scramble_seed)
        return qmc.Sobol(self.dim, scramble=True, seed=np.random.default_rng(seed_sequence(seed, 1)))

    def _ask(self, n: int) -> list[Candidate]:
        with warnings.catch_warnings():
            # "balance properties require n to be a power of 2": documented above instead
            warnings.filterwarnings("ignore", message="The balance properties of Sobol")
            xs = self._engine.random(n)  # [n, d]
        self.n_drawn += n
        return [self._candidate(x) for x in xs]

    def _tell(self, results: list[Result]) -> None:
        pass

    def _state(self) -> dict:
        return {"n_drawn": self.n_drawn}

    def _load_state(self, state: dict) -> None:
        # same scrambling (same seed), then skip the points already handed out
        self.n_drawn = int(state["n_drawn"])
        self._engine = self._new_engine()
        if self.n_drawn:
            self._engine.fast_forward(self.n_drawn)
