"""One declarative option spec per optimizer, and the BatchedOptimizer base they share."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest

from vprsearch.optimizers.base import (
    BatchedOptimizer,
    OptimizerError,
    Result,
    available_optimizers,
    make_optimizer,
)
from vprsearch.optimizers.options import Option, integer
from vprsearch.space.core import Space


def space(d: int = 3) -> Space:
    return Space.from_dict(
        {
            "name": "t",
            "objective": {"function": "sphere"},
            "params": {"x": {"type": "float", "low": -1, "high": 1, "size": d}},
        }
    )


def test_every_optimizer_derives_defaults_and_docs_from_its_spec():
    for name, cls in available_optimizers().items():
        assert cls.option_defaults == {k: o.default for k, o in cls.option_spec.items()}, name
        assert cls.option_docs == {k: o.doc for k, o in cls.option_spec.items()}, name
        assert all(o.doc for o in cls.option_spec.values()), name


@pytest.mark.parametrize(
    ("name", "opts", "message"),
    [
        ("roa", {"n_agents": 2}, "optimizer 'roa': option n_agents must be an integer in [4, 10000] or null, got 2"),
        ("roa", {"frame": "polar"}, "optimizer 'roa': option frame must be one of ['centered', 'unit'], got 'polar'"),
        ("grid", {"order_seed": -1}, "optimizer 'grid': option order_seed must be an integer >= 0 or null, got -1"),
        ("nlopt:bobyqa", {"population": 10}, "optimizer 'nlopt': option population applies to"),
        (
            "mcmc",
            {"walkers": 5},
            "optimizer 'mcmc': option walkers must be an even integer >= 2*dim = 6 or null, got 5",
        ),
    ],
)
def test_option_errors_are_built_from_the_spec(name, opts, message):
    with pytest.raises(OptimizerError) as e:
        make_optimizer(name, space(), seed=0, budget=20, **opts)
    assert str(e.value).startswith(message)


class Pairs(BatchedOptimizer):
    """A toy: batches of two points; the second of each batch moves by the first's loss."""

    name = "pairs-test"
    option_spec: ClassVar[dict[str, Option]] = {"batches": Option(3, "how many batches", integer(1))}

    def __init__(self, space, *, seed, budget=None, **options):
        super().__init__(space, seed=seed, budget=budget, **options)
        self.seen: list[list[float]] = []
        self._open_batch(np.full((2, self.dim), 0.1))

    def _batch_done(self, points, answers):
        self.seen.append(list(answers))
        if len(self.seen) < self.options["batches"]:
            self._open_batch(np.clip(points + 0.1, 0, 1))

    def _done(self):
        return len(self.seen) >= self.options["batches"]


def test_a_batch_is_handed_out_in_any_sizes_and_told_in_any_order():
    opt = Pairs(space(2), seed=0)
    first = opt.ask(1)
    assert [c.tag for c in first] == [{"batch": 0, "slot": 0}]
    second = opt.ask(5)
    assert [c.tag for c in second] == [{"batch": 0, "slot": 1}] and opt.ask(1) == []
    opt.tell([Result(second[0], "ok", 2.0)])
    with pytest.raises(OptimizerError, match="was told twice"):
        opt.tell([Result(second[0], "ok", 2.0)])
    opt.tell([Result(first[0], "failed")])  # penalised: worse than every ok
    assert opt.seen == [[4.0, 2.0]]
    with pytest.raises(OptimizerError, match="not from the open batch 1"):
        opt.tell([Result(first[0], "ok", 1.0)])
    while not opt.finished:
        opt.tell([Result(c, "ok", 1.0) for c in opt.ask(2)])
    assert len(opt.seen) == 3 and opt.ask(2) == []
    with pytest.raises(OptimizerError, match="option batches must be an integer >= 1"):
        Pairs(space(2), seed=0, batches=0)
