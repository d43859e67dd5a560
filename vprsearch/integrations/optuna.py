"""vprsearch's optimizers as Optuna samplers: ``RemoraSampler`` (ROA) and ``VprsearchSampler``.

::

    import optuna
    from vprsearch.integrations.optuna import RemoraSampler

    study = optuna.create_study(sampler=RemoraSampler(seed=0, budget=200))
    study.optimize(objective, n_trials=200)

How it works, in Optuna's terms (the way ``CmaEsSampler`` works):

* **Relative search space**: ``infer_relative_search_space`` is the intersection of
  the distributions of the finished trials (Optuna's ``IntersectionSearchSpace``;
  or the ``search_space`` given up front), less the single-valued ones. Floats (log
  and step too), ints (log or step) and categoricals all go on vprsearch's unit
  cube (:mod:`vprsearch.integrations.common`). Until a trial has finished the space
  is empty and the first trial is sampled independently, as with CMA-ES.
* **A generation trial by trial**: ``sample_relative`` asks the optimizer for one
  candidate per trial. ROA proposes a batch (a generation) and moves on once every
  candidate of it is told; a trial that arrives while the rest of a generation is
  still running in other threads (``n_jobs > 1``) waits for them (a lock and a
  condition), then gets the next generation's candidate. A trial whose own thread
  holds the outstanding candidates (``study.ask()`` twice without a ``tell``), or
  whose wait passes ``wait_timeout``, is sampled independently, with a warning.
* **Results** come back in ``after_trial``: COMPLETE with its value (negated for
  ``maximize``: vprsearch minimises), FAIL and PRUNED as vprsearch's ``failed`` and
  ``pruned``, which get the optimizer's failure penalty (worse than every value seen).
* **Independent sampling**: parameters outside the relative space (a conditional or
  dynamic space) go to ``independent_sampler`` (default ``RandomSampler(seed)``), with
  a warning once per parameter. When the intersection itself changes, the
  optimizer starts again on the new space, with a warning.
* **Budget**: ``budget`` is the number of trials the optimizer plans for (ROA's N
  and T follow from it as in ``vprsearch run``); give the study's ``n_trials``.
  Without it the optimizer takes its defaults (ROA: N = 30, T = 500). A finished
  optimizer starts again with a seed derived from (seed, restart).
* **Seeds**: the same seed gives the same parameters with ``n_jobs=1``; with threads
  the order in which trials finish decides what each one gets. Enqueued trials
  (``study.enqueue_trial``) with fixed searched parameters take no candidate.
  State lives in the sampler object: processes sharing a storage each run their own.
* Multi-objective studies are refused (one loss per trial is what the optimizers take).
"""

from __future__ import annotations

import threading
import time
import warnings
from typing import Any

from .common import AskTellDriver, CubeCodec, IntegrationError, OuterParam, derived_seed

try:
    from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution
    from optuna.samplers import BaseSampler, RandomSampler
    from optuna.search_space import IntersectionSearchSpace
    from optuna.study import StudyDirection
    from optuna.trial import TrialState

    _OPTUNA_ERROR: ImportError | None = None
except ImportError as e:  # the module imports without Optuna; the samplers say what to install
    BaseSampler = object  # type: ignore[assignment,misc]
    _OPTUNA_ERROR = e

__all__ = ["RemoraSampler", "VprsearchSampler", "optuna_outer_param"]


def optuna_outer_param(name: str, dist: Any) -> OuterParam:
    """An Optuna distribution as an :class:`OuterParam` (float, int or categorical)."""
    if isinstance(dist, FloatDistribution):
        return OuterParam(name, "float", dist.low, dist.high, dist.log, dist.step)
    if isinstance(dist, IntDistribution):
        return OuterParam(name, "int", dist.low, dist.high, dist.log, dist.step)
    if isinstance(dist, CategoricalDistribution):
        return OuterParam(name, "categorical", choices=tuple(dist.choices))
    raise IntegrationError(f"parameter {name!r}: Optuna distribution {dist!r} is not supported")


