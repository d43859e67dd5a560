"""vprsearch's optimizers as Optuna samplers (vprsearch.integrations.optuna), tested the
way Optuna tests its own samplers: every distribution within bounds, seeds, relative
against independent parameters, conditional spaces, failed and pruned trials, threads."""

from __future__ import annotations

import threading
import time
import warnings
from typing import Any

import numpy as np
import pytest

optuna = pytest.importorskip("optuna", reason="the Optuna integration needs optuna (pip install vprsearch[optuna])")

from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution  # noqa: E402

from vprsearch.integrations.common import CubeCodec, IntegrationError, OuterParam  # noqa: E402
from vprsearch.integrations.optuna import RemoraSampler, VprsearchSampler, optuna_outer_param  # noqa: E402
from vprsearch.optimizers.base import Optimizer, register_optimizer  # noqa: E402

optuna.logging.set_verbosity(optuna.logging.WARNING)

DISTRIBUTIONS = {
    "f": FloatDistribution(-3.0, 2.0),
    "flog": FloatDistribution(1e-5, 1e-1, log=True),
    "fstep": FloatDistribution(0.0, 1.0, step=0.25),
    "i": IntDistribution(-4, 9),
    "ilog": IntDistribution(1, 512, log=True),
    "istep": IntDistribution(2, 20, step=3),
    "c": CategoricalDistribution([None, "relu", 3, 2.5, True]),
}


def _suggest_all(trial: Any) -> float:
    v = {name: trial._suggest(name, d) for name, d in DISTRIBUTIONS.items()}
    return float(v["f"] ** 2 + np.log10(v["flog"]) ** 2 + v["i"] + (v["c"] is None))


def _shifted_quadratic(trial: Any) -> float:
    x = [trial.suggest_float(f"x{i}", -5.0, 5.0) for i in range(3)]
    return float(sum((xi - oi) ** 2 for xi, oi in zip(x, (1.5, -2.0, 3.0))))


@register_optimizer("test-optuna-recorder")
class Recorder(Optimizer):
    """Uniform points; records what it is told, to check what the sampler tells."""

    description = "test only"
    told: list[tuple[str, float | None]] = []

    def _ask(self, n: int) -> list:
        return [self._candidate(self.rng.random(self.dim)) for _ in range(n)]

    def _tell(self, results: list) -> None:
        Recorder.told.extend((r.status, r.loss) for r in results)


def test_every_distribution_is_mapped_and_sampled_within_its_bounds() -> None:
    study = optuna.create_study(sampler=RemoraSampler(seed=1, budget=30))
    study.optimize(_suggest_all, n_trials=70)  # two restarts of a 30-trial ROA
    for t in study.trials:
        for name, d in DISTRIBUTIONS.items():
            assert d._contains(d.to_internal_repr(t.params[name])), (t.number, name, t.params[name])
    seen = {name: {t.params[name] for t in study.trials} for name in DISTRIBUTIONS}
    assert seen["fstep"] <= {0.0, 0.25, 0.5, 0.75, 1.0} and len(seen["fstep"]) >= 3
    assert all((v - 2) % 3 == 0 for v in seen["istep"]) and len(seen["c"]) >= 3
    assert study.sampler._driver.restarts == 2


def test_the_codec_maps_the_cube_ends_to_the_bounds() -> None:
    codec = CubeCodec([optuna_outer_param(n, d) for n, d in DISTRIBUTIONS.items()])
    lo, hi = codec.outer(codec.space.decode(np.zeros(7))), codec.outer(codec.space.decode(np.ones(7)))
    assert lo == {"f": -3.0, "flog": 1e-5, "fstep": 0.0, "i": -4, "ilog": 1, "istep": 2, "c": None}
    assert hi == {"f": 2.0, "flog": 0.1, "fstep": 1.0, "i": 9, "ilog": 512, "istep": 20, "c": True}
    with pytest.raises(IntegrationError, match="'q'.*log scale with a step"):
        OuterParam("q", "int", 1, 64, log=True, step=2)


def test_the_same_seed_gives_the_same_parameters_and_another_seed_others() -> None:
    def params(seed: int) -> list[dict]:
        study = optuna.create_study(sampler=RemoraSampler(seed=seed, budget=40))
        study.optimize(_suggest_all, n_trials=25)
        return [t.params for t in study.trials]

    assert params(3) == params(3)
    assert params(3) != params(4)


