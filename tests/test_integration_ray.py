"""vprsearch's optimizers as a Ray Tune searcher (vprsearch.integrations.ray): the domains,
suggest / on_trial_complete by hand, save and restore, and one Tuner on a local Ray."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("ray.tune", reason="the Ray integration needs ray[tune] (pip install vprsearch[ray])")

from ray import tune  # noqa: E402

from vprsearch.integrations.common import IntegrationError  # noqa: E402
from vprsearch.integrations.ray import RemoraSearch, ray_outer_param  # noqa: E402
from vprsearch.space.core import Space  # noqa: E402

PARAM_SPACE = {
    "lr": tune.loguniform(1e-4, 1e-1),
    "dropout": tune.quniform(0.0, 0.5, 0.1),
    "model": {"layers": tune.randint(1, 5), "width": tune.qrandint(16, 64, 16), "act": tune.choice(["relu", "gelu"])},
    "x": tune.uniform(-2.0, 2.0),
    "epochs": 3,
}


def _loss(config: dict) -> float:
    return (config["x"] - 0.7) ** 2 + (math.log10(config["lr"]) + 2.0) ** 2 + 0.1 * config["model"]["layers"]


def _drive(search: RemoraSearch, n: int, start: int = 0, fail: set[int] = frozenset()) -> list[dict]:
    """Ask and tell ``n`` trials in order, as Tune does with one trial at a time."""
    configs = []
    for i in range(start, start + n):
        config = search.suggest(f"t{i}")
        assert config is not None
        configs.append(config)
        search.on_trial_complete(f"t{i}", None if i in fail else {"loss": _loss(config)}, error=i in fail)
    return configs


def test_ray_domains_map_with_their_own_bounds() -> None:
    assert ray_outer_param("a", tune.randint(1, 5)).high == 4  # upper bound exclusive
    assert (
        ray_outer_param("b", tune.qrandint(16, 64, 16)).low,
        ray_outer_param("b", tune.qrandint(16, 64, 16)).high,
    ) == (
        16,
        64,
    )
    q = ray_outer_param("c", tune.quniform(0.3, 0.7, 0.1))  # 0.7 / 0.1 = 6.999...: still on the grid
    assert (q.low, q.high, q.step, q.n_steps()) == (pytest.approx(0.3), pytest.approx(0.7), 0.1, 5)
    assert ray_outer_param("q", tune.qrandint(10, 64, 16)).low == 16
    assert ray_outer_param("d", tune.loguniform(1e-4, 1e-1)).log
    with pytest.raises(IntegrationError, match="'e'.*quantized log"):
        ray_outer_param("e", tune.qloguniform(1e-4, 1e-1, 1e-5))
    with pytest.raises(IntegrationError, match="'f'.*Float with Normal"):
        ray_outer_param("f", tune.randn(0, 1))
    with pytest.raises(IntegrationError, match="grid_search"):
        RemoraSearch({"g": tune.grid_search([1, 2])}, metric="loss", mode="min")


def test_suggestions_stay_in_their_domains_and_keep_constants_and_nesting() -> None:
    search = RemoraSearch(PARAM_SPACE, metric="loss", mode="min", seed=0, budget=30)
    for c in _drive(search, 40):
        assert 1e-4 <= c["lr"] <= 1e-1 and -2.0 <= c["x"] <= 2.0 and c["epochs"] == 3
        assert c["dropout"] in [pytest.approx(k / 10) for k in range(6)]
        m = c["model"]
        assert m["layers"] in {1, 2, 3, 4} and m["width"] in {16, 32, 48, 64} and m["act"] in {"relu", "gelu"}


def test_roa_through_the_searcher_improves_on_random_points() -> None:
    space = {f"x{i}": tune.uniform(-5.0, 5.0) for i in range(3)}

    def best(optimizer: str, seed: int) -> float:
        search = RemoraSearch(space, metric="loss", mode="min", optimizer=optimizer, seed=seed, budget=200)
        found = []
        for i in range(200):
            c = search.suggest(f"t{i}")
            found.append(sum((c[f"x{j}"] - o) ** 2 for j, o in enumerate((1.5, -2.0, 3.0))))
            search.on_trial_complete(f"t{i}", {"loss": found[-1]})
        return min(found)

    roa, rand = [best("roa", s) for s in range(5)], [best("random", s) for s in range(5)]
    assert np.median(roa) < np.median(rand), (roa, rand)


def test_mode_max_negates_and_error_trials_get_the_penalty() -> None:
    search = RemoraSearch({"x": tune.uniform(0.0, 1.0)}, metric="score", mode="max", seed=0, n_agents=4)
    c0, c1, c2 = (search.suggest(f"t{i}") for i in range(3))
    search.on_trial_complete("t0", {"score": 2.5})
    search.on_trial_complete("t1", error=True)
    search.on_trial_complete("t2", {"score": float("nan")})  # no finite metric: failed too
    opt = search._driver.optimizer
    assert opt._answers[:3] == [-2.5, -2.5 + 2.5, -2.5 + 2.5] and opt.worst_ok == -2.5


def test_a_generation_in_flight_makes_suggest_wait() -> None:
    search = RemoraSearch({"x": tune.uniform(0.0, 1.0)}, metric="loss", mode="min", seed=0, n_agents=4)
    assert all(search.suggest(f"t{i}") is not None for i in range(4))
    assert search.suggest("t4") is None  # ROA's first batch is its 4 agents, all out
    for i in range(4):
        search.on_trial_complete(f"t{i}", {"loss": float(i)})
    assert search.suggest("t4") is not None


def test_save_and_restore_continue_exactly_as_an_uninterrupted_searcher(tmp_path: Path) -> None:
    whole = RemoraSearch(PARAM_SPACE, metric="loss", mode="min", seed=5, budget=50)
    first = _drive(whole, 17, fail={6})
    out = whole.suggest("t17")  # in flight at the save
    whole.save(str(tmp_path / "searcher.pkl"))
    resumed = RemoraSearch(seed=99)  # everything comes from the file
    resumed.restore(str(tmp_path / "searcher.pkl"))
    for s in (whole, resumed):
        s.on_trial_complete("t17", {"loss": _loss(out)})
    assert _drive(resumed, 40, start=18) == _drive(whole, 40, start=18)
    assert len(first) == 17 and resumed._driver.restarts == 1


def test_a_vprsearch_space_or_its_yaml_is_a_search_space(tmp_path: Path) -> None:
    raw = {
        "name": "quad",
        "objective": {"direction": "minimize"},
        "fixed": {"epochs": 2},
        "params": {"x": {"type": "float", "low": -2.0, "high": 2.0}, "n": {"type": "int", "low": 1, "high": 8}},
    }
    (tmp_path / "quad.yaml").write_text(Space.from_dict(raw).to_yaml())
    for space in (Space.from_dict(raw), tmp_path / "quad.yaml"):
        search = RemoraSearch(space, metric="loss", mode="min", seed=0, optimizer="sobol", budget=8)
        config = search.suggest("t0")
        assert config is not None and config["epochs"] == 2 and -2 <= config["x"] <= 2 and 1 <= config["n"] <= 8


def test_a_search_space_is_needed_and_set_only_once() -> None:
    search = RemoraSearch(metric="loss", mode="min")
    with pytest.raises(IntegrationError, match="no search space"):
        search.suggest("t0")
    assert search.set_search_properties(None, None, {"x": tune.uniform(0, 1)}) is True
    assert search.set_search_properties(None, None, {"x": tune.uniform(0, 1)}) is False
    with pytest.raises(IntegrationError, match="mode must be 'min' or 'max'"):
        RemoraSearch(mode="minimize")


def test_a_tuner_on_a_local_ray_finishes_with_remora_search(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    try:
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    except Exception as e:  # noqa: BLE001 - a machine where Ray cannot start skips, with the reason
        pytest.skip(f"a local Ray did not start here: {type(e).__name__}: {e}")

    def trainable(config: dict) -> dict[str, Any]:  # nested: Ray's workers get it by value, not by module
        return {"loss": (config["x"] - 0.3) ** 2 + 0.01 * config["n"]}

    try:
        search = RemoraSearch(seed=0, budget=12, n_agents=4)
        tuner = tune.Tuner(
            trainable,
            param_space={"x": tune.uniform(0.0, 1.0), "n": tune.randint(0, 4)},
            tune_config=tune.TuneConfig(
                search_alg=search, metric="loss", mode="min", num_samples=12, reuse_actors=True
            ),
            run_config=tune.RunConfig(storage_path=str(tmp_path / "ray"), name="remora", verbose=0),
        )
        results = tuner.fit()
    finally:
        ray.shutdown()
    assert len(results) == 12 and not results.errors
    assert results.get_best_result().metrics["loss"] < 0.05
    assert search._driver.optimizer.n_told == 12
    restored = RemoraSearch()
    restored.restore_from_dir(str(tmp_path / "ray" / "remora"))  # the state Tune wrote at the end
    assert restored._driver.state_dict() == search._driver.state_dict()
