"""Tests of the thread bridge, ``nlopt:<algorithm>`` and ``mcmc`` (driven by ask/tell)."""

from __future__ import annotations

import json
import math
import threading

import numpy as np
import pytest

from vprsearch.optimizers.base import Candidate, OptimizerError, Result, seed_sequence
from vprsearch.optimizers.bridge import BridgedOptimizer, BridgeError, ReplayError
from vprsearch.optimizers.mcmc import McmcOptimizer
from vprsearch.optimizers.nlopt import NloptOptimizer
from vprsearch.space import Space

NLOPT = ["direct_l", "crs2_lm", "bobyqa", "neldermead", "sbplx", "cobyla", "esch", "isres"]
ALL = [f"nlopt:{a}" for a in NLOPT] + ["mcmc"]
STOCHASTIC_START = {"direct_l": False}  # DIRECT ignores the seed entirely


def space(d: int = 3) -> Space:
    return Space.from_dict(
        {
            "name": "t",
            "objective": {"model": "forestsnet", "score": "recall@1"},
            "params": {"x": {"type": "float", "low": -5, "high": 5, "size": d}},
        }
    )


def make(name: str, d: int = 3, seed: int = 0, budget: int | None = 60, **opts):
    if name == "mcmc":
        return McmcOptimizer(space(d), seed=seed, budget=budget, **opts)
    return NloptOptimizer(space(d), seed=seed, budget=budget, algorithm=name.split(":")[1], **opts)


def shifted_sphere(d: int):
    """sum (v - o)^2 on the box [-5, 5]^d, v = -5 + 10 u, a fixed off-centre optimum o."""
    o = np.linspace(-1.5, 1.75, d)
    return lambda u: float(np.sum((-5 + 10 * np.asarray(u) - o) ** 2))


def drive(opt, f, n_ask: int = 3, limit: int | None = None, reverse: bool = False):
    """Ask/tell until finished (or ``limit`` candidates); returns the candidates' x."""
    xs = []
    while not opt.finished and (limit is None or len(xs) < limit):
        k = n_ask if limit is None else min(n_ask, limit - len(xs))
        cands = opt.ask(k)
        if not cands:
            break
        xs.extend(c.x.copy() for c in cands)
        rs = [Result(c, "ok", f(c.x)) for c in cands]
        opt.tell(rs[::-1] if reverse else rs)
    return xs


def threads(opt) -> list[threading.Thread]:
    return [] if opt._bridge is None else [opt._bridge.thread]


# ------------------------------------------------------------------ contract
@pytest.mark.parametrize("name", ALL)
def test_same_seed_same_candidates_and_budget(name):
    f, base = shifted_sphere(3), threading.active_count()
    a, b = make(name, seed=7), make(name, seed=7)
    xa, xb = drive(a, f), drive(b, f)
    assert len(xa) == len(xb) and np.array_equal(np.array(xa), np.array(xb))
    assert a.n_asked <= 60 and len(xa) == a.n_asked
    # the budget is used up unless the library finished on its own
    assert a.n_asked == 60 or a._lib_done
    X = np.array(xa)  # [n, d]
    assert X.min() >= 0.0 and X.max() <= 1.0
    if STOCHASTIC_START.get(name.split(":")[-1], True):
        assert not np.array_equal(np.array(drive(make(name, seed=8), f))[:20], X[:20])
    assert threading.active_count() == base  # no thread left behind


@pytest.mark.parametrize("name", ALL)
def test_state_round_trip_mid_run(name):
    f = shifted_sphere(3)
    ref = np.array(drive(make(name, budget=60), f))  # the uninterrupted run
    assert len(ref) >= 55
    opt = make(name, budget=60)
    drive(opt, f, n_ask=3, limit=27)
    pending = opt.ask(3)  # asked, not told, when saved
    state = json.loads(json.dumps(opt.state_dict(), allow_nan=False))
    opt.close()
    assert not any(t.is_alive() for t in threads(opt))
    new = make(name, budget=60)
    new.load_state_dict(state)
    pending = [Candidate.from_dict(c.to_dict()) for c in pending]
    new.tell([Result(c, "ok", f(c.x)) for c in pending])
    rest = np.array(drive(new, f, limit=20))
    k = 27 + len(pending)
    assert np.array_equal(np.array([c.x for c in pending]), ref[27:k])
    assert np.array_equal(rest, ref[k : k + 20])
    new.close()


def test_replay_divergence_is_a_clear_error():
    f = shifted_sphere(3)
    opt = make("nlopt:bobyqa")
    drive(opt, f, limit=10)
    state = opt.state_dict()
    opt.close()
    state["impl"]["history"][4]["a"][0] += 1.0  # a different answer at step 4 (bobyqa: the 2d+1 start points are fixed)
    with pytest.raises(ReplayError, match=r"replay diverged at batch [5-9]: the library asked for"):
        make("nlopt:bobyqa").load_state_dict(state)