def test_relative_parameters_come_from_the_optimizer_and_only_the_first_trial_is_independent() -> None:
    calls: list[int] = []
    random_sampler = optuna.samplers.RandomSampler(seed=0)

    class Counting(optuna.samplers.RandomSampler):
        def sample_independent(self, study: Any, trial: Any, name: str, dist: Any) -> Any:
            calls.append(trial.number)
            return random_sampler.sample_independent(study, trial, name, dist)

    sampler = RemoraSampler(seed=0, budget=20, independent_sampler=Counting())
    study = optuna.create_study(sampler=sampler)
    study.optimize(_shifted_quadratic, n_trials=20)
    assert set(calls) == {0}  # before any trial finished the relative space is empty
    assert sampler.infer_relative_search_space(study, study.trials[-1]) == {
        f"x{i}": FloatDistribution(-5.0, 5.0) for i in range(3)
    }
    assert sampler._driver.optimizer.n_told == 19


def test_a_conditional_space_falls_back_to_independent_sampling_with_a_warning() -> None:
    def objective(trial: Any) -> float:
        kind = trial.suggest_categorical("kind", ["linear", "tree"])
        if kind == "linear":
            return trial.suggest_float("alpha", 1e-4, 1.0, log=True)
        return trial.suggest_int("depth", 1, 8) / 10

    sampler = RemoraSampler(seed=0, budget=30)
    study = optuna.create_study(sampler=sampler)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        study.optimize(objective, n_trials=30)
    messages = {str(w.message) for w in caught}
    # trial 0 gives {kind, depth} or {kind, alpha}; the first trial of the other branch shrinks it to {kind}
    assert any("relative search space changed" in m for m in messages), messages
    assert any("outside RemoraSampler's relative search space" in m for m in messages), messages
    assert sampler.infer_relative_search_space(study, study.trials[-1]) == {
        "kind": CategoricalDistribution(["linear", "tree"])
    }
    assert {t.params["kind"] for t in study.trials} == {"linear", "tree"}
    assert all("alpha" in t.params or "depth" in t.params for t in study.trials)


def test_a_changing_intersection_restarts_the_optimizer_on_the_new_space() -> None:
    def objective(trial: Any) -> float:
        x = trial.suggest_float("x", 0.0, 1.0)
        return x + (trial.suggest_float("y", 0.0, 1.0) if trial.number < 5 else 0.0)

    sampler = RemoraSampler(seed=0, budget=30)
    with pytest.warns(UserWarning, match=r"changed from \['x', 'y'\] to \['x'\]"):
        optuna.create_study(sampler=sampler).optimize(objective, n_trials=12)
    assert sampler._codec is not None and [p.name for p in sampler._codec.params] == ["x"]


def test_complete_failed_and_pruned_trials_are_told_as_vprsearch_tells_them() -> None:
    Recorder.told = []

    def objective(trial: Any) -> float:
        x = trial.suggest_float("x", 0.0, 1.0)
        if trial.number % 4 == 1:
            raise RuntimeError("boom")
        if trial.number % 4 == 2:
            raise optuna.TrialPruned()
        return 10.0 * x

    study = optuna.create_study(sampler=VprsearchSampler("test-optuna-recorder", seed=0), direction="maximize")
    study.optimize(objective, n_trials=8, catch=(RuntimeError,))
    expected: list[tuple[str, float | None]] = []
    for t in study.trials[1:]:  # trial 0: independent, told to nobody
        if t.state == optuna.trial.TrialState.COMPLETE:
            expected.append(("ok", -t.value))  # maximize: the loss is the negated value
        else:
            expected.append(("failed" if t.state == optuna.trial.TrialState.FAIL else "pruned", None))
    assert Recorder.told == expected
    assert [s for s, _ in expected] == ["failed", "pruned", "ok", "ok", "failed", "pruned", "ok"]


def test_a_failed_trial_gets_roas_penalty() -> None:
    sampler = RemoraSampler(seed=0, n_agents=4, iterations=5)
    study = optuna.create_study(sampler=sampler)

    def objective(trial: Any) -> float:
        v = _shifted_quadratic(trial)
        if trial.number == 2:
            raise RuntimeError("a failed trial")
        return v

    study.optimize(objective, n_trials=3, catch=(RuntimeError,))  # trial 0 independent, 1 and 2 ROA's
    v1 = study.trials[1].value
    opt = sampler._driver.optimizer
    # vprsearch's penalty: worse than every ok loss seen, worst + max(1, |worst|)
    assert opt._answers[:2] == [v1, v1 + max(1.0, abs(v1))] and opt._told == [True, True, False, False]


