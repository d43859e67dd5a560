"""Schedulers against hand-worked brackets (eta 3, budgets 1..27), bookkeeping, state
round trips and bad input (vprsearch/fidelity/schedulers.py)."""

from __future__ import annotations

import json

import pytest

from vprsearch.fidelity.asha import ASHA
from vprsearch.fidelity.base import FullFidelity, pruned_told_loss
from vprsearch.fidelity.schedulers import make_scheduler
from vprsearch.fidelity.spec import FidelityError, FidelitySpec, check_fidelity, hyperband_brackets, make_rungs
from vprsearch.fidelity.sync import GenerationSHA, Hyperband, SuccessiveHalving


def spec(sched: str, lo: int = 1, hi: int = 27, eta: int = 3, **kw) -> FidelitySpec:
    return FidelitySpec.from_dict({"scheduler": sched, "min_epochs": lo, "max_epochs": hi, "eta": eta, **kw})


def run_serial(sched, loss, max_jobs=10_000, stop_new_after=None):
    """One worker: next_job -> (attach) -> report, until no job. ``loss(tid, epochs)``.
    Returns the jobs as (trial, rung, epochs_from, epochs_to) and all decisions."""
    jobs, decisions, new = [], [], 0
    for _ in range(max_jobs):
        job = sched.next_job()
        if job is None:
            break
        if job.config is None:
            if stop_new_after is not None and new >= stop_new_after:
                sched.decline(job.trial_id, finished=True)
                continue
            new += 1
            sched.attach(job.trial_id, {"id": job.trial_id})
        jobs.append((job.trial_id, job.rung, job.epochs_from, job.epochs_to))
        sched.report(job.trial_id, job.rung, loss(job.trial_id, job.epochs_to))
        decisions += sched.pop_decisions()
    return jobs, decisions


# ------------------------------------------------------------------ rungs, spec
def test_rungs_and_hyperband_brackets_eta3_1_to_27():
    s = spec("hyperband")
    assert s.rungs == [1, 3, 9, 27] and s.s_max == 3
    # (s, n_s, start rung index): n = 27, 12, 6, 4 at r = 1, 3, 9, 27
    assert hyperband_brackets(s) == [(3, 27, 0), (2, 12, 1), (1, 6, 2), (0, 4, 3)]
    assert [s.rungs[k] for _, _, k in hyperband_brackets(s)] == [1, 3, 9, 27]
    assert hyperband_brackets(spec("hyperband", brackets=2)) == [(3, 27, 0), (2, 12, 1)]
    assert make_rungs(2, 20, 3) == [2, 6, 18, 20]  # capped at max_epochs
    assert make_rungs(5, 5, 3) == [5]
    assert make_rungs(1, 16, 2) == [1, 2, 4, 8, 16]


def test_hyperband_bracket_sizes_and_epochs_by_hand():
    """Serial Hyperband, loss = trial id (lower id better): per bracket the jobs per
    rung are s=3: 27, 9, 3, 1; s=2: 12, 4, 1; s=1: 6, 2; s=0: 4 (Li et al. Table 1)."""
    sched = Hyperband(spec("hyperband"))
    jobs, _ = run_serial(sched, lambda t, e: float(t), max_jobs=40 + 17 + 8 + 4)
    per_rung = {}
    for t, rung, _, _ in jobs:
        bracket = 0 if t < 27 else 1 if t < 39 else 2 if t < 45 else 3
        per_rung.setdefault(bracket, []).append(rung)
    assert [per_rung[0].count(k) for k in range(4)] == [27, 9, 3, 1]
    assert [per_rung[1].count(k) for k in range(1, 4)] == [12, 4, 1]
    assert [per_rung[2].count(k) for k in range(2, 4)] == [6, 2]
    assert [per_rung[3].count(k) for k in range(3, 4)] == [4]
    # epochs, a promoted trial resuming from its checkpoint: 81, 78, 90, 108
    cost = {b: 0 for b in range(4)}
    for t, _, e0, e1 in jobs:
        cost[0 if t < 27 else 1 if t < 39 else 2 if t < 45 else 3] += e1 - e0
    assert cost == {0: 27 + 9 * 2 + 3 * 6 + 18, 1: 12 * 3 + 4 * 6 + 18, 2: 6 * 9 + 2 * 18, 3: 4 * 27}
    # complete: the best of s=3 and s=2, the best two of s=1, all four of s=0
    assert sorted(sched.complete) == [0, 27, 39, 40, 45, 46, 47, 48]
    # brackets start their new configurations at r = 1, 3, 9, 27
    first = {t: (e0, e1) for t, _, e0, e1 in jobs if e0 == 0}
    assert first[0] == (0, 1) and first[27] == (0, 3) and first[39] == (0, 9) and first[45] == (0, 27)


