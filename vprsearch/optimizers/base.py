"""The optimizer API: Candidate, Result, Optimizer, and the registry.

The framework always *minimises* a loss; a ``maximize`` objective is negated by
the framework before an optimizer sees it. Optimizers work on the unit cube
``[0, 1]^d`` only and never import torch.

Contract of :meth:`Optimizer.ask`: it returns at most ``n`` candidates (fewer is
allowed, e.g. at the end of a generation). An empty list means either "waiting
for results of candidates already asked" or "finished"; :attr:`Optimizer.finished`
tells them apart.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..counts import count_error
from ..errors import VprsearchError
from ..space.core import Space
from ..status import FINISHED
from .options import Option, option_error

__all__ = [
    "Candidate",
    "Result",
    "Optimizer",
    "BatchedOptimizer",
    "OptimizerError",
    "register_optimizer",
    "get_optimizer",
    "make_optimizer",
    "available_optimizers",
    "seed_sequence",
]

ENTRY_POINT_GROUP = "vprsearch.optimizers"


class OptimizerError(ValueError, VprsearchError):
    """Unknown optimizer, unknown option, or a bad option value."""


@dataclass
class Candidate:
    """A point the optimizer wants evaluated.

    ``x`` is the unit-cube vector [d]; ``params`` its decoded values; ``id`` is the
    optimizer's own sequence number (0, 1, 2, ... in ask order); ``tag`` is private,
    JSON-able data the optimizer needs back with the result (e.g. agent and phase).
    """

    x: np.ndarray
    params: dict[str, Any]
    id: int
    tag: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict:
        x = self.x
        xs = x.tolist() if type(x) is np.ndarray and x.dtype is _F64 else [float(v) for v in x]
        return {"x": xs, "params": self.params, "id": self.id, "tag": self.tag}

    @classmethod
    def from_dict(cls, d: dict) -> Candidate:
        return cls(np.asarray(d["x"], dtype=float), dict(d["params"]), int(d["id"]), dict(d.get("tag", {})))


_F64 = np.dtype(np.float64)  # numpy's one float64 dtype: an `is` test, not dtype.__eq__


@dataclass
class Result:
    """The outcome of one candidate: status in :data:`vprsearch.status.FINISHED` and the loss (ok only)."""

    candidate: Candidate
    status: str
    loss: float | None = None

    def __post_init__(self) -> None:
        if self.status not in FINISHED:
            raise ValueError(f"result status must be one of {FINISHED}, got {self.status!r}")
        if self.status == "ok":
            if self.loss is None or not math.isfinite(float(self.loss)):
                raise ValueError(
                    f"an 'ok' result needs a finite loss, got {self.loss!r}; report NaN/inf as status 'failed'"
                )
            self.loss = float(self.loss)

    def to_dict(self) -> dict:
        return {"candidate": self.candidate.to_dict(), "status": self.status, "loss": self.loss}

    @classmethod
    def from_dict(cls, d: dict) -> Result:
        return cls(Candidate.from_dict(d["candidate"]), d["status"], d.get("loss"))


def seed_sequence(seed: int, *keys: int) -> np.random.SeedSequence:
    """A SeedSequence derived from (seed, *keys): independent streams per purpose."""
    return np.random.SeedSequence([int(seed), *map(int, keys)])


class Optimizer(ABC):
    """Base class of every optimizer.

    Subclasses set ``name``, ``description`` (one line) and ``option_spec`` (option ->
    :class:`~.options.Option`: default, one-line doc, check), implement :meth:`_ask`,
    :meth:`_tell`, :meth:`_state` and :meth:`_load_state`, and document how they
    treat non-``ok`` results. ``option_defaults`` and ``option_docs`` are derived from
    the spec (a class may still give those two dicts instead, without checks). Every
    check runs on the options in use before the subclass's own ``__init__`` goes on.
    The default penalty (:meth:`penalised_loss`) makes a non-ok result worse than
    every ok result seen so far.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    option_spec: ClassVar[dict[str, Option]] = {}
    option_defaults: ClassVar[dict[str, Any]] = {}  # derived from option_spec
    option_docs: ClassVar[dict[str, str]] = {}  # derived from option_spec
    failure_policy: ClassVar[str] = (
        "a failed, timed-out or pruned trial counts as worse than every ok trial seen so far"
    )

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "option_spec" in cls.__dict__:
            cls.option_defaults = {k: o.default for k, o in cls.option_spec.items()}
            cls.option_docs = {k: o.doc for k, o in cls.option_spec.items()}
        elif "option_defaults" in cls.__dict__ or "option_docs" in cls.__dict__:
            cls.option_spec = {k: Option(v, cls.option_docs.get(k, "")) for k, v in cls.option_defaults.items()}

    def __init__(self, space: Space, *, seed: int, budget: int | None = None, **options: Any):
        unknown = [k for k in options if k not in self.option_defaults]
        if unknown:
            raise OptimizerError(
                f"optimizer {self.name!r}: unknown option(s) {unknown}; allowed: "
                f"{sorted(self.option_defaults) or 'none'}"
            )
        problem = None if budget is None else count_error("budget", budget, numpy_ints=True)
        if problem:
            raise OptimizerError(f"optimizer {self.name!r}: {problem}")
        self.space = space
        self.dim = space.dim
        self.seed = int(seed)
        self.budget = None if budget is None else int(budget)
        self.options = {**self.option_defaults, **options}
        self._check_options()
        self.rng = np.random.default_rng(seed_sequence(self.seed, 0))
        self.n_asked = 0
        self.n_told = 0
        self._next_id = 0
        self.worst_ok: float | None = None
        self.best_loss: float | None = None
        self.best_x: np.ndarray | None = None

    # ------------------------------------------------------------ public API
    def ask(self, n: int = 1) -> list[Candidate]:
        """Up to ``n`` candidates (never more, never past the budget)."""
        if n < 1:
            return []
        if self.budget is not None:
            n = min(n, self.budget - self.n_asked)
            if n <= 0:
                return []
        cands = self._ask(n)
        assert len(cands) <= n, f"{self.name} returned {len(cands)} > {n} candidates"
        self.n_asked += len(cands)
        return cands

    def tell(self, results: list[Result]) -> None:
        """Report results of earlier candidates (any order, any grouping)."""
        for r in results:
            if r.status == "ok":
                loss = r.loss
                assert loss is not None  # an ok Result always has a finite loss (__post_init__)
                if self.worst_ok is None or loss > self.worst_ok:  # max(), without its call
                    self.worst_ok = loss
                if self.best_loss is None or loss < self.best_loss:
                    self.best_loss, self.best_x = loss, np.array(r.candidate.x, dtype=float)
        self.n_told += len(results)
        self._tell(results)

    @property
    def budget_exhausted(self) -> bool:
        return self.budget is not None and self.n_asked >= self.budget

    @property
    def finished(self) -> bool:
        """True when no candidate will ever come again (budget spent or algorithm done)."""
        return self.budget_exhausted or self._done()

    def penalised_loss(self, r: Result) -> float:
        """The loss an optimizer uses for ``r``: its loss if ok, else worse than every ok.

        Penalty = worst ok loss seen + max(1, |worst ok|); 1e12 when none is seen yet.
        """
        if r.status == "ok":
            assert r.loss is not None  # an ok Result always has a finite loss (__post_init__)
            return float(r.loss)
        if self.worst_ok is None:
            return 1e12
        return self.worst_ok + max(1.0, abs(self.worst_ok))

    def state_dict(self) -> dict:
        """JSON-serialisable state that restores the exact same future behaviour."""
        return {
            "name": self.name,
            "seed": self.seed,
            "budget": self.budget,
            "options": self.options,
            "n_asked": self.n_asked,
            "n_told": self.n_told,
            "next_id": self._next_id,
            "worst_ok": self.worst_ok,
            "best_loss": self.best_loss,
            "best_x": None if self.best_x is None else self.best_x.tolist(),
            "rng": self.rng.bit_generator.state,
            "impl": self._state(),
        }

    def load_state_dict(self, state: dict, *, budget: int | None = None) -> None:
        """Restore a :meth:`state_dict`. ``budget``: a resume that raises the run's budget
        passes the new one (the saved budget plus the raise); the optimizer then asks on
        past its old end (:meth:`_budget_raised`), or raises :class:`OptimizerError`
        saying why it cannot."""
        if state.get("name") != self.name:
            raise OptimizerError(f"state of optimizer {state.get('name')!r} cannot be loaded into {self.name!r}")
        self.n_asked, self.n_told = state["n_asked"], state["n_told"]
        self.budget = state["budget"]  # the driver may have extended it (free repeats)
        self._next_id = state["next_id"]
        self.worst_ok, self.best_loss = state["worst_ok"], state["best_loss"]
        self.best_x = None if state["best_x"] is None else np.asarray(state["best_x"])
        self.rng.bit_generator.state = state["rng"]
        self._load_state(state["impl"])
        if budget is not None and self.budget is not None and budget > self.budget:
            if problem := count_error("budget", budget, numpy_ints=True):
                raise OptimizerError(f"optimizer {self.name!r}: {problem}")
            old, self.budget = self.budget, int(budget)
            self._budget_raised(old)

    def close(self) -> None:  # noqa: B027  (an optional hook: a no-op unless a subclass holds resources)
        """Release threads or other resources (bridged optimizers override)."""

    # ------------------------------------------------------------- helpers
    def _check_options(self) -> None:
        """Run each option's check (``option_spec``) on the value in use."""
        for key, spec in self.option_spec.items():
            if spec.check is None:
                continue
            problem = spec.check(self.options[key], self)
            if problem is not None:
                raise OptimizerError(option_error(self.name, key, problem, self.options[key]))

    def _candidate(self, x: np.ndarray, tag: dict | None = None) -> Candidate:
        """Clip ``x`` into the unit cube, decode it, and number it."""
        x = np.asarray(x, dtype=float).reshape(self.dim)
        # a finite sum means every entry is finite (a NaN or an inf would carry into
        # it); only a non-finite sum (or an overflow) needs the entry-wise check
        if not math.isfinite(x.sum()) and not np.isfinite(x).all():
            raise OptimizerError(f"optimizer {self.name!r} proposed a non-finite point {x.tolist()}")
        x = x.clip(0.0, 1.0)
        cid = self._next_id
        self._next_id += 1
        return Candidate(x, self.space.decode(x), cid, tag or {})

    # ------------------------------------------------------ for subclasses
    @abstractmethod
    def _ask(self, n: int) -> list[Candidate]: ...

    @abstractmethod
    def _tell(self, results: list[Result]) -> None: ...

    def _done(self) -> bool:
        return False

    def _state(self) -> dict:
        return {}

    def _load_state(self, state: dict) -> None:  # noqa: B027  (an optional hook, the pair of _state)
        pass

    def _budget_raised(self, old: int) -> None:  # noqa: B027  (an optional hook)
        """Called after :meth:`_load_state` when a resume raised ``self.budget`` from ``old``.

        The default does nothing: an optimizer whose asks are bounded only by
        ``self.budget`` (random, sobol) simply asks on. One whose plan was sized by the
        old budget, or whose library has stopped, continues it here, or raises
        :class:`OptimizerError` saying why it cannot (before the resume writes anything).
        """


