"""``mcmc`` — emcee's affine-invariant ensemble sampler as an optimizer.

Target (docs/architecture.md, "MCMC"): the tempered loss landscape over the unit cube,
``p(u) ∝ exp(-loss(u) / T)`` on ``[0, 1]^d``. emcee samples an unbounded space, so
it walks in ``z = logit(u)`` (``u = sigmoid(z)``) with the density of ``z``

    log p(z) = -loss(sigmoid(z)) / T + Σ_j [log u_j + log(1 - u_j)]

The Jacobian term ``Σ log(u (1 - u))`` (``du/dz = u (1 - u)``) is included: the
chain then targets ``exp(-loss/T)`` on the cube itself. Without it the density of
``z`` would not decay as ``|z| -> ∞`` (the loss is bounded on the cube), the target
would be improper and walkers would drift into the corners until ``u`` rounds to 0
or 1.

Sampler: Goodman & Weare (2010) stretch move (default) or differential evolution
(``moves: de``, Ter Braak 2006 / Nelson et al. 2014), emcee
(Foreman-Mackey et al. 2013). Each ask is one half-ensemble: emcee evaluates a
proposal for half the walkers through ``pool.map``, which is bridged (see
:mod:`.bridge`); the first batch is the whole initial ensemble (``walkers``
points, drawn uniformly on the cube from ``seed_sequence(seed, 3)``). The budget
counts every evaluation, the initial ensemble included.

Temperature ``T``: the option ``temperature``, or (default) ``temperature_scale``
× the standard deviation of the initial walkers' ok losses, floored at
``1e-8 · max(1, |median|)`` so that a flat start still gives a finite ``T``
(1.0 when no initial walker is ok). ``temperature_scale`` defaults to 0.1,
measured on the 5-d shifted sphere with 300 evaluations (10 seeds, median best):
scale 1 samples about as widely as random search (3.9 vs 3.5), 0.3 gives 1.9,
0.1 gives 0.9, 0.01 gives 0.8 with a lower acceptance (0.41 vs 0.49); 0.1 keeps
the chain a sampler (acceptance near 0.5) rather than a greedy search. The DE
move did worse than the stretch move at every scale there (5-7).

Non-ok results (failed, timeout, pruned): ``log p = -inf`` — the proposal is
rejected (a walker that starts on one leaves at its first finite proposal).
A loss so negative that ``-loss / T`` overflows to ``+inf`` raises inside the
sampler's thread (and is re-raised at the next ask): emcee cannot compare two
``+inf`` log-probabilities.

Best-so-far is tracked by the base class (``best_loss``, ``best_x``);
:attr:`McmcOptimizer.acceptance_fraction` gives the fraction of accepted moves.
emcee's generator is ``numpy.random.RandomState`` seeded from
``seed_sequence(seed, 4)``, set with ``sampler.random_state``.
"""

from __future__ import annotations

import math
from typing import Any

import emcee
import numpy as np
from scipy.special import expit, log_expit, logit

from .base import Result, register_optimizer, seed_sequence
from .bridge import BridgedOptimizer, Evaluate
from .options import Option, is_integer, number, one_of

__all__ = ["McmcOptimizer", "MOVES"]

MOVES = ("stretch", "de")
_U_EPS = 1e-12  # initial walkers stay strictly inside the cube (finite logit)


def _check_walkers(w: Any, dim: int) -> str | None:
    """The walkers option: null, or an even integer >= 2*dim."""
    if w is None or (is_integer(w) and w >= 2 * dim and w % 2 == 0):
        return None
    return f"must be an even integer >= 2*dim = {2 * dim} or null"


class _BridgedPool:
    """A ``pool`` for emcee whose ``map`` sends the whole batch through the bridge."""

    def __init__(self, opt: McmcOptimizer, evaluate: Evaluate):
        self.opt, self.evaluate = opt, evaluate

    def map(self, fn: Any, zs: Any) -> list[float]:  # fn: emcee's wrapper, replaced by us
        zs = [np.asarray(z, dtype=float) for z in zs]  # [W/2 or W] of [d]
        answers = self.evaluate(zs)
        if self.opt._temperature is None:  # first call: the initial ensemble
            self.opt._temperature = self.opt._auto_temperature(answers)
        return [self.opt._log_prob(z, a) for z, a in zip(zs, answers)]


