"""vprsearch's optimizers as a Ray Tune searcher: ``RemoraSearch`` (ROA by default, any by name).

::

    from ray import tune
    from vprsearch.integrations.ray import RemoraSearch

    tuner = tune.Tuner(
        trainable,
        param_space={"lr": tune.loguniform(1e-4, 1e-1), "layers": tune.randint(1, 9)},
        tune_config=tune.TuneConfig(search_alg=RemoraSearch(seed=0, budget=40), metric="loss", mode="min",
                                    num_samples=40),
    )
    tuner.fit()

The search space is a Ray Tune ``param_space`` (given to the ``Tuner``, which hands
it over in ``set_search_properties``, or to ``RemoraSearch(space=...)``), a
vprsearch :class:`~vprsearch.space.core.Space`, or the path of a space YAML file. Ray's
domains map as Ray's own Optuna searcher maps them: ``tune.uniform``,
``tune.loguniform``, ``tune.quniform`` (multiples of q), ``tune.randint`` and
``tune.lograndint`` (upper bound exclusive), ``tune.qrandint`` (multiples of q,
upper bound inclusive), ``tune.choice``; constants pass through; nested dicts are
flattened with ``/``. ``tune.randn``, ``tune.sample_from``, ``tune.grid_search`` and
the quantized log domains are refused with the parameter's name. With a vprsearch
space, a trial's config is ``space.config(params)``: the fixed settings and the
searched values.

``suggest`` hands out one candidate per trial and returns None (Tune asks again
later) while the rest of an ROA generation is still running; ``on_trial_complete``
tells the metric (negated for ``mode="max"``: vprsearch minimises), and an error
trial, or one without a finite metric, as ``failed``: the optimizer's penalty, worse
than every result seen. ``budget`` is the number of trials the optimizer plans for
(the Tuner's ``num_samples``); a finished optimizer starts again with a derived
seed. ``save`` / ``restore`` write and read the searcher's state (the optimizer's
JSON state, the trials in flight, the space) with pickle, as Ray's own searchers
do: restore only files you wrote.
"""

from __future__ import annotations

import math
import pickle
from pathlib import Path
from typing import Any

from ..space.core import Space
from .common import AskTellDriver, CubeCodec, IntegrationError, OuterParam

try:
    from ray.tune.search import Searcher
    from ray.tune.search.sample import Categorical, Float, Integer, LogUniform, Quantized, Uniform
    from ray.tune.search.variant_generator import parse_spec_vars
    from ray.tune.utils.util import unflatten_dict

    _RAY_ERROR: ImportError | None = None
except ImportError as e:  # the module imports without Ray; the searcher says what to install
    Searcher = object  # type: ignore[assignment,misc]
    _RAY_ERROR = e

__all__ = ["RemoraSearch", "ray_outer_param"]

STATE_VERSION = 1


def _on_grid(bound: float, q: float, inwards: Any) -> float:
    """``bound`` moved inwards onto the multiples of ``q`` (a bound on the grid up to
    rounding, 0.7 / 0.1 = 6.999..., stays where it is), as Ray's ``Quantized`` does."""
    k = bound / q
    return (round(k) if math.isclose(k, round(k)) else inwards(k)) * q


def ray_outer_param(name: str, domain: Any) -> OuterParam:
    """A Ray Tune domain as an :class:`OuterParam` (the conventions of the module docstring)."""
    sampler, q = domain.get_sampler(), None
    if isinstance(sampler, Quantized):
        sampler, q = sampler.sampler, sampler.q
    log = isinstance(sampler, LogUniform)
    if log and q is not None:
        raise IntegrationError(
            f"parameter {name!r}: a quantized log domain (tune.qloguniform, tune.qlograndint) "
            "is not supported; use tune.loguniform / tune.lograndint or a quantized linear one"
        )
    if isinstance(domain, Categorical) and isinstance(sampler, Uniform):
        return OuterParam(name, "categorical", choices=tuple(domain.categories))
    if isinstance(domain, Float) and isinstance(sampler, (Uniform, LogUniform)):
        if q is None:
            return OuterParam(name, "float", domain.lower, domain.upper, log)
        return OuterParam(
            name, "float", _on_grid(domain.lower, q, math.ceil), _on_grid(domain.upper, q, math.floor), step=q
        )
    if isinstance(domain, Integer) and isinstance(sampler, (Uniform, LogUniform)):
        if q is None:
            return OuterParam(name, "int", int(domain.lower), int(domain.upper) - 1, log)
        low, high = _on_grid(domain.lower, q, math.ceil), _on_grid(domain.upper, q, math.floor)
        return OuterParam(name, "int", int(low), int(high), step=int(q))
    raise IntegrationError(
        f"parameter {name!r}: {type(domain).__name__} with {sampler} sampling is not supported; "
        "use tune.uniform, loguniform, quniform, randint, lograndint, qrandint or choice"
    )