class VprsearchSampler(BaseSampler):
    """Any vprsearch optimizer (``"roa"``, ``"nlopt:bobyqa"``, ``"sobol"``, ...) as an Optuna sampler.

    ``seed``: the optimizer's seed (None: a random one); ``budget``: the trials the
    optimizer plans for (the study's ``n_trials``); ``search_space``: a dict of
    Optuna distributions fixed up front (default: inferred from finished trials);
    ``independent_sampler``: for parameters outside the relative space (default
    ``RandomSampler(seed)``); ``wait_timeout``: seconds a trial waits for the rest
    of a generation (None: as long as other threads hold it); ``**options``: the
    optimizer's options (``vprsearch optimizers -v``). See the module docstring.
    """

    def __init__(
        self,
        optimizer: str = "roa",
        *,
        seed: int | None = None,
        budget: int | None = None,
        search_space: dict[str, Any] | None = None,
        independent_sampler: Any = None,
        wait_timeout: float | None = None,
        warn_independent_sampling: bool = True,
        **options: Any,
    ):
        if _OPTUNA_ERROR is not None:
            raise IntegrationError(
                f"{type(self).__name__} needs Optuna, which is not installed: pip install vprsearch[optuna]"
            ) from _OPTUNA_ERROR
        import numpy as np

        self.optimizer_name = optimizer
        self.seed = int(np.random.SeedSequence().entropy % 2**31) if seed is None else int(seed)
        self.budget, self.options, self.wait_timeout = budget, dict(options), wait_timeout
        self._fixed_space = dict(search_space) if search_space is not None else None
        self._intersection = IntersectionSearchSpace(include_pruned=True)
        self._independent = independent_sampler or RandomSampler(seed=self.seed)
        self._warn = warn_independent_sampling
        self._cond = threading.Condition(threading.RLock())
        self._space: dict[str, Any] | None = None  # the relative space the driver runs on
        self._codec: CubeCodec | None = None
        self._driver: AskTellDriver | None = None
        self._rebuilds = 0
        self._owners: dict[int, int] = {}  # trial number -> thread holding its candidate
        self._quiet_trials: set[int] = set()  # trials already warned about as a whole
        self._warned: set[str] = set()
        if self._fixed_space is not None:
            self._driver_for(self._space_of(self._fixed_space))  # bad options fail here, not at trial 1

    # ------------------------------------------------------------ Optuna API
    def reseed_rng(self) -> None:
        """Optuna calls this for ``n_jobs > 1``: only the independent sampler is reseeded,
        so the optimizer's stream (its state) stays the seed's."""
        self._independent.reseed_rng()

    def infer_relative_search_space(self, study: Any, trial: Any) -> dict[str, BaseDistribution]:
        self._refuse_multi_objective(study)
        space = self._fixed_space if self._fixed_space is not None else self._intersection.calculate(study)
        return self._space_of(space)

    def sample_relative(self, study: Any, trial: Any, search_space: dict[str, BaseDistribution]) -> dict[str, Any]:
        self._refuse_multi_objective(study)
        if not search_space:
            return {}
        fixed = trial.system_attrs.get("fixed_params") or {}
        if any(name in fixed for name in search_space):
            self._quiet_trials.add(trial.number)  # an enqueued trial: its values are the user's
            return {}
        with self._cond:
            codec, driver = self._driver_for(search_space)
            cand = self._next_candidate(driver, trial.number)
            if cand is None:
                return {}
            self._owners[trial.number] = threading.get_ident()
            return codec.outer(cand.params)

    def sample_independent(self, study: Any, trial: Any, param_name: str, param_distribution: Any) -> Any:
        self._refuse_multi_objective(study)
        if self._warn and trial.number not in self._quiet_trials and param_name not in self._warned:
            finished = study._get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))
            if finished or self._fixed_space is not None:
                self._warned.add(param_name)
                self._warn_user(
                    f"parameter {param_name!r} (trial {trial.number}) is outside {type(self).__name__}'s "
                    f"relative search space (a conditional or dynamic parameter): it is sampled by "
                    f"{type(self._independent).__name__}"
                )
        return self._independent.sample_independent(study, trial, param_name, param_distribution)

    def after_trial(self, study: Any, trial: Any, state: Any, values: Any) -> None:
        with self._cond:
            self._owners.pop(trial.number, None)
            self._quiet_trials.discard(trial.number)
            if self._driver is not None:
                status, loss = self._result(study, state, values)
                self._driver.tell(trial.number, status, loss)
            self._cond.notify_all()

    # -------------------------------------------------------------- helpers
    @staticmethod
    def _space_of(space: dict[str, Any]) -> dict[str, Any]:
        return {name: d for name, d in sorted(space.items()) if not d.single()}

    @staticmethod
    def _refuse_multi_objective(study: Any) -> None:
        if len(study.directions) > 1:
            raise IntegrationError(
                "a multi-objective study cannot use a vprsearch sampler: its optimizers minimise one "
                f"loss per trial, the study has {len(study.directions)} objectives"
            )

    @staticmethod
    def _result(study: Any, state: Any, values: Any) -> tuple[str, float | None]:
        if state == TrialState.COMPLETE and values:
            v = float(values[0])
            return "ok", -v if study.direction == StudyDirection.MAXIMIZE else v
        return ("pruned" if state == TrialState.PRUNED else "failed"), None

    def _driver_for(self, search_space: dict[str, Any]) -> tuple[CubeCodec, AskTellDriver]:
        """The driver over ``search_space``: the one running, or a new one when the space changed."""
        if self._driver is not None and self._codec is not None and search_space == self._space:
            return self._codec, self._driver
        if self._driver is not None:
            self._warn_user(
                f"the relative search space changed from {sorted(self._space or {})} to {sorted(search_space)} "
                f"(a dynamic search space): the {self.optimizer_name} optimizer starts again on the new space"
            )
            self._driver.close()
            self._rebuilds += 1
        codec = CubeCodec([optuna_outer_param(n, d) for n, d in search_space.items()], name="optuna")
        seed = self.seed if self._rebuilds == 0 else derived_seed(self.seed, 2, self._rebuilds)
        driver = AskTellDriver(self.optimizer_name, codec.space, seed=seed, budget=self.budget, options=self.options)
        self._space, self._codec, self._driver, self._owners = dict(search_space), codec, driver, {}
        return codec, driver

    def _next_candidate(self, driver: AskTellDriver, number: int) -> Any:
        """A candidate for trial ``number``, waiting while other threads hold the generation."""
        deadline = None if self.wait_timeout is None else time.monotonic() + self.wait_timeout
        me = threading.get_ident()
        while True:
            cand = driver.ask(number)
            if cand is not None:
                return cand
            holders = [self._owners.get(k) for k in driver.waiting_on()]
            left = None if deadline is None else deadline - time.monotonic()
            if not any(h is not None and h != me for h in holders) or (left is not None and left <= 0):
                self._quiet_trials.add(number)
                self._warn_user(
                    f"trial {number}: the {self.optimizer_name} optimizer is waiting for {len(holders)} "
                    f"trial(s) it handed out and no other thread will finish them"
                    + ("" if left is None or left > 0 else f" within wait_timeout={self.wait_timeout}")
                    + ": this trial is sampled independently (tell each asked trial before the next ask)"
                )
                return None
            self._cond.wait(left)

    def _warn_user(self, message: str) -> None:
        warnings.warn(message, UserWarning, stacklevel=3)


class RemoraSampler(VprsearchSampler):
    """vprsearch's Remora Optimization Algorithm as an Optuna sampler.

    ``RemoraSampler(seed=0, budget=200, n_agents=..., iterations=..., update=...,
    frame=..., ...)``: the options of vprsearch's ``roa`` optimizer
    (:class:`vprsearch.optimizers.roa.ROA`); everything else as
    :class:`VprsearchSampler`.
    """

    def __init__(self, *, seed: int | None = None, budget: int | None = None, **kwargs: Any):
        super().__init__("roa", seed=seed, budget=budget, **kwargs)