class BatchedOptimizer(Optimizer):
    """An optimizer whose algorithm proposes a batch of points and moves on once all are told.

    ROA (one engine batch per step) and the bridged libraries (one objective call of
    nlopt or emcee per batch) share this bookkeeping. The open batch is handed out in
    :meth:`ask` calls of any size, in slot order; results come back in any order and
    grouping; when every slot is told, :meth:`_batch_done` gets the batch's points and
    answers in slot order and opens the next batch (or none).

    Candidates carry ``tag = {batch_tag[0]: b, batch_tag[1]: j}``: slot ``j`` of the
    ``b``-th batch (batches numbered from 0 in the order they were opened).

    Subclasses call :meth:`_open_batch` with the points of a new batch, implement
    :meth:`_batch_done`, and may override :meth:`_answer` (default: the penalised
    loss), :meth:`_batch_units` (points -> unit-cube vectors) and
    :meth:`_ensure_batch` (open a batch lazily; False when none will come). Their
    ``_state`` keeps the open batch in their own format; :meth:`_restore_batch` puts
    it back.
    """

    batch_tag: ClassVar[tuple[str, str]] = ("batch", "slot")

    def __init__(self, space: Space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)
        self._batch_points: Any = None  # the open batch's points [m] of [d]; None: none open
        self._decode_cache: tuple | None = None  # (points, clipped [m, d], decoded dicts) of the open batch
        self._batches_done = 0  # batches told in full (the open one's number)
        self._issued = 0  # slots of the open batch handed out so far
        self._answers: list[Any] = []  # per slot, what _answer gave (None until told)
        self._told: list[bool] = []
        self._n_told_open = 0  # True entries of _told: all(_told) per tell made a batch O(m^2)

    # ---------------------------------------------------------- subclass API
    def _open_batch(self, points: Any) -> None:
        """Make ``points`` (a sequence of [d] points, possibly empty) the open batch."""
        self._batch_points = points
        self._decode_cache = None  # decoded at its first ask (_decoded_batch)
        self._issued = 0
        self._answers = [None] * len(points)
        self._told = [False] * len(points)
        self._n_told_open = 0

    def _restore_batch(self, points: Any, issued: int, told: list[bool], answers: list[Any]) -> None:
        """Put back an open batch saved mid-way (its slots asked, told and answered)."""
        self._batch_points = points
        self._decode_cache = None
        self._issued = int(issued)
        self._told = [bool(t) for t in told]
        self._n_told_open = sum(self._told)
        self._answers = list(answers)

    @abstractmethod
    def _batch_done(self, points: Any, answers: list[Any]) -> None:
        """Every slot is told: advance the algorithm and open the next batch (or not)."""

    def _answer(self, result: Result) -> Any:
        """What a slot's result becomes for the algorithm (JSON-able)."""
        return self.penalised_loss(result)

    def _batch_units(self, points: Any) -> Any:
        """The unit-cube vectors of some of the open batch's points (default: as they are)."""
        return points

    def _ensure_batch(self) -> bool:
        """Called by ask: whether a batch is open (a subclass may open one lazily here)."""
        return self._batch_points is not None

    # ----------------------------------------------------------- Optimizer
    def _ask(self, n: int) -> list[Candidate]:
        if not self._ensure_batch():
            return []
        stop = min(len(self._batch_points), self._issued + n)
        if stop <= self._issued:
            return []
        xs, decoded = self._decoded_batch()
        kb, ks = self.batch_tag
        b = self._batches_done
        cands = []
        for j in range(self._issued, stop):
            params = decoded[j]
            if params is None:  # a non-finite point: the one-point path raises its error
                cands.append(self._candidate(self._batch_units(self._batch_points[j : j + 1])[0], {kb: b, ks: j}))
                continue
            # what _candidate gives for this point (clipped, decoded, numbered), decoded with its batch
            cands.append(Candidate(xs[j].copy(), params, self._next_id, {kb: b, ks: j}))
            self._next_id += 1
        self._issued = stop
        return cands

    def _decoded_batch(self) -> tuple[np.ndarray, list[dict[str, Any] | None]]:
        """The open batch's points clipped into the cube and decoded, all at once, at its first ask.

        Decoding the batch in numpy blocks (:meth:`Space.decode_block`, bit for bit
        :meth:`Space.decode`) costs a fraction of decoding its points one by one. Kept
        until another batch is opened or restored; a non-finite point decodes to None.
        """
        points = self._batch_points
        cache = self.__dict__.get("_decode_cache")
        if cache is not None and cache[0] is points:
            return cache[1], cache[2]
        m = len(points)
        xs = np.asarray(self._batch_units(points), dtype=float).reshape(m, self.dim)
        finite = np.isfinite(xs).all(axis=1)
        xs = np.where(finite[:, None], xs, 0.0).clip(0.0, 1.0)
        decoded: list[dict[str, Any] | None] = list(self.space.decode_block(xs)) if m else []
        if not finite.all():
            for j in np.flatnonzero(~finite).tolist():
                decoded[j] = None
        self._decode_cache = (points, xs, decoded)
        return xs, decoded

    def _tell(self, results: list[Result]) -> None:
        kb, ks = self.batch_tag
        b = self._batches_done
        for r in results:
            tag = r.candidate.tag
            j = tag.get(ks)
            if self._batch_points is None or tag.get(kb) != b or not isinstance(j, int) or not 0 <= j < self._issued:
                raise OptimizerError(
                    f"optimizer {self.name!r}: result for candidate {r.candidate.id} (tag "
                    f"{tag}) is not from the open batch {b} (it does not belong to the "
                    f"{self._issued} slot(s) asked so far)"
                )
            if self._told[j]:
                raise OptimizerError(f"optimizer {self.name!r}: candidate {r.candidate.id} (tag {tag}) was told twice")
            self._told[j] = True
            self._n_told_open += 1
            self._answers[j] = self._answer(r)
        if results and self._batch_points is not None and self._n_told_open == len(self._told):
            points, answers = self._batch_points, self._answers
            self._batch_points = None
            self._batches_done += 1
            self._batch_done(points, answers)

    @property
    def _outstanding(self) -> bool:
        """Whether some slot handed out is not told yet."""
        return self._batch_points is not None and not all(self._told[: self._issued])


