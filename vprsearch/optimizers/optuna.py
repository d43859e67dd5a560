"""``optuna:tpe`` and ``optuna:cmaes`` — an adapter to Optuna's ask/tell interface.

Optional: ``optuna`` (and, for ``cmaes``, the ``cmaes`` package) is imported only when
the optimizer is instantiated; without it the error says what to install.

Mapping: each trial suggests ``u_i = trial.suggest_float(f"u{i}", 0, 1)`` for
``i < d``, so Optuna searches the same unit cube as every other optimizer, and the
framework's decode gives the parameter values. Samplers are seeded with a seed
derived from the run seed (``TPESampler(seed=...)``, ``CmaEsSampler(seed=...)``);
the study minimises the loss.

Non-ok results (failed, timeout, pruned) are told as failed trials
(``TrialState.FAIL``); both samplers leave failed trials out of their models, so a
failure neither attracts nor repels the search (the framework's penalty is unused).

Repeats (option ``stall``, default 3): on a discrete (snapped) space TPE keeps
proposing the configuration it believes best; each repeat is free but the study
caps repeats at 5x the budget, so on the 48-point Nordland grid at budget 16 TPE
ended at the cap with 13-15 distinct evaluations in 5 of 8 seeds (uncapped it needed
286-5456 asks to reach 16). After ``stall`` consecutive asks that decoded to
configurations asked before, the next ask is a uniform random configuration not
asked yet (drawn from ``seed_sequence(seed, 3, trial number)``, rejection-sampled),
enqueued into the Optuna study (``enqueue_trial``) so the sampler's model sees it
like any trial: the random interleaving that SMAC uses against a model that only
exploits (Hutter, Hoos & Leyton-Brown 2011). ``stall: null`` is the plain sampler.
On a continuous space no ask repeats, and nothing changes.

Resume (``state_dict``) is by replay: the state holds the ordered log of asks (with
their x) and tells (status, loss). Loading re-creates the seeded study and repeats
the same ask/tell sequence; with the same seed and history Optuna's samplers draw
the same points, so every replayed x is checked against the log (a mismatch, e.g.
from another Optuna version, is an :class:`OptimizerError`) and the next candidates
equal those of an uninterrupted run. Trials asked but not told at save time are
asked again and stay pending under the same trial numbers. Replay costs about as
much sampler time as the original run (no objective evaluations).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..space import Space
from .base import (
    Candidate,
    Optimizer,
    OptimizerError,
    Result,
    register_optimizer,
    seed_sequence,
)
from .options import Check, Option, integer, one_of
from .repeats import RepeatWatch, draw_unseen

__all__ = ["OptunaSearch"]


# which sampler each sampler-specific option belongs to: the one table that the option
# checks and the listing (``vprsearch optimizers -v``) both read
_OPTION_SAMPLER = {"multivariate": "tpe", "constant_liar": "tpe", "sigma0": "cmaes", "popsize": "cmaes"}


def _only_for(option: str) -> Check:
    """An option of one of the two samplers (:data:`_OPTION_SAMPLER`): null with the other."""
    algorithm = _OPTION_SAMPLER[option]

    def check(value: Any, opt: Any) -> str | None:
        if value is None or opt.options["algorithm"] == algorithm:
            return None
        return f"applies to optuna:{algorithm} only"

    return check


def _import_optuna(algorithm: str) -> Any:
    try:
        import optuna
    except ImportError as e:
        raise OptimizerError(
            f"optimizer 'optuna:{algorithm}' needs Optuna, which is not installed: pip install vprsearch[optuna]"
        ) from e
    if algorithm == "cmaes":
        try:
            import cmaes  # noqa: F401  (Optuna's CmaEsSampler imports it lazily)
        except ImportError as e:
            raise OptimizerError(
                "optimizer 'optuna:cmaes' needs the 'cmaes' package, which is not installed: pip install cmaes"
            ) from e
    return optuna


@register_optimizer("optuna", family=True)
class OptunaSearch(Optimizer):
    """Optuna's TPE or CMA-ES sampler driven through ``study.ask`` / ``study.tell``."""

    variants = ("tpe", "cmaes")
    description = "Optuna's TPE or CMA-ES sampler on the unit cube (optional extra)"
    option_spec = {
        "algorithm": Option("tpe", "tpe or cmaes (set by the name optuna:<algorithm>)", one_of(variants)),
        "n_startup_trials": Option(
            None,
            "random trials before the model is used (None: Optuna's default, 10 for TPE, 1 for CMA-ES)",
            integer(0, none=True),
        ),
        "multivariate": Option(None, "tpe only: multivariate TPE (None: Optuna's default)", _only_for("multivariate")),
        "constant_liar": Option(
            None,
            "tpe only: treat pending trials as bad to spread parallel asks (None: Optuna's default)",
            _only_for("constant_liar"),
        ),
        "sigma0": Option(None, "cmaes only: initial step size on the unit cube (None: 1/6)", _only_for("sigma0")),
        "popsize": Option(None, "cmaes only: population size (None: 4 + floor(3 ln d))", _only_for("popsize")),
        "stall": Option(
            3,
            "after this many asks in a row of configurations seen before, ask a random unseen one (null: off)",
            integer(1, none=True),
        ),
    }
    option_variants = _OPTION_SAMPLER  # the listing shows each under its sampler
    variant_descriptions = {
        "tpe": "Optuna's tree-structured Parzen estimator (TPE) on the unit cube (optional extra)",
        "cmaes": "Optuna's CMA-ES sampler on the unit cube (optional extra)",
    }
    failure_policy = (
        "non-ok results are told to Optuna as failed trials (TrialState.FAIL), "
        "which its samplers leave out of their models"
    )

    def __init__(self, space: Space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)  # checks the options
        algo = self.options["algorithm"]
        self._optuna = _import_optuna(algo)
        # Optuna logs every trial at INFO; keep only its warnings and errors
        self._optuna.logging.set_verbosity(self._optuna.logging.WARNING)
        self._sampler_seed = int(seed_sequence(self.seed, 1).generate_state(1)[0])
        self._log: list[list] = []  # ["a", number, x] / ["t", number, status, loss]
        self._new_study()

    # ---------------------------------------------------------------- study
    def _make_sampler(self) -> Any:
        samplers = self._optuna.samplers
        opts = {k: v for k, v in self.options.items() if k not in ("algorithm", "stall") and v is not None}
        if self.options["algorithm"] == "tpe":
            return samplers.TPESampler(seed=self._sampler_seed, **opts)
        # every dimension is a float in [0, 1]: nothing falls back to independent sampling
        # after the startup trials, so that warning is noise
        return samplers.CmaEsSampler(seed=self._sampler_seed, warn_independent_sampling=False, **opts)

    def _new_study(self) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", self._optuna.exceptions.ExperimentalWarning)
            self._study = self._optuna.create_study(direction="minimize", sampler=self._make_sampler())
        self._pending: dict[int, Any] = {}  # trial number -> optuna Trial
        self._watch = RepeatWatch(self.space)  # the configurations asked (rebuilt by a replay)

    def _ask_one(self) -> tuple[int, np.ndarray]:
        stall = self.options["stall"]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", self._optuna.exceptions.ExperimentalWarning)
            if stall is not None and self._watch.streak >= stall:
                # the trial number the ask will get: every trial of this study is asked here
                rng = np.random.default_rng(seed_sequence(self.seed, 3, len(self._study.trials)))
                u = draw_unseen(self._watch, rng, self.dim)
                self._study.enqueue_trial({f"u{i}": float(v) for i, v in enumerate(u)})
            trial = self._study.ask()
            x = np.array([trial.suggest_float(f"u{i}", 0.0, 1.0) for i in range(self.dim)])
        self._watch.add(x)
        self._pending[trial.number] = trial
        return trial.number, x  # x: [d]

    def _tell_one(self, number: int, status: str, loss: float | None) -> None:
        if number not in self._pending:
            raise OptimizerError(
                f"optimizer '{self.name}:{self.options['algorithm']}': "
                f"result for trial {number}, which is not pending (already "
                f"told, or never asked)"
            )
        TrialState = self._optuna.trial.TrialState
        if status == "ok":
            assert loss is not None  # an ok result always has a finite loss
            self._study.tell(number, float(loss))
        else:
            self._study.tell(number, state=TrialState.FAIL)
        del self._pending[number]

    @property
    def study(self) -> Any:
        """The underlying ``optuna.Study`` (read it; asking or telling it directly breaks
        the replay log)."""
        return self._study

    # ------------------------------------------------------------ interface
    def _ask(self, n: int) -> list[Candidate]:
        out = []
        for _ in range(n):
            number, x = self._ask_one()
            self._log.append(["a", number, [float(v) for v in x]])
            out.append(self._candidate(x, {"trial": number}))
        return out

    def _tell(self, results: list[Result]) -> None:
        for r in results:
            number = r.candidate.tag.get("trial")
            if number is None:
                raise OptimizerError(
                    f"optimizer '{self.name}:{self.options['algorithm']}': "
                    f"a result's candidate has no 'trial' tag; tell only "
                    f"candidates this optimizer asked"
                )
            self._tell_one(int(number), r.status, r.loss)
            self._log.append(["t", int(number), r.status, r.loss])

    def _state(self) -> dict:
        return {"log": [list(e) for e in self._log], "sampler_seed": self._sampler_seed}

    def _load_state(self, state: dict) -> None:
        self._sampler_seed = int(state["sampler_seed"])
        self._new_study()
        log = [list(e) for e in state["log"]]
        for event in log:
            if event[0] == "a":
                number, x = self._ask_one()
                if number != event[1] or not np.array_equal(x, np.asarray(event[2])):
                    raise OptimizerError(
                        f"optimizer '{self.name}:{self.options['algorithm']}': replaying the "
                        f"saved state, trial {event[1]} came back as trial {number} at "
                        f"{x.tolist()} instead of {event[2]}; Optuna (version "
                        f"{self._optuna.__version__}) does not reproduce this history"
                    )
            else:
                self._tell_one(int(event[1]), event[2], event[3])
        self._log = log

    def close(self) -> None:
        self._pending.clear()