# ------------------------------------------------------------------ SHA by hand
SHA_R1 = [5, 3, 8, 1, 9, 2, 7, 4, 6]  # losses of trials 0..8 at epoch 1
SHA_R3 = {3: 2.5, 5: 0.5, 1: 1.5}  # the promoted three at epoch 3
SHA_R9 = {5: 0.2}


def sha_loss(t, e):
    return {1: lambda: SHA_R1[t], 3: lambda: SHA_R3[t], 9: lambda: SHA_R9[t]}[e]()


def test_sha_promotions_hand_built():
    sched = SuccessiveHalving(spec("sha", 1, 9))  # rungs 1, 3, 9; n = 9
    jobs, decisions = run_serial(sched, sha_loss, max_jobs=13)
    assert jobs == (
        [(t, 0, 0, 1) for t in range(9)]
        + [(3, 1, 1, 3), (5, 1, 1, 3), (1, 1, 1, 3)]  # top 3 in rank order
        + [(5, 2, 3, 9)]
    )
    assert sched.complete == {5: (9, 0.2)}
    assert sched.pruned == {0: (1, 5), 2: (1, 8), 4: (1, 9), 6: (1, 7), 7: (1, 4), 8: (1, 6), 1: (3, 1.5), 3: (3, 2.5)}
    # what the optimizer is told: pruned at rung 0 after the first rung (lo 1, hi 9,
    # W 8, K 2): 9 + 2*8 + (l - 1); at rung 1 (lo 0.5, hi 9): 9 + 8.5 + (l - 0.5)
    told = {d.trial_id: d.told_loss for d in decisions}
    assert told[0] == 9 + 16 + 4 and told[7] == 9 + 16 + 3
    assert told[1] == pytest.approx(18.5) and told[3] == pytest.approx(19.5)
    assert told[5] == 0.2
    assert all(d.tell for d in decisions) and len(decisions) == 9
    # lexicographic: complete < pruned at rung 1 < pruned at rung 0
    assert told[5] < told[1] < told[3] < min(told[t] for t in (0, 2, 4, 6, 7, 8))
    assert [d.status for d in decisions].count("complete") == 1


def test_sha_ties_go_to_the_earlier_member_and_next_bracket_starts():
    sched = SuccessiveHalving(spec("sha", 1, 9))
    jobs, _ = run_serial(sched, lambda t, e: 1.0 if t < 9 else 2.0, max_jobs=13)
    assert [j[0] for j in jobs[9:12]] == [0, 1, 2] and jobs[12] == (0, 2, 3, 9)
    job = sched.next_job()  # bracket 2 starts with a new config
    assert job.config is None and job.trial_id == 9 and job.epochs_to == 1


def test_sha_parallel_starts_next_bracket_instead_of_idling():
    sched = SuccessiveHalving(spec("sha", 1, 9))
    first = [sched.next_job() for _ in range(9)]
    for j in first:
        sched.attach(j.trial_id, {})
    for j in first[:8]:
        sched.report(j.trial_id, 0, float(j.trial_id))
    nxt = sched.next_job()  # rung 0 waits for trial 8: bracket 2
    assert nxt.config is None and nxt.trial_id == 9
    sched.attach(9, {})
    sched.report(8, 0, 8.0)
    assert sched.next_job().trial_id == 0  # bracket 1's promotions come first


def test_decline_closes_the_bottom_rung_and_waits_for_a_report():
    sched = SuccessiveHalving(spec("sha", 1, 9))
    jobs = [sched.next_job() for _ in range(4)]
    for j in jobs:
        sched.attach(j.trial_id, {})
    j5 = sched.next_job()
    sched.decline(j5.trial_id, finished=False)
    assert sched.next_job() is None  # nothing new before a report
    for j in jobs:
        sched.report(j.trial_id, 0, [3.0, 1.0, 2.0, 4.0][j.trial_id])
    # 4 members: max(1, 4 // 3) = 1 promoted, the best
    assert sched.next_job().trial_id == 1
    assert sorted(sched.pruned) == [0, 2, 3]
    assert sched.next_job().trial_id == 5  # a new bracket (id 4 not reused)