# ------------------------------------------------------------------ registry
_REGISTRY: dict[str, type[Optimizer]] = {}
_FAMILIES: dict[str, type[Optimizer]] = {}
_entry_points_loaded = False
_BUILTIN_MODULES = ("roa", "grid", "random", "nlopt", "mcmc", "optuna")


def register_optimizer(name: str, *, family: bool = False) -> Callable[[type], type]:
    """Class decorator: register an optimizer under ``name``.

    With ``family=True``, ``name:<variant>`` resolves to the class with the option
    ``algorithm=<variant>`` (e.g. ``nlopt:direct_l``); the class lists its variants
    in a ``variants`` class attribute.
    """
    if not name or ":" in name:
        raise ValueError(f"optimizer name must be non-empty without ':', got {name!r}")

    def deco(cls: type) -> type:
        if not (isinstance(cls, type) and issubclass(cls, Optimizer)):
            raise TypeError(f"@register_optimizer({name!r}) needs an Optimizer subclass, got {cls!r}")
        cls.name = name
        (_FAMILIES if family else _REGISTRY)[name] = cls
        return cls

    return deco


def _load_builtins() -> None:
    import importlib

    for mod in _BUILTIN_MODULES:
        try:
            importlib.import_module(f"vprsearch.optimizers.{mod}")
        except ImportError as e:  # optional adapters (optuna) may lack their library
            if mod != "optuna" and not str(e).startswith("No module named 'vprsearch"):
                raise


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in _REGISTRY or ep.name in _FAMILIES:
            continue
        try:
            obj = ep.load()
        except Exception as e:  # a broken plugin must not break the others
            import warnings

            warnings.warn(f"optimizer plugin {ep.name!r} ({ep.value}) failed to load: {e}", stacklevel=1)
            continue
        if isinstance(obj, type) and issubclass(obj, Optimizer):
            if ep.name not in _REGISTRY and ep.name not in _FAMILIES:
                obj.name = obj.name or ep.name
                _REGISTRY[ep.name] = obj