class _ParamSpaceCodec:
    """A Ray ``param_space`` on the cube: its domains searched, its constants passed through."""

    def __init__(self, param_space: dict):
        resolved, domains, grids = parse_spec_vars(param_space)
        if grids:
            names = ["/".join(map(str, path)) for path, _ in grids]
            raise IntegrationError(f"tune.grid_search cannot be searched by RemoraSearch: {names}")
        if not domains:
            raise IntegrationError("the param_space has no tune domain to search (tune.uniform, tune.choice, ...)")
        self.constants = {"/".join(map(str, path)): v for path, v in resolved}
        self.cube = CubeCodec([ray_outer_param("/".join(map(str, path)), d) for path, d in domains], name="ray")
        self.space = self.cube.space

    def config(self, inner: dict[str, Any]) -> dict:
        return unflatten_dict({**self.constants, **self.cube.outer(inner)})


class _SpaceCodec:
    """A vprsearch space: a trial's config is ``space.config(params)`` (fixed settings and params)."""

    def __init__(self, space: Space):
        self.space = space

    def config(self, inner: dict[str, Any]) -> dict:
        return self.space.config(inner)


def _codec(space: Any) -> _ParamSpaceCodec | _SpaceCodec:
    if isinstance(space, Space):
        return _SpaceCodec(space)
    if isinstance(space, (str, Path)):
        return _SpaceCodec(Space.from_yaml(space))
    if isinstance(space, dict):
        return _ParamSpaceCodec(space)
    raise IntegrationError(
        f"search space must be a Ray param_space dict, a vprsearch Space or a space YAML path, got {type(space).__name__}"
    )


class RemoraSearch(Searcher):
    """A Ray Tune ``Searcher`` running a vprsearch optimizer (default ``"roa"``; see the module docstring).

    ``space``: a Ray param_space dict, a vprsearch Space or a YAML path (or None: the
    Tuner's ``param_space``); ``metric``/``mode``: as for every Ray searcher (or from
    ``TuneConfig``); ``optimizer``: any vprsearch optimizer name; ``seed``, ``budget``
    and ``**options``: the optimizer's.
    """

    def __init__(
        self,
        space: Any = None,
        metric: str | None = None,
        mode: str | None = None,
        *,
        optimizer: str = "roa",
        seed: int = 0,
        budget: int | None = None,
        **options: Any,
    ):
        if _RAY_ERROR is not None:
            raise IntegrationError(
                "RemoraSearch needs Ray Tune, which is not installed: pip install vprsearch[ray]"
            ) from _RAY_ERROR
        if mode not in (None, "min", "max"):
            raise IntegrationError(f"mode must be 'min' or 'max', got {mode!r}")
        super().__init__(metric=metric, mode=mode)
        self.optimizer_name, self.seed, self.budget, self.options = optimizer, int(seed), budget, dict(options)
        self._codec: _ParamSpaceCodec | _SpaceCodec | None = None
        self._driver: AskTellDriver | None = None
        if space is not None:
            self._setup(space)

    def _setup(self, space: Any) -> None:
        self._codec = _codec(space)
        self._driver = AskTellDriver(
            self.optimizer_name, self._codec.space, seed=self.seed, budget=self.budget, options=self.options
        )

    # ------------------------------------------------------------ Ray API
    def set_search_properties(self, metric: str | None, mode: str | None, config: dict, **spec: Any) -> bool:
        """The Tuner's metric, mode and param_space; False when the searcher already has a space."""
        if self._driver is not None:
            return False
        self._setup(config)
        self._metric = metric or self._metric
        self._mode = mode or self._mode
        return True

    def suggest(self, trial_id: str) -> dict | None:
        """The next trial's config, or None while the optimizer waits for a generation's results."""
        if self._driver is None or self._codec is None:
            raise IntegrationError("RemoraSearch has no search space: give space=... or the Tuner's param_space")
        if self._metric is None or self._mode is None:
            raise IntegrationError("RemoraSearch needs metric and mode (RemoraSearch(...) or tune.TuneConfig)")
        cand = self._driver.ask(trial_id)
        return None if cand is None else self._codec.config(cand.params)

    def on_trial_complete(self, trial_id: str, result: dict | None = None, error: bool = False) -> None:
        """Tell the trial's metric; an error or a missing or non-finite metric is ``failed``."""
        if self._driver is None:
            return
        value = None if error or not result else result.get(self._metric)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            loss = float(value) if self._mode == "min" else -float(value)
            self._driver.tell(trial_id, "ok", loss)
        else:
            self._driver.tell(trial_id, "failed")

    def save(self, checkpoint_path: str) -> None:
        state = {
            "version": STATE_VERSION,
            "metric": self._metric,
            "mode": self._mode,
            "optimizer": self.optimizer_name,
            "seed": self.seed,
            "budget": self.budget,
            "options": self.options,
            "codec": self._codec,
            "driver": None if self._driver is None else self._driver.state_dict(),
        }
        with open(checkpoint_path, "wb") as f:
            pickle.dump(state, f)

    def restore(self, checkpoint_path: str) -> None:
        with open(checkpoint_path, "rb") as f:
            state = pickle.load(f)
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            raise IntegrationError(f"{checkpoint_path}: not a RemoraSearch state (version {STATE_VERSION})")
        self._metric, self._mode = state["metric"], state["mode"]
        self.optimizer_name, self.seed, self.budget = state["optimizer"], state["seed"], state["budget"]
        self.options, self._codec = state["options"], state["codec"]
        self._driver = None
        if self._codec is not None and state["driver"] is not None:
            self._driver = AskTellDriver(
                self.optimizer_name, self._codec.space, seed=self.seed, budget=self.budget, options=self.options
            )
            self._driver.load_state_dict(state["driver"])