def test_failed_trials_are_never_promoted_and_are_told_failed():
    sched = SuccessiveHalving(spec("sha", 1, 3))  # rungs 1, 3; n = 3
    jobs, decisions = run_serial(sched, lambda t, e: [None, 2.0, 1.0][t], max_jobs=4)
    assert jobs[3] == (2, 1, 1, 3)
    d = {x.trial_id: x for x in decisions}
    assert d[0].status == "failed" and d[0].told_loss is None and sched.failed == [0]
    assert d[1].status == "pruned" and d[2].status == "complete"


# ------------------------------------------------------------------ ASHA by hand
ASHA_LOSS = {
    (0, 1): 5,
    (1, 1): 3,
    (2, 1): 4,
    (1, 3): 2,
    (3, 1): 3,
    (4, 1): 1,
    (4, 3): 1.5,
    (5, 1): 6,
    (6, 1): 3,
    (7, 1): 0.5,
    (7, 3): 0.8,
    (7, 9): 0.3,
    (8, 1): 3,
    (9, 1): 2.9,
    (9, 3): 0.9,
}


def test_asha_promotions_by_hand():
    """Rungs 1, 3, 9; eta 3; one worker. Worked by hand (floor(|rung| / 3) is the top):
    t0 5, t1 3: rung 0 too small, both paused (told pruned); t2 4: top 1 = {t1} -> t1
    to rung 1 (revived); t1 2 at rung 1: paused again; t3 3 ties t1 -> t1 (earlier)
    keeps the top; t4 1: top 1 = {t4} -> promoted; t4 1.5 at rung 1 paused; t5 6; t6 3
    (top 2 = {t4, t1}); t7 0.5 -> promoted, 0.8 at rung 1 (top 1 of 3) -> rung 2,
    complete 0.3; t8 3 (top 3 = {t7, t4, t1}); t9 2.9 joins the top 3 -> promoted, 0.9
    at rung 1 (t1 2, t4 1.5, t7 0.8, t9 0.9: top 1 = {t7}) -> paused."""
    sched = ASHA(spec("asha", 1, 9))
    jobs, decisions = run_serial(sched, lambda t, e: ASHA_LOSS[(t, e)], max_jobs=15)
    assert jobs == [
        (0, 0, 0, 1),
        (1, 0, 0, 1),
        (2, 0, 0, 1),
        (1, 1, 1, 3),
        (3, 0, 0, 1),
        (4, 0, 0, 1),
        (4, 1, 1, 3),
        (5, 0, 0, 1),
        (6, 0, 0, 1),
        (7, 0, 0, 1),
        (7, 1, 1, 3),
        (7, 2, 3, 9),
        (8, 0, 0, 1),
        (9, 0, 0, 1),
        (9, 1, 1, 3),
    ]
    seq = [(d.trial_id, d.status, d.epochs, d.tell) for d in decisions]
    assert seq == [
        (0, "pruned", 1, True),
        (1, "pruned", 1, True),
        (2, "pruned", 1, True),
        (1, "pruned", 3, False),
        (3, "pruned", 1, True),
        (4, "pruned", 3, True),
        (5, "pruned", 1, True),
        (6, "pruned", 1, True),
        (7, "complete", 9, True),
        (8, "pruned", 1, True),
        (9, "pruned", 3, True),
    ]
    assert sched.top_of(0) == [7, 4, 9]
    assert sched.complete == {7: (9, 0.3)}
    assert set(sched.pruned) == {0, 1, 2, 3, 4, 5, 6, 8, 9}
    # nothing to promote: a new configuration comes; the optimizer is finished
    assert sched.next_job().config is None
    sched.decline(10, finished=True)
    assert sched.done
    sched.close()
    assert sched.pop_decisions() == []


def test_asha_ties_go_to_the_earlier_result():
    sched = ASHA(spec("asha", 1, 9))
    jobs, decisions = run_serial(
        sched, lambda t, e: {0: 2.0, 1: 1.0, 2: 1.0}.get(t, 0.5) if e == 1 else 9.0, max_jobs=4
    )
    assert jobs[3] == (1, 1, 1, 3) and sched.top_of(0) == [1]  # t1 and t2 tie: t1
    # t1 is told at its first stop (rung 0), not again when paused at rung 1
    assert [(d.trial_id, d.tell) for d in decisions] == [(0, True), (1, True), (2, True), (1, False)]
    assert sched.in_top(0, 1) and not sched.in_top(0, 2)


