"""Multi-fidelity schedulers with epochs as the fidelity: SHA, ASHA, Hyperband.

Torch-free (numpy only). A scheduler decides *which trial trains to which epoch*; the
optimizer (any :class:`vprsearch.optimizers.base.Optimizer`) only proposes
configurations and is told one loss per configuration. The framework minimises a loss
throughout (a ``maximize`` score is negated before it gets here).

Rungs
-----
``r_k = min_epochs * eta^k`` capped at ``max_epochs``, for k = 0..K, where K is the
first k with ``min_epochs * eta^k >= max_epochs``; e.g. (1, 27, 3) -> 1, 3, 9, 27 and
(2, 20, 3) -> 2, 6, 18, 20. K is also Hyperband's ``s_max``.

Schedulers (``fidelity: {scheduler: ...}`` in the space file)
-------------------------------------------------------------
* ``sha`` -- synchronous successive halving (Jamieson & Talwalkar 2016, Algorithm 1;
  Li et al. 2018, JMLR 18(185), the inner loop of Algorithm 1): a bracket fills its
  bottom rung with ``n`` configurations (``n_configs``, default ``eta^K``); when every
  member of a rung has reported, the top ``max(1, floor(m / eta))`` of its m members
  are promoted to the next rung, the others are pruned for good. Brackets repeat.
* ``hyperband`` -- Li et al. 2018 (JMLR), Algorithm 1: brackets s = s_max..0, bracket s
  starts ``n_s = ceil((s_max + 1) / (s + 1) * eta^s)`` configurations at rung index
  ``K - s`` (resource ``R eta^-s``) and runs SHA from there; brackets run in turn and
  the cycle repeats. ``brackets: b`` keeps the b most aggressive ones (s = s_max ..
  s_max - b + 1), as Syne Tune's ``brackets`` does.
* ``asha`` -- asynchronous successive halving, Li et al. 2018 ("A System for Massively
  Parallel Hyperparameter Tuning", MLSys 2020), Algorithm 2 (promotion variant, minimum
  early-stopping rate 0): whenever a worker is free, look for rungs k = K-1..0 for a
  trial in the top ``floor(|rung k| / eta)`` of the results *seen so far* at rung k
  that is not yet promoted, and promote the best such one to rung k+1; if there is
  none, start a new configuration at the bottom rung. It never waits.
  Ties (equal losses) go to the earlier result at that rung.
* ``none`` -- full fidelity: every configuration trains ``max_epochs`` in one job.

Parallel workers in the synchronous schedulers: when no started bracket has a job to
hand out (its rung waits for stragglers), the next bracket starts, so workers never
idle (as Syne Tune's synchronous Hyperband does); with one worker the brackets run
strictly in turn.

Generation mode (population optimizers such as ROA): ``make_scheduler(spec,
generation=True)`` returns :class:`GenerationSHA` for any scheduler but ``none``:
each bracket is *one generation* -- every configuration the optimizer hands out until it
has nothing more to give (``decline(finished=False)``: it waits for its results) --
scored at the lowest rung and promoted by successive halving within the generation
(``max(1, floor(m / eta))`` per rung, so the generation's best reaches max_epochs).
The next generation starts only when the whole generation is final and told, because
the optimizer needs every result of a generation before it can propose the next.
ROA's evaluations map onto generations batch by batch: step (a) (the population points
whose loss ROA does not know) is one generation, and step (b) (the 2N points V_i, V'_i
of every agent in ``update: synchronous``; V_i, V'_i of one agent in ``sequential``) is
another. So each of ROA's 2-3 evaluations per agent per iteration costs at least
``min_epochs``, only the generation's best ones pay for ``max_epochs``, and ROA's
comparisons (``f(V') < f(V)``, the best) use the losses told below.

What the optimizer is told (:class:`Decision`, ``tell=True`` exactly once per trial)
-----------------------------------------------------------------------------------
* complete (reached ``max_epochs``): its loss at max_epochs;
* pruned at rung k with loss l: ``told_loss = hi + (K - k) * W + (l - lo)``, where lo,
  hi are the smallest and largest finite losses reported at any rung so far (this one
  included) and ``W = hi - lo`` (1 when that is 0). That is worse than every loss seen
  so far -- so worse than every complete trial -- and orders pruned trials
  lexicographically: a trial that reached a higher rung is better, within a rung the
  lower loss is better. It is the order Optuna's TPE gives pruned trials (complete
  first, then by (-step, value)) as one number, so it works for optimizers that compare
  losses (ROA's ``f(V') < f(V)``) and keeps the incumbent a full-fidelity trial. The
  caller tells it as an ``ok`` result with that loss (the trial itself is recorded as
  ``pruned``); the optimizer's flat penalty (``status: pruned``, equal for every pruned
  trial) would throw this order away.
* failed (``report(..., loss=None)`` or non-finite): ``told_loss=None``; tell it as
  ``failed`` (the optimizer's own penalty).

When: SHA/Hyperband/generation tell a trial when its rung is decided (pruned) or when
it completes. ASHA tells a trial the first time it stops: when it completes, or as soon
as it is not in the top ``floor(|rung| / eta)`` of its rung (paused); ASHA may promote a
paused trial later (Algorithm 2: the top set grows with the rung), which is handed out
as an ordinary promotion job and, when it completes, reported as ``complete`` with
``tell=False`` -- the optimizer was told once, at its first stop, which keeps
one-tell-per-candidate optimizers (and sequential ones that wait for a tell before the
next ask) working. ``pruned`` therefore lists ASHA's paused trials, which may still move
on; in the synchronous schedulers pruned is final.

Protocol (an event loop; any number of workers)
-----------------------------------------------
::

    job = sched.next_job()                  # None: nothing to do now (see sched.done)
    if job.config is None:                  # a new trial: ask the optimizer
        cands = optimizer.ask(1)
        if cands: sched.attach(job.trial_id, cand.to_dict())  # JSON-able
        else:     sched.decline(job.trial_id, finished=optimizer.finished)
    ... train job.config from epoch job.epochs_from (checkpoint) to job.epochs_to ...
    sched.report(job.trial_id, job.rung, loss)            # loss None: failed
    for d in sched.pop_decisions(): journal d; if d.tell: optimizer.tell(...)

A decline closes the bottom rung of the bracket being filled (it runs with fewer
configurations) and no new configuration is asked again before the next report. Trial
ids are the scheduler's own (0, 1, 2, ...; a declined id is not reused).
``state_dict()``/``load_state_dict()`` are JSON-able and restore identical behaviour.

Modules: :mod:`vprsearch.fidelity.spec` (the ``fidelity:`` block and its rungs),
:mod:`vprsearch.fidelity.base` (jobs, decisions and the scheduler base),
:mod:`vprsearch.fidelity.sync` (SHA, Hyperband, generation mode) and
:mod:`vprsearch.fidelity.asha` (ASHA); every name is importable from here as before.
"""