def test_results_out_of_order_within_a_batch():
    f = shifted_sphere(3)
    ref = drive(make("mcmc", budget=40), f, n_ask=100)
    opt = make("mcmc", budget=40)
    assert len(opt.ask(100)) == opt.walkers  # first batch: the initial ensemble
    assert opt.ask(1) == []  # waiting for that batch
    opt2 = make("mcmc", budget=40)
    got = drive(opt2, f, n_ask=100, reverse=True)  # every batch told back to front
    assert np.array_equal(np.array(got), np.array(ref))
    opt.close(), opt2.close()


def test_bad_tells_are_refused():
    f = shifted_sphere(3)
    opt = make("nlopt:sbplx")
    c = opt.ask(5)
    assert len(c) == 1  # nlopt asks one point at a time
    opt.tell([Result(c[0], "ok", f(c[0].x))])
    with pytest.raises(OptimizerError, match="not from the open batch"):
        opt.tell([Result(c[0], "ok", 1.0)])
    opt.close()


# ------------------------------------------------------------------ stopping
@pytest.mark.parametrize("name", ["nlopt:crs2_lm", "nlopt:bobyqa", "mcmc"])
def test_no_thread_after_budget_and_close(name):
    f, base = shifted_sphere(3), threading.active_count()
    opt = make(name, budget=25)
    drive(opt, f, n_ask=4)
    assert opt.finished and opt.n_asked == 25
    assert threading.active_count() == base and opt._bridge is None
    opt = make(name, budget=200)
    drive(opt, f, limit=15)
    (t,) = threads(opt)
    assert t.is_alive() and threading.active_count() == base + 1
    opt.close()  # the study stops early
    assert not t.is_alive() and threading.active_count() == base
    assert opt.finished and opt.ask(3) == []


def test_library_finishing_on_its_own():
    # without restarts bobyqa stops by itself (round-off) on a sphere long before 2000 evaluations
    f, base = shifted_sphere(2), threading.active_count()
    opt = make("nlopt:bobyqa", d=2, budget=2000, restarts=False)
    xs = drive(opt, f)
    assert opt.finished and opt._lib_done and len(xs) < 2000
    assert opt.nlopt_result is not None and threading.active_count() == base
    # with restarts (the default) it starts again from seeded points until the budget is spent
    again = make("nlopt:bobyqa", d=2, budget=2000)
    ys = drive(again, f)
    assert len(ys) == 2000 and again.finished and not again._lib_done and again.restarts >= 1
    # the first run is the run without restarts until it stalls: bobyqa's last points decode
    # (12 significant digits) to the optimum it asked already; restart 1 starts at its seeded x_1
    k = next(i for i, (x, y) in enumerate(zip(xs, ys)) if not np.array_equal(x, y))
    assert k > 30 and again._runs[0] == -5  # nlopt's FORCED_STOP: the stall
    assert np.array_equal(ys[k], np.random.default_rng(seed_sequence(0, 3, 1)).random(2))
    assert again.best_loss <= opt.best_loss and threading.active_count() == base


class _Raising(BridgedOptimizer):
    """A toy library: evaluates 0.1, 0.2, ... and raises on a loss above 10."""

    name = "toy"

    def _run_library(self, evaluate):
        for k in range(1, 100):
            if evaluate([np.full(self.dim, k / 100)])[0] > 10:
                raise ArithmeticError("loss above 10")

    def _answer(self, result):
        return self.penalised_loss(result)


def test_library_error_is_reraised_in_the_driver():
    base = threading.active_count()
    opt = _Raising(space(2), seed=0, budget=50)
    losses = iter([1.0, 2.0, 11.0])
    drive(opt, lambda u: next(losses), limit=3)
    assert threading.active_count() == base  # the worker ended with the error
    with pytest.raises(BridgeError, match="ArithmeticError: loss above 10.*after 3"):
        opt.ask(1)
    assert not opt.finished


def test_mcmc_loss_that_overflows_log_p_raises():
    base = threading.active_count()
    opt = make("mcmc", budget=100, temperature=1e-300)
    cands = opt.ask(100)
    opt.tell([Result(c, "ok", -1e10 if c.id == 3 else 1.0) for c in cands])
    with pytest.raises(BridgeError, match="overflowed"):
        opt.ask(5)
    assert threading.active_count() == base


def test_nlopt_invalid_population_raises_at_first_ask():
    base = threading.active_count()
    opt = make("nlopt:crs2_lm", d=5, population=3)  # CRS2 needs more than d + 1
    with pytest.raises(BridgeError, match="invalid_argument"):
        opt.ask(1)
    assert threading.active_count() == base


# ---------------------------------------------------------- option checking
@pytest.mark.parametrize(
    "name,opts,match",
    [
        ("nlopt:bobyqa", {"population": 10}, "population"),
        ("nlopt:bobyqa", {"x0": [0.5, 2.0, 0.5]}, "x0"),
        ("nlopt:bobyqa", {"initial_step": -1}, "initial_step"),
        ("mcmc", {"walkers": 5}, "walkers"),
        ("mcmc", {"walkers": 4}, "walkers"),
        ("mcmc", {"moves": "kde"}, "moves"),
        ("mcmc", {"temperature": 0}, "temperature"),
    ],
)
def test_bad_options(name, opts, match):
    with pytest.raises(OptimizerError, match=match):
        make(name, **opts)