def test_asha_promotes_from_the_highest_rung_first():
    sched = ASHA(spec("asha", 1, 9))
    jobs, _ = run_serial(sched, lambda t, e: float(t) if e == 1 else 1.0 / (t + 1), max_jobs=30)
    # the first promotion to rung 2 comes as soon as rung 1 holds 3 results
    r1 = [j for j in jobs if j[1] == 1]
    r2 = [j for j in jobs if j[1] == 2]
    i3 = jobs.index(r1[2])
    assert jobs[i3 + 1][1] == 2 and jobs[i3 + 1][0] == r2[0][0]


def test_asha_never_waits_with_parallel_workers():
    sched = ASHA(spec("asha", 1, 9))
    out = [sched.next_job() for _ in range(5)]
    assert all(j.config is None for j in out) and [j.trial_id for j in out] == list(range(5))


# ---------------------------------------------------------- generation, full
def test_generation_sha_one_bracket_per_generation():
    sched = make_scheduler(spec("asha", 1, 9), generation=True)
    assert isinstance(sched, GenerationSHA)
    jobs = []
    for _ in range(10):
        j = sched.next_job()
        sched.attach(j.trial_id, {})
        jobs.append(j)
    j = sched.next_job()
    sched.decline(j.trial_id, finished=False)  # the generation holds 10
    for j in jobs:
        sched.report(j.trial_id, 0, float(j.trial_id))
    assert sorted(sched.pruned) == list(range(3, 10))  # 10 -> 3 -> 1
    promoted = [sched.next_job() for _ in range(3)]
    assert [p.trial_id for p in promoted] == [0, 1, 2] and sched.next_job() is None
    for p in promoted:
        sched.report(p.trial_id, 1, float(p.trial_id))
    top = sched.next_job()
    assert top.trial_id == 0 and (top.epochs_from, top.epochs_to) == (3, 9)
    assert sched.next_job() is None  # no new generation before the end
    sched.report(0, 2, 0.0)
    assert sched.complete == {0: (9, 0.0)}
    assert sched.next_job().config is None  # the next generation
    tells = [d for d in sched.pop_decisions() if d.tell]
    assert sorted(d.trial_id for d in tells) == list(range(10))


def test_full_fidelity_trains_max_epochs_in_one_job():
    sched = make_scheduler(spec("none", 1, 27))
    assert isinstance(sched, FullFidelity)
    jobs, _ = run_serial(sched, lambda t, e: float(t), stop_new_after=3)
    assert jobs == [(t, 0, 0, 27) for t in range(3)] and sched.rungs == [27]
    assert sorted(sched.complete) == [0, 1, 2] and sched.done
    assert make_scheduler(None).rungs == [1]


def test_pruned_told_loss_is_worse_than_every_loss_and_lexicographic():
    lo, hi = -0.9, -0.2
    a = pruned_told_loss(-0.9, 2, 3, lo, hi)  # best loss, rung 2
    b = pruned_told_loss(-0.2, 2, 3, lo, hi)  # worst loss, rung 2
    c = pruned_told_loss(-0.9, 1, 3, lo, hi)  # best loss, rung 1
    assert hi < a < b <= c
    assert pruned_told_loss(1.0, 0, 2, 1.0, 1.0) == 1.0 + 2.0


# ------------------------------------------------------------------ state
def _loss(t, e):
    return ((t * 7919) % 101) / 101 - e / 100


@pytest.mark.parametrize("name", ["sha", "hyperband", "asha", "generation"])
def test_state_dict_round_trip_mid_bracket_continues_identically(name):
    def make():
        if name == "generation":
            return make_scheduler(spec("sha", 1, 27), generation=True, generation_size=14)
        return make_scheduler(spec(name, 1, 27))

    a = make()
    # two workers: keep one job in flight across the snapshot
    inflight = []

    def step(s, log):
        while len(inflight) < 2:
            j = s.next_job()
            if j is None:
                break
            if j.config is None:
                s.attach(j.trial_id, {"id": j.trial_id})
            inflight.append(j)
        j = inflight.pop(0)
        s.report(j.trial_id, j.rung, _loss(j.trial_id, j.epochs_to))
        log.append((j.trial_id, j.rung, j.epochs_from, j.epochs_to))
        log += [tuple(vars(d).values()) for d in s.pop_decisions()]

    log_a = []
    for _ in range(37):
        step(a, log_a)
    state = json.loads(json.dumps(a.state_dict(), allow_nan=False))
    saved = list(inflight)
    b = make()
    b.load_state_dict(state)
    key = lambda j: (j.trial_id, j.rung, j.epochs_from, j.epochs_to)
    assert [key(j) for j in b.running_jobs()] == [key(j) for j in saved]
    tail_a, tail_b = [], []
    for _ in range(120):
        step(a, tail_a)
    inflight[:] = saved
    for _ in range(120):
        step(b, tail_b)
    assert tail_a == tail_b and len(tail_a) > 120
    assert a.state_dict() == b.state_dict()