def test_roa_improves_on_random_search_on_a_shifted_quadratic() -> None:
    def best(sampler: Any) -> float:
        study = optuna.create_study(sampler=sampler)
        study.optimize(_shifted_quadratic, n_trials=200)
        return study.best_value

    roa = [best(RemoraSampler(seed=s)) for s in range(5)]
    roa_budget = [best(RemoraSampler(seed=s, budget=200)) for s in range(5)]
    rand = [best(optuna.samplers.RandomSampler(seed=s)) for s in range(5)]
    assert np.median(roa) < np.median(rand) and np.median(roa_budget) < np.median(rand), (roa, roa_budget, rand)


def test_two_threads_share_generations_without_falling_back() -> None:
    independent: set[int] = set()

    class Counting(optuna.samplers.RandomSampler):
        def sample_independent(self, study: Any, trial: Any, name: str, dist: Any) -> Any:
            independent.add(trial.number)
            return super().sample_independent(study, trial, name, dist)

    sampler = RemoraSampler(seed=0, budget=60, independent_sampler=Counting(seed=0))
    threads: set[int] = set()

    def objective(trial: Any) -> float:
        threads.add(threading.get_ident())
        time.sleep(0.002)
        return _shifted_quadratic(trial)

    study = optuna.create_study(sampler=sampler)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        study.optimize(objective, n_trials=60, n_jobs=2)
    assert len(study.trials) == 60 and len(threads) == 2
    # the trials that start before any trial finished have no relative space: one or two
    # (on a loaded machine trial 1 may start before trial 0 ends, and falls back with a
    # warning); no later trial may fall back
    assert independent in ({0}, {0, 1}), independent
    late = [str(w.message) for w in caught if "(trial " in str(w.message) and "(trial 0)" not in str(w.message)]
    assert all("(trial 1)" in m for m in late), late
    assert sampler._driver.optimizer.n_told == 60 - len(independent) and not sampler._driver.waiting_on()


def test_ask_twice_without_tell_falls_back_instead_of_waiting_forever() -> None:
    sampler = RemoraSampler(seed=0, n_agents=4, iterations=2)
    study = optuna.create_study(sampler=sampler)
    study.optimize(_shifted_quadratic, n_trials=1)
    held = [study.ask() for _ in range(4)]  # ROA's first batch: its N = 4 agents
    for t in held:
        _shifted_quadratic(t)
    with pytest.warns(UserWarning, match="no other thread will finish them"):
        extra = study.ask()
        _shifted_quadratic(extra)
    for t in [*held, extra]:
        study.tell(t, 1.0)
    assert sampler._driver.optimizer.n_told == 4


def test_an_enqueued_trial_keeps_its_values_and_takes_no_candidate() -> None:
    sampler = RemoraSampler(seed=0, budget=30)
    study = optuna.create_study(sampler=sampler)
    study.optimize(_shifted_quadratic, n_trials=3)
    study.enqueue_trial({"x0": 1.5, "x1": -2.0, "x2": 3.0})
    study.optimize(_shifted_quadratic, n_trials=1)
    assert study.trials[-1].params == {"x0": 1.5, "x1": -2.0, "x2": 3.0} and study.best_value == 0.0
    assert sampler._driver.optimizer.n_told == 2


def test_multi_objective_studies_are_refused_clearly() -> None:
    study = optuna.create_study(sampler=RemoraSampler(seed=0), directions=["minimize", "minimize"])
    with pytest.raises(IntegrationError, match="multi-objective study.*2 objectives"):
        study.optimize(lambda t: (t.suggest_float("x", 0, 1), 1.0), n_trials=2)


def test_a_bad_optimizer_option_fails_when_the_space_is_known() -> None:
    from vprsearch.optimizers.base import OptimizerError

    with pytest.raises(OptimizerError, match="n_agents"):
        RemoraSampler(seed=0, n_agents=2, search_space={"x": FloatDistribution(0, 1)})


def test_another_vprsearch_optimizer_runs_as_a_sampler() -> None:
    study = optuna.create_study(sampler=VprsearchSampler("nlopt:bobyqa", seed=0, budget=60))
    study.optimize(_shifted_quadratic, n_trials=60)
    assert study.best_value < 1e-3
