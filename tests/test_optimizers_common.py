"""Properties every registered optimizer must have, driven through ask/tell directly.

Parametrised over ``available_optimizers()``, so optimizers added later (or by a
plugin) are checked too. An optimizer whose optional library is missing (Optuna,
cmaes) is skipped with the reason.

Checked for each: same seed -> same candidates; never more candidates than the
budget; candidates in the unit cube and decoded by the space; a JSON round trip of
``state_dict`` mid-run continues exactly like the uninterrupted run; failed results
are accepted. On the shifted Sphere (d 5, budget 300, 10 seeds) the median final
error is compared with random search's: asserted for the optimizers listed in
``EXPECTED_TO_BEAT_RANDOM``, recorded (printed, and checked complete) for the others.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from vprsearch.objectives.functions import function_objective
from vprsearch.optimizers import OptimizerError, Result, available_optimizers, make_optimizer
from vprsearch.space.core import Space

NAMES = list(available_optimizers())
ASK_SIZES = (1, 3, 2, 4)  # batch sizes, cycled
EXPECTED_TO_BEAT_RANDOM = {
    "nlopt:bobyqa",
    "nlopt:direct_l",
    "nlopt:neldermead",
    "nlopt:sbplx",
    "nlopt:cobyla",
    "nlopt:crs2_lm",
    "optuna:tpe",
    "optuna:cmaes",
}
SPHERE_DIM, SPHERE_BUDGET, SPHERE_SEEDS = 5, 300, 10


def _space(d: int, variant: str = "shifted", function: str = "sphere") -> Space:
    return Space.from_dict(
        {
            "name": "t",
            "objective": {"function": function, "variant": variant},
            "params": {"x": {"type": "float", "low": -5.0, "high": 5.0, "size": d}},
        }
    )


def _make(name: str, space: Space, seed: int, budget: int):
    try:
        return make_optimizer(name, space, seed=seed, budget=budget)
    except OptimizerError as e:  # an optional library (optuna, cmaes) is missing
        if "not installed" in str(e) or "needs" in str(e):
            pytest.skip(f"{name}: {e}")
        raise


def _drive(
    opt, objective, n_evals: int | None = None, step0: int = 0, fail_every: int = 0
) -> list[tuple[int, list[float], float]]:
    """Ask in batches of ASK_SIZES, tell each batch (in reverse order) at once.

    Returns [(id, x, loss)] in ask order; stops when the optimizer is finished or
    after ``n_evals`` candidates. ``fail_every`` > 0 tells every k-th one as failed.
    """
    out: list[tuple[int, list[float], float]] = []
    step, empty = step0, 0
    while not opt.finished and (n_evals is None or len(out) < n_evals):
        k = ASK_SIZES[step % len(ASK_SIZES)]
        if n_evals is not None:
            k = min(k, n_evals - len(out))
        step += 1
        cands = opt.ask(k)
        if not cands:
            # nothing is pending (every batch is told at once), so an empty ask must
            # mean "finished"; allow a bridged optimizer a few calls to notice.
            empty += 1
            assert empty < 5 or opt.finished, (
                f"{opt.name}: ask() keeps returning [] with nothing pending and finished=False"
            )
            continue
        empty = 0
        results = []
        for c in cands:
            loss = float(objective(c.params))
            failed = fail_every and (c.id + 1) % fail_every == 0
            results.append(Result(c, "failed") if failed else Result(c, "ok", loss))
            out.append((c.id, [float(v) for v in c.x], loss))
        opt.tell(results[::-1])
    return out


@pytest.fixture(params=NAMES)
def name(request):
    return request.param


def test_there_are_optimizers_to_check():
    assert "random" in NAMES and len(NAMES) >= 2, NAMES  # random is the baseline


def test_expected_names_exist_where_their_family_does():
    """A renamed variant must not silently drop out of EXPECTED_TO_BEAT_RANDOM."""
    families = {n.split(":")[0] for n in NAMES if ":" in n}
    missing = [n for n in EXPECTED_TO_BEAT_RANDOM if n.split(":")[0] in families and n not in NAMES]
    assert not missing, f"expected optimizers not registered: {missing}"


def test_same_seed_same_candidates_and_within_budget(name):
    space = _space(3)
    f = function_objective(space, seed=0)
    runs = []
    for _ in range(2):
        opt = _make(name, space, seed=42, budget=40)
        try:
            runs.append(_drive(opt, f))
            assert opt.n_asked <= 40
            assert opt.finished
            assert opt.ask(4) == []  # nothing past the budget
        finally:
            opt.close()
    assert 0 < len(runs[0]) <= 40
    assert [r[:2] for r in runs[0]] == [r[:2] for r in runs[1]]


def test_candidates_in_unit_cube_and_decoded(name):
    space = _space(4)
    f = function_objective(space, seed=1)
    opt = _make(name, space, seed=3, budget=30)
    try:
        seen = []
        while not opt.finished:
            cands = opt.ask(3)
            if not cands:
                break
            for c in cands:
                assert c.x.shape == (4,)
                assert np.all(c.x >= 0.0) and np.all(c.x <= 1.0), c.x
                assert c.params == space.decode(c.x)
                json.dumps(c.tag)  # tags are JSON-able
                seen.append(c.id)
            opt.tell([Result(c, "ok", f(c.params)) for c in cands])
        assert len(seen) == len(set(seen)) <= 30  # ids unique
    finally:
        opt.close()


def test_state_dict_json_round_trip_continues_identically(name):
    space = _space(3)
    f = function_objective(space, seed=2)
    a = _make(name, space, seed=9, budget=48)
    b = _make(name, space, seed=9, budget=48)
    try:
        first = _drive(a, f, n_evals=17)
        state = json.loads(json.dumps(a.state_dict()))
        b.load_state_dict(state)
        assert b.n_asked == a.n_asked and b.best_loss == a.best_loss
        rest_a = _drive(a, f, step0=100)
        rest_b = _drive(b, f, step0=100)
        assert len(first) == 17 or a.finished
        assert [r[:2] for r in rest_a] == [r[:2] for r in rest_b]
        assert len(first) + len(rest_a) <= 48
    finally:
        a.close()
        b.close()


def test_failed_results_are_accepted(name):
    space = _space(3)
    f = function_objective(space, seed=4)
    opt = _make(name, space, seed=5, budget=30)
    try:
        out = _drive(opt, f, fail_every=4)
        assert 0 < len(out) <= 30
        assert opt.best_loss == min(r[2] for r in out if (r[0] + 1) % 4)
    finally:
        opt.close()


# ------------------------------------------------ shifted Sphere vs random
def _final_error(job: tuple[str, int]) -> float | str:
    """Best error after SPHERE_BUDGET evaluations for (name, seed), or a skip reason."""
    name, seed = job
    space = Space.from_dict(
        {
            "name": "s",
            "objective": {"function": "sphere", "variant": "shifted"},
            "params": {"x": {"type": "float", "low": -100.0, "high": 100.0, "size": SPHERE_DIM}},
        }
    )
    f = function_objective(space, seed)  # a different shift per seed
    try:
        opt = make_optimizer(name, space, seed=seed, budget=SPHERE_BUDGET)
    except OptimizerError as e:
        return f"skipped: {e}"
    try:
        out = _drive(opt, f)
    finally:
        opt.close()
    return min(r[2] for r in out)


@pytest.fixture(scope="module")
def sphere_outcomes() -> dict[str, dict]:
    """name -> {median, random_median, beats, n_seeds} (or {skipped}).

    The (optimizer, seed) runs are independent and seeded, so they are spread over
    2 processes (TPE alone takes ~4 s per run) without changing any result.
    """
    jobs = [(n, s) for n in NAMES for s in range(SPHERE_SEEDS)]
    with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        values = list(pool.map(_final_error, jobs, chunksize=1))
    finals: dict[str, list] = {n: [] for n in NAMES}
    for (n, _), v in zip(jobs, values):
        finals[n].append(v)
    rnd = float(np.median(finals["random"]))
    out = {}
    for n, errs in finals.items():
        skipped = [e for e in errs if isinstance(e, str)]
        if skipped:
            out[n] = {"skipped": skipped[0]}
        else:
            med = float(np.median(errs))
            out[n] = {"median": med, "random_median": rnd, "beats": med < rnd, "n_seeds": len(errs)}
    print(f"\nshifted Sphere d={SPHERE_DIM}, budget {SPHERE_BUDGET}, {SPHERE_SEEDS} seeds: median final error")
    for n, o in out.items():
        tag = "expected" if n in EXPECTED_TO_BEAT_RANDOM else "recorded"
        print(f"  {n:20s} {o.get('median', o.get('skipped'))!s:>24} beats random: {o.get('beats')} ({tag})")
    return out


def test_sphere_vs_random(name, sphere_outcomes):
    o = sphere_outcomes[name]
    if "skipped" in o:
        pytest.skip(o["skipped"])
    if name in EXPECTED_TO_BEAT_RANDOM:
        assert o["beats"], (
            f"{name}: median error {o['median']:.4g} is not below random search's {o['random_median']:.4g}"
        )
    else:
        print(
            f"{name}: median {o['median']:.4g} vs random {o['random_median']:.4g} "
            f"-> beats random: {o['beats']} (recorded, not required)"
        )


def test_sphere_outcomes_complete(sphere_outcomes):
    assert set(sphere_outcomes) == set(NAMES)
    for _, o in sphere_outcomes.items():
        if "skipped" in o:
            continue
        assert o["n_seeds"] == SPHERE_SEEDS
        assert np.isfinite(o["median"]) and o["median"] >= 0.0
        assert o["beats"] == (o["median"] < o["random_median"])
    # random against itself never "beats" random: the comparison is strict.
    assert sphere_outcomes["random"]["beats"] is False
