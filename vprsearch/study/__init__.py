"""The study driver: optimizer <-> executor <-> journal; budget, seeds, failures, resume.

One driver process owns the optimizer, the journal and the leaderboard; trials
run on an executor (``serial``, ``process`` or ``dask``). The framework minimises
``loss``; for a ``maximize`` objective ``loss = -value``.

* **Numbers and seeds.** A trial's number is the optimizer's candidate id (ask
  order, from 0), so a resumed optimizer asks the same numbers again; its seed
  derives from (run seed, number).
* **Repeats.** Identical decoded configurations are evaluated once: a repeat is
  answered from the first trial's result, recorded as a repeat, costs no compute
  and does not count as a new evaluation (the optimizer still spent an ask).
* **Budget.** At most ``budget`` new evaluations. The optimizer gets the same
  budget for its asks, plus one ask back for every repeat (up to 5x the budget in
  all), so repeats are free and never shorten a run.
* **Failures.** An exception, a non-finite score, a time-out or a dead worker is a
  trial with that status and reason; the optimizer is told per its own policy and
  the study goes on. ``max_failures`` consecutive non-ok trials stop it.
* **Journal and resume.** With a ``run_dir`` every ask, start, finish and the
  optimizer's ``state_dict`` after each tell go to ``journal.sqlite``.
  ``resume=True`` reloads the optimizer state, re-runs trials that had started but
  not finished (same parameters, same seed) and loses nothing that finished. The
  journal keeps the space's parameter order and :func:`run_space` gives back exactly
  the space a run started with (the order maps cube dimensions to parameters). A
  resume may raise the budget (never lower it).
* **One driver per run folder.** The driver holds an exclusive ``flock`` on the
  run folder itself from the moment it opens it until :meth:`Study.run` ends, and a
  lease in the journal that every commit checks (:mod:`~vprsearch.study.lock`); a
  second driver is refused with the holder's pid, deleting ``driver.lock`` (the pid,
  for people) changes nothing, and a driver whose journal is taken from under it
  stops without writing more. A resume checks the journal before it trusts it
  (:mod:`~vprsearch.study.journal_checks`).

The package's modules, one job each:

* :mod:`~vprsearch.study.core`: :class:`Study`, which composes the parts below and runs them;
* :mod:`~vprsearch.study.loop`: :class:`~vprsearch.study.loop.PlainLoop`, the loop (ask,
  de-duplicate, tell, budget, failure policy); :mod:`~vprsearch.study.fidelity_loop`:
  :class:`~vprsearch.study.fidelity_loop.FidelityLoop`, the multi-fidelity one;
* :mod:`~vprsearch.study.run_folder`: the run folder (lock, journal, resume checks,
  kept models, finish hooks); :mod:`~vprsearch.study.board`: ``leaderboard.json``;
* :mod:`~vprsearch.study.records`: what the parts share (settings, trials, clock, epochs);
  :mod:`~vprsearch.study.tasks`: a trial's task, its seed and its score;
* :mod:`~vprsearch.study.worker`: :func:`execute_trial`, what a worker runs;
* :mod:`~vprsearch.study.seeds`: :func:`trial_seed` and :func:`config_key`;
* :mod:`~vprsearch.study.trial`: :class:`Trial` and :class:`StudyError`;
* :mod:`~vprsearch.study.progress`: the terminal's progress line.

A space's own objective and its end-of-run report come from its objective kind
(:mod:`vprsearch.objectives.registry`); the worker and the run folder import them from
:mod:`vprsearch.objectives` directly.
"""

from __future__ import annotations

from ..errors import TrialFailed
from .core import Study
from .hooks import FINISH_HOOKS, register_finish_hook
from .resume import LOCK_FILE, default_run_dir, run_space
from .seeds import config_key, trial_seed
from .trial import StudyError, Trial
from .worker import execute_trial

__all__ = [
    "FINISH_HOOKS",
    "LOCK_FILE",
    "Study",
    "StudyError",
    "Trial",
    "TrialFailed",
    "config_key",
    "default_run_dir",
    "execute_trial",
    "register_finish_hook",
    "run_space",
    "trial_seed",
]
