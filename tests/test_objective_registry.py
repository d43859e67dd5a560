"""The objective registry: custom objectives without a model, registered models and kinds."""

from __future__ import annotations

import pytest

from vprsearch.objectives import checks, default_objective, objective_kind
from vprsearch.registry import models as M, objectives as R
from vprsearch.space.core import Space
from vprsearch.space.file import SpaceError
from vprsearch.study import Study


def custom_space(**objective):
    return Space.from_dict(
        {
            "name": "custom",
            "objective": objective,
            "params": {
                "a": {"type": "float", "low": 0.0, "high": 1.0},
                "k": {"type": "categorical", "choices": [1, 2, 3]},
            },
        }
    )


def accuracy(params: dict) -> dict:
    return {"accuracy": 1.0 - (params["a"] - 0.3) ** 2 + 0.01 * params["k"], "k": params["k"]}


def test_a_study_runs_a_callable_on_a_space_with_only_params_and_a_direction(tmp_path):
    space = custom_space(score="accuracy", direction="maximize")
    assert space.objective == {"score": "accuracy", "direction": "maximize"}
    assert objective_kind(space) == "custom"
    study = Study(space, "random", budget=8, seed=3, objective=accuracy, run_dir=tmp_path / "run", plots=False)
    best = study.run()
    assert study.n_evaluations == 8 and best is not None
    assert best.value == max(t.value for t in study.history)
    # a direction alone: score "value", minimised unless told otherwise
    assert custom_space(direction="maximize").objective == {"direction": "maximize", "score": "value"}
    assert custom_space().objective == {"score": "value", "direction": "minimize"}


def test_a_custom_objective_is_refused_where_no_callable_can_come():
    space = custom_space(direction="minimize")
    with pytest.raises(R.ObjectiveSpecError, match="Study\\(space, objective=fn\\)"):
        default_objective(space, 0)
    with pytest.raises(checks.ConfigError, match="names no model or function"):
        checks.check_space(space)
    with pytest.raises(SpaceError, match="objective.bcr_eps: only for model objectives"):
        custom_space(direction="minimize", bcr_eps=0.1)
    with pytest.raises(SpaceError, match="objective.score: must be the name of a metric"):
        custom_space(score=3)


def test_builtin_kinds_keep_their_names_and_messages():
    assert list(R.objective_kinds()) == ["model", "function"]
    assert M.model_names()[:2] == ("forestsnet", "capsnet")
    with pytest.raises(SpaceError, match=r"unknown model 'vit'; allowed: \['forestsnet', 'capsnet'"):
        custom_space(model="vit")
    with pytest.raises(SpaceError, match="objective.variant: only for function objectives"):
        custom_space(model="forestsnet", variant="shifted")
    with pytest.raises(SpaceError, match="names 'model' and 'function'"):
        custom_space(model="forestsnet", function="sphere")


def test_a_registered_model_is_a_name_a_space_may_give(monkeypatch):
    monkeypatch.setitem(
        M._MODELS, "tinynet", M.ModelEntry("tinynet", "vprsearch.vpr.forestsnet:ForestsNet", config_keys={"depth": 18})
    )
    space = custom_space(model="tinynet", score="recall@1")
    assert space.objective["direction"] == "maximize" and objective_kind(space) == "model"
    assert "tinynet" in M.model_names()


def test_the_old_space_names_are_gone():
    # one home per name: the vocabulary lives in registry.builtin, the models in registry.models
    import vprsearch.space.core as S

    for name in ("MODELS", "SCORES", "BCR_FLOORS", "FUNCTION_VARIANTS"):
        assert not hasattr(S, name)


def test_build_model_builds_a_registered_model(monkeypatch):
    torch = pytest.importorskip("torch")
    from vprsearch.vpr.build import build_model, config_keys, full_precision_twin_config

    class Linear(torch.nn.Module):
        def __init__(self, dim: int = 8, weight_binarizer: str = "dorefa", num_places=None):
            super().__init__()
            self.fc = torch.nn.Linear(3, dim)
            self.binarizer = weight_binarizer
            self.classifier = None

        def forward(self, x):
            return torch.nn.functional.normalize(self.fc(x.mean(dim=(2, 3))), dim=1)

    monkeypatch.setitem(
        M._MODELS,
        "linear",
        M.ModelEntry("linear", Linear, config_keys=lambda: {"dim": 8, "weight_binarizer": "dorefa"}),
    )
    assert config_keys("linear") == {"dim": 8, "weight_binarizer": "dorefa"}
    model = build_model("linear", {"dim": 4})
    assert model(torch.zeros(2, 3, 5, 5)).shape == (2, 4)
    assert model.vprsearch_spec == {"model": "linear", "config": {"dim": 4}}
    assert full_precision_twin_config("linear", {"dim": 4})["weight_binarizer"] == "none"
    assert checks.allowed_config_keys("linear")["dim"] == 8
    with pytest.raises(ValueError, match="unknown config key"):
        build_model("linear", {"depth": 18})
    with pytest.raises(ValueError, match="unknown model 'nonet'"):
        config_keys("nonet")


def test_a_kind_registered_first_still_finds_the_built_in_kinds_before_it():
    # the built-in kinds are registered on the registry's first use, whatever that use is
    import subprocess
    import sys

    code = (
        "import vprsearch\n"
        "from vprsearch.registry.objectives import ObjectiveKind, objective_kinds\n"
        "vprsearch.register_objective_kind(ObjectiveKind(key='toy', names=lambda: ['a'], build=print))\n"
        "s = vprsearch.Space.from_dict({'name': 'm', 'objective': {'model': 'forestsnet'},"
        " 'params': {'lr': {'type': 'float', 'low': 0.1, 'high': 1}}})\n"
        "print(list(objective_kinds()), s.objective['score'])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "['model', 'function', 'toy'] bcr", out.stderr
