"""ROA spends its budget: a study on a small discrete space (free repeats) ends with
exactly ``budget`` distinct evaluations, and its asks up to where ROA used to stop
(iteration T and the final evaluation) are bit-identical to the code before the
extension, for every mode (SHA-256 of the asks, recorded from that code).

Run as a script (``python tests/test_roa_budget.py``) to print the records; with
``PYTHONPATH`` at a checkout of the older code it prints the reference ones.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from vprsearch.space.core import Space
from vprsearch.study import Study

# The replay-like space: 4 x 4 x 3 = 48 configurations, as the Nordland grid table.
SPACE = {
    "name": "grid48",
    "objective": {"model": "forestsnet", "score": "recall@1", "direction": "maximize"},
    "params": {
        "lr": {"type": "categorical", "choices": [0.003, 0.006, 0.012, 0.03]},
        "batch_size": {"type": "categorical", "choices": [16, 32, 64, 128]},
        "depth": {"type": "categorical", "choices": [18, 34, 50]},
    },
}
MODES = {
    "default": {},
    "sequential": {"update": "sequential"},
    "original": {"update": "sequential", "clamp": "original", "best": "original"},
    "clamp_original": {"clamp": "original"},
    "best_original": {"best": "original"},
    "unit": {"frame": "unit"},
}
BUDGET = 16

# (asks before the extension, their SHA-256) per mode and seed, from the code before it
# (the run then ended there, with fewer than BUDGET distinct evaluations).
RECORDED: dict[tuple[str, int], tuple[int, str]] = {
    ("default", 0): (28, "ae71f35631d7c21f866d9bd451b132155ec23369c8afe4e535a905f74a70c356"),  # 7 distinct
    ("default", 1): (28, "ae4d644a4dea85264dd51fd44a2748e2ad3f7deeeb3b454df999da7e1f25721e"),  # 10 distinct
    ("default", 2): (27, "152a139c6061e05d18d0869056a9241be26940b707c799da864dc5e65e37eb3e"),  # 11 distinct
    ("sequential", 0): (27, "16c3ed9ea55bdb6f30fe7f24c475812fcb5eb453f4a4b55055924ad205e2166c"),  # 10 distinct
    ("sequential", 1): (25, "ddfd4c4509cbeb0c569be15c321e21de40e425a6fbac58276ea554ae23538b58"),  # 10 distinct
    ("sequential", 2): (25, "891f437f1cdb4688398a9fe11442461d084a197d521051a06e17aff5b47a8627"),  # 12 distinct
    ("original", 0): (28, "009000f74afaab4115741cfe07eec68317e49c92b9e5509358b83deccb4a9e06"),  # 10 distinct
    ("original", 1): (28, "f7d44caccab231577a722e3421639f89ad99047dde4733d58071f082582f5c11"),  # 9 distinct
    ("original", 2): (28, "0e13e569e0a4f51d81d8e31302b40f1f103d52fa841a38037e96573dd1338d63"),  # 11 distinct
    ("clamp_original", 0): (28, "ae71f35631d7c21f866d9bd451b132155ec23369c8afe4e535a905f74a70c356"),  # 7 distinct
    ("clamp_original", 1): (28, "41ee4e1af74635462e329a3a11698a2efbedca3dda846c5ec9327d00a8aff88c"),  # 10 distinct
    ("clamp_original", 2): (27, "ca8ab169fbb3e8579fff6d62f441aac9388ce2e59e57d4fb8d5ae367f82416cc"),  # 11 distinct
    ("best_original", 0): (28, "ae71f35631d7c21f866d9bd451b132155ec23369c8afe4e535a905f74a70c356"),  # 7 distinct
    ("best_original", 1): (28, "ae4d644a4dea85264dd51fd44a2748e2ad3f7deeeb3b454df999da7e1f25721e"),  # 10 distinct
    ("best_original", 2): (27, "152a139c6061e05d18d0869056a9241be26940b707c799da864dc5e65e37eb3e"),  # 11 distinct
    ("unit", 0): (27, "02c603d0ed1238308aa068cadce1bf35cca9de6b02b62c71175d5e9b1a1f7bd4"),  # 9 distinct
    ("unit", 1): (27, "a6102399686d7ecd5a3d9697a27f4700b4db9333584be63351b8a6390509da44"),  # 12 distinct
    ("unit", 2): (26, "c9c2f21260cf7858953bac441021fb121ee3b1c798ceda050743093b8cb202e9"),  # 14 distinct
}


def score(params: dict) -> float:
    """A smooth score on the grid with its best at lr 0.012, batch 32, depth 34."""
    lr, bs, depth = params["lr"], params["batch_size"], params["depth"]
    return 1.0 - (math.log10(lr) + 1.9) ** 2 - 0.05 * (math.log2(bs) - 5.2) ** 2 - {18: 0.1, 34: 0.0, 50: 0.3}[depth]


def run(mode: str, seed: int) -> Study:
    study = Study(
        Space.from_dict(SPACE),
        "roa",
        budget=BUDGET,
        seed=seed,
        objective=score,
        optimizer_options=MODES[mode],
        plots=False,
        test_best=False,
    )
    study.run()
    return study


def asks_hash(study: Study, k: int) -> str:
    """SHA-256 of the first ``k`` asks' unit-cube points (float64 bytes), in ask order."""
    xs = np.array([study.trials[n].x for n in sorted(study.trials)[:k]], dtype=np.float64)
    return hashlib.sha256(xs.tobytes()).hexdigest()