@register_optimizer("mcmc")
class McmcOptimizer(BridgedOptimizer):
    """emcee ensemble sampler on exp(-loss/T) over the logit of the unit cube."""

    description = "emcee's affine-invariant ensemble MCMC on exp(-loss/T), best-so-far reported"
    option_spec = {
        "walkers": Option(
            None,
            "ensemble size, even and >= 2*dim (null: max(2*dim, 8) rounded up to even)",
            lambda v, opt: _check_walkers(v, opt.dim),
        ),
        "temperature": Option(
            None,
            "T in exp(-loss/T) (null: temperature_scale * std of the initial losses)",
            number(finite=True, none=True),
        ),
        "temperature_scale": Option(
            0.1, "factor on the std of the initial losses when temperature is null", number(finite=True)
        ),
        "moves": Option("stretch", f"emcee move, one of {list(MOVES)}", one_of(MOVES)),
    }
    failure_policy = "a failed, timed-out or pruned trial gets log p = -inf: the proposal is rejected"

    def __init__(self, space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)  # checks the options
        w, d = self.options["walkers"], self.dim
        if w is None:
            w = max(2 * d, 8)
            w += w % 2
        self.walkers = int(w)
        self._reset_library_state()

    # ------------------------------------------------------------ helpers
    def _reset_library_state(self) -> None:
        t = self.options["temperature"]
        self._temperature: float | None = None if t is None else float(t)
        self._n_proposed = 0
        self._n_accepted = 0

    def _auto_temperature(self, answers: list[float | None]) -> float:
        ok = np.array([a for a in answers if a is not None], dtype=float)
        if ok.size == 0:
            return 1.0
        floor = 1e-8 * max(1.0, abs(float(np.median(ok))))
        return max(float(self.options["temperature_scale"]) * float(np.std(ok)), floor)

    def _log_prob(self, z: np.ndarray, loss: float | None) -> float:
        """log p(z) = -loss(sigmoid z)/T + Σ log u(1-u); -inf for a non-ok trial."""
        if loss is None:
            return -math.inf
        t = self._temperature
        assert t is not None  # set from the options or by the pool's first map, before any log p
        lp = -float(loss) / t
        if lp == math.inf:
            raise ValueError(f"mcmc: -loss/T overflowed to +inf (loss {loss!r}, T {t!r}); set a larger 'temperature'")
        return lp + float(np.sum(log_expit(z) + log_expit(-z)))

    @property
    def temperature(self) -> float | None:
        """T in use (None until the initial ensemble is evaluated, when it is automatic)."""
        return self._temperature

    @property
    def acceptance_fraction(self) -> float | None:
        """Accepted moves / proposed moves over completed ensemble steps (None before any)."""
        return None if self._n_proposed == 0 else self._n_accepted / self._n_proposed

    # ------------------------------------------------------ bridge hooks
    def _run_library(self, evaluate: Evaluate) -> None:
        w, d = self.walkers, self.dim
        u0 = np.random.default_rng(seed_sequence(self.seed, 3)).random((w, d))  # [W, d]
        z0 = logit(np.clip(u0, _U_EPS, 1 - _U_EPS))  # [W, d]
        move = emcee.moves.StretchMove() if self.options["moves"] == "stretch" else emcee.moves.DEMove()
        sampler = emcee.EnsembleSampler(w, d, _unused_log_prob, moves=move, pool=_BridgedPool(self, evaluate))
        sampler.random_state = np.random.RandomState(seed_sequence(self.seed, 4).generate_state(1)).get_state()
        prev = z0
        # iterations=None: sample until the bridge stops it (budget spent or closed)
        for state in sampler.sample(z0, iterations=None, store=False):
            moved = np.any(state.coords != prev, axis=1)  # [W]: accepted walkers
            self._n_accepted += int(moved.sum())
            self._n_proposed += w
            prev = state.coords.copy()

    def _to_unit(self, point: np.ndarray) -> np.ndarray:
        return expit(point)

    def _answer(self, result: Result) -> float | None:
        if result.status != "ok":
            return None
        assert result.loss is not None  # an ok Result always has a finite loss (__post_init__)
        return float(result.loss)


def _unused_log_prob(z: np.ndarray) -> float:  # pragma: no cover - the pool replaces it
    raise RuntimeError("mcmc: emcee called the log-probability without the bridged pool")