def test_nlopt_x0_and_registry():
    from vprsearch.optimizers import available_optimizers, make_optimizer

    names = available_optimizers()
    for a in NLOPT:
        assert names[f"nlopt:{a}"] is NloptOptimizer
    assert names["mcmc"] is McmcOptimizer
    opt = make_optimizer("nlopt:neldermead", space(3), seed=0, budget=5, x0="center")
    assert np.array_equal(opt.ask(1)[0].x, [0.5, 0.5, 0.5])  # NM evaluates x0 first
    opt.close()
    r = make("nlopt:neldermead", seed=4)
    assert np.array_equal(r.ask(1)[0].x, r._x0) and not np.allclose(r._x0, 0.5)
    r.close()


def test_nlopt_seed_is_per_thread():
    # two stochastic runs interleaved in one process give their solo sequences
    f = shifted_sphere(3)
    solo = [np.array(drive(make("nlopt:isres", seed=s), f)) for s in (1, 2)]
    a, b = make("nlopt:isres", seed=1), make("nlopt:isres", seed=2)
    xa, xb = [], []
    while not (a.finished and b.finished):
        for opt, xs in ((a, xa), (b, xb)):
            for c in opt.ask(1):
                xs.append(c.x)
                opt.tell([Result(c, "ok", f(c.x))])
    assert np.array_equal(np.array(xa), solo[0]) and np.array_equal(np.array(xb), solo[1])


# ------------------------------------------------------- failure policies
def test_failed_trials_policies():
    f = shifted_sphere(3)
    opt = make("nlopt:cobyla")
    c0 = opt.ask(1)[0]
    opt.tell([Result(c0, "ok", 4.0)])
    c1 = opt.ask(1)[0]
    opt.tell([Result(c1, "failed")])
    assert opt.state_dict()["impl"]["history"][1]["a"] == [4.0 + 4.0]  # worst + max(1, |worst|)
    opt.close()
    m = make("mcmc")
    cands = m.ask(100)
    m.tell([Result(c, "failed" if c.id == 0 else "ok", None if c.id == 0 else f(c.x)) for c in cands])
    assert m.state_dict()["impl"]["history"][0]["a"][0] is None
    assert m._log_prob(np.zeros(3), None) == -math.inf
    m.close()


# ------------------------------------------------------------------ mcmc
def test_mcmc_log_prob_temperature_and_acceptance():
    f = shifted_sphere(3)
    m = make("mcmc", budget=200)
    assert m.walkers == 8  # max(2*3, 8)
    assert make("mcmc", d=5).walkers == 10
    first = m.ask(100)
    m.tell([Result(c, "ok", f(c.x)) for c in first])
    losses = np.array([f(c.x) for c in first])
    assert m.temperature == pytest.approx(0.1 * losses.std())  # temperature_scale * std
    # log p(z) = -loss/T + sum log(u (1 - u)), u = sigmoid(z)
    z = np.array([0.3, -1.2, 2.0])
    u = 1 / (1 + np.exp(-z))
    want = -2.5 / m.temperature + np.sum(np.log(u * (1 - u)))
    assert m._log_prob(z, 2.5) == pytest.approx(want, rel=1e-12)
    xs = [c.x for c in first] + drive(m, f)
    assert 0.0 < m.acceptance_fraction < 1.0
    assert m.best_loss == min(f(x) for x in xs)  # best-so-far over every evaluation
    fixed = make("mcmc", temperature=2.5)
    fixed.tell([Result(c, "ok", f(c.x)) for c in fixed.ask(100)])
    assert fixed.temperature == 2.5
    fixed.close()


# ------------------------------------------------------- against random search
def test_beats_random_search_on_shifted_sphere(capsys):
    """5-d shifted sphere, budget 300, 10 seeds: median best vs random search's median.

    Asserted where it holds clearly (measured: 1e-31 .. 0.9 against 3.8); esch
    (3.1, a narrow win) and isres (3.9, no win) — population methods that spend 300
    evaluations on a few generations — are only recorded in the printed table.
    """
    d, budget, seeds = 5, 300, range(10)
    f = shifted_sphere(d)
    rand = np.median([min(f(u) for u in np.random.default_rng(s).random((budget, d))) for s in seeds])
    expect_win = {
        "nlopt:direct_l",
        "nlopt:crs2_lm",
        "nlopt:bobyqa",
        "nlopt:neldermead",
        "nlopt:sbplx",
        "nlopt:cobyla",
        "mcmc",
    }
    lines, wins = [f"random search median best {rand:.3g}"], {}
    for name in ALL:
        best = []
        for s in seeds:
            opt = make(name, d=d, seed=s, budget=budget)
            drive(opt, f, n_ask=8)
            opt.close()
            best.append(opt.best_loss)
        med = float(np.median(best))
        wins[name] = med < rand
        lines.append(f"{name:18s} median best {med:.3g}  beats random: {wins[name]}")
    with capsys.disabled():
        print("\n" + "\n".join(lines))
    for name in expect_win:
        assert wins[name], f"{name} no longer beats random search: {lines}"