@pytest.mark.parametrize("mode", list(MODES))
def test_roa_spends_exactly_its_budget_on_a_discrete_space(mode):
    for seed in (0, 1, 2):
        study = run(mode, seed)
        assert study.n_evaluations == BUDGET, (mode, seed)
        k, digest = RECORDED[(mode, seed)]
        assert k < len(study.trials)  # the old code stopped before the budget was spent
        assert asks_hash(study, k) == digest, (mode, seed)
        assert study.optimizer.engine.t0 > 0  # ... and this one went on past T


# ask/tell on a 4-d float space, budget 200 (every ask before T): SHA-256 of all 200 asks,
# recorded from the code before the extension and before mode: adaptive
DIRECT = {
    "default": "886afea66c94a8c22b3f5ffabfbcc15df1f86d1b8ac1b9d1a884b83375627857",
    "sequential": "b668a4940b02531ef7af43f60d311baa2011a0d23cdf648c3900c3c6021ef6a5",
    "original": "3575454efbf97ac0cba95018a6ccf734493c799ec292bdf26dcc8756716edb5b",
    "clamp_original": "52aaae2ab238c7cc54d5273a7af6045d09b9819d1c7129badb82daf02885685b",
    "best_original": "bbbde2d4f7ab92ee96a2b5d9a948317fc7cf38e39fdfc65aaf51ebbfd98e18c2",
    "unit": "5af54e7fc3d5b12057038179f60d2f5a080acb857650e931a65faac8604c0feb",
}


@pytest.mark.parametrize("mode", list(MODES))
def test_every_standard_mode_asks_bit_for_bit_as_before(mode):
    from vprsearch.optimizers import Result, make_optimizer

    space = Space.from_dict(
        {
            "name": "t",
            "objective": {"function": "sphere"},
            "params": {"x": {"type": "float", "low": -5, "high": 5, "size": 4}},
        }
    )
    opt = make_optimizer("roa", space, seed=4, budget=200, **MODES[mode])
    xs = []
    while not opt.finished:
        cands = opt.ask(3)
        xs += [c.x for c in cands]
        opt.tell([Result(c, "ok", float(np.sum((c.x - 0.3) ** 2))) for c in cands])
    assert len(xs) == 200
    assert hashlib.sha256(np.array(xs).tobytes()).hexdigest() == DIRECT[mode]


def test_roa_ends_when_the_space_has_no_new_point_left():
    space = Space.from_dict({**SPACE, "params": {"depth": SPACE["params"]["depth"]}})  # 3 configurations
    study = Study(space, "roa", budget=10, seed=0, objective=score, plots=False, test_best=False)
    study.run()
    assert study.n_evaluations == 3  # every configuration, then only free repeats up to the cap
    assert study.optimizer.finished


if __name__ == "__main__":
    for m in MODES:
        for s in (0, 1, 2):
            st = run(m, s)
            n = len(st.trials)
            print(f'    ("{m}", {s}): ({n}, "{asks_hash(st, n)}"),  # {st.n_evaluations} distinct')