def test_state_of_another_scheduler_is_refused():
    a = make_scheduler(spec("asha"))
    with pytest.raises(ValueError, match="does not fit"):
        make_scheduler(spec("sha")).load_state_dict(a.state_dict())


def test_protocol_misuse():
    sched = make_scheduler(spec("asha", 1, 9))
    j = sched.next_job()
    with pytest.raises(ValueError, match="asking, expected running"):
        sched.report(j.trial_id, 0, 1.0)
    sched.attach(j.trial_id, {})
    with pytest.raises(ValueError, match="runs to rung 0, got rung 1"):
        sched.report(j.trial_id, 1, 1.0)
    with pytest.raises(ValueError, match="still running"):
        sched.close()


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "raw, key, what",
    [
        (
            {"scheduler": "asha", "min_epochs": 5, "max_epochs": 2},
            "fidelity.min_epochs",
            "must be <= max_epochs (2), got 5",
        ),
        ({"scheduler": "asha", "min_epochs": 1, "max_epochs": 9, "eta": 1}, "fidelity.eta", "integer >= 2"),
        ({"scheduler": "asha", "min_epochs": 1, "max_epochs": 9, "eta": 2.5}, "fidelity.eta", "integer >= 2, got 2.5"),
        ({"scheduler": "sha", "min_epochs": 1.5, "max_epochs": 9}, "fidelity.min_epochs", "integer"),
        ({"scheduler": "sha", "min_epochs": "1", "max_epochs": 9}, "fidelity.min_epochs", "integer"),
        ({"scheduler": "sha", "min_epochs": 1, "max_epochs": True}, "fidelity.max_epochs", "integer"),
        ({"scheduler": "sha", "min_epochs": 0, "max_epochs": 9}, "fidelity.min_epochs", ">= 1"),
        ({"scheduler": "bohb", "min_epochs": 1, "max_epochs": 9}, "fidelity.scheduler", "unknown scheduler 'bohb'"),
        ({"scheduler": "asha", "max_epochs": 9}, "fidelity.min_epochs", "missing"),
        ({"scheduler": "asha", "min_epochs": 1, "max_epochs": 9, "rungs": 3}, "fidelity.rungs", "unknown key"),
        (
            {"scheduler": "sha", "min_epochs": 1, "max_epochs": 9, "brackets": 2},
            "fidelity.brackets",
            "only for scheduler hyperband",
        ),
        (
            {"scheduler": "hyperband", "min_epochs": 1, "max_epochs": 9, "brackets": 4},
            "fidelity.brackets",
            "at most s_max + 1 = 3",
        ),
        (
            {"scheduler": "asha", "min_epochs": 1, "max_epochs": 9, "n_configs": 9},
            "fidelity.n_configs",
            "only for scheduler sha",
        ),
        ("asha", "fidelity", "must be a mapping"),
    ],
)
def test_bad_fidelity_blocks_are_one_line_naming_the_key(raw, key, what):
    with pytest.raises(FidelityError) as e:
        FidelitySpec.from_dict(raw, source="space.yaml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"space.yaml: {key}: ") and what in msg
    assert e.value.key == key


def test_fidelity_on_an_objective_without_epochs_is_refused():
    with pytest.raises(FidelityError) as e:
        check_fidelity(spec("asha"), objective_has_epochs=False, source="sphere.yaml")
    assert str(e.value).startswith("sphere.yaml: fidelity.scheduler: 'asha' needs an objective")
    assert "\n" not in str(e.value)
    check_fidelity(spec("asha"), objective_has_epochs=True)
    check_fidelity(spec("none"), objective_has_epochs=False)
    check_fidelity(None, objective_has_epochs=False)


def test_spec_round_trip():
    s = spec("hyperband", 2, 20, brackets=2)
    assert FidelitySpec.from_dict(s.to_dict()) == s and s.rungs == [2, 6, 18, 20]
    assert FidelitySpec.from_dict({}).scheduler == "none"