from __future__ import annotations

from typing import Any

from .asha import ASHA
from .base import FullFidelity, Scheduler
from .spec import (
    FidelitySpec,
)
from .sync import GenerationSHA, Hyperband, SuccessiveHalving

__all__ = ["GENERATION_OPTIMIZERS", "make_scheduler", "uses_generations"]

GENERATION_OPTIMIZERS = ("roa",)  # population optimizers: run in generation mode


def uses_generations(optimizer: Any) -> bool:
    """Population optimizers (a ``generational`` attribute, else ROA) use generations."""
    flag = getattr(optimizer, "generational", None)
    return bool(flag) if flag is not None else getattr(optimizer, "name", "") in GENERATION_OPTIMIZERS


def make_scheduler(
    spec: FidelitySpec | None, generation: bool = False, generation_size: int | None = None
) -> Scheduler:
    """The scheduler of ``spec`` (None or ``none``: :class:`FullFidelity`); with
    ``generation`` (population optimizers, e.g. ROA) :class:`GenerationSHA`."""
    spec = spec or FidelitySpec()
    if spec.scheduler == "none":
        return FullFidelity(spec)
    if generation:
        return GenerationSHA(spec, generation_size)
    return {"sha": SuccessiveHalving, "hyperband": Hyperband, "asha": ASHA}[spec.scheduler](spec)