def reload_entry_points() -> None:
    """Look for plugins again (after installing one in a running process)."""
    global _entry_points_loaded
    _entry_points_loaded = False
    _load_entry_points()


def available_optimizers() -> dict[str, type[Optimizer]]:
    """Every optimizer name that ``--optimizer`` accepts, family variants expanded."""
    _load_builtins()
    _load_entry_points()
    out = dict(_REGISTRY)
    for fam, cls in _FAMILIES.items():
        for v in getattr(cls, "variants", ()):
            out[f"{fam}:{v}"] = cls
    return dict(sorted(out.items()))


def get_optimizer(name: str) -> tuple[type[Optimizer], dict[str, Any]]:
    """Resolve a name to (class, implied options); unknown names list the known ones."""
    _load_builtins()
    if name not in _REGISTRY and name.split(":")[0] not in _FAMILIES:
        _load_entry_points()
    if name in _REGISTRY:
        return _REGISTRY[name], {}
    fam, _, variant = name.partition(":")
    if fam in _FAMILIES:
        cls = _FAMILIES[fam]
        variants = list(getattr(cls, "variants", ()))
        if not variant or variant not in variants:
            raise OptimizerError(
                f"unknown {fam} algorithm {variant!r} in {name!r}; known: {[f'{fam}:{v}' for v in variants]}"
            )
        return cls, {"algorithm": variant}
    raise OptimizerError(f"unknown optimizer {name!r}; known: {list(available_optimizers())}")


def make_optimizer(name: str, space: Space, *, seed: int, budget: int | None = None, **options: Any) -> Optimizer:
    """Instantiate a registered optimizer by name."""
    cls, implied = get_optimizer(name)
    opts = {**implied, **options}
    return cls(space, seed=seed, budget=budget, **opts)
