"""The run journal: SQLite in WAL mode, written only by the driver, the run's source of truth.

Tables:

* ``meta(key, value)`` — JSON values: the resolved space, its fingerprint, the
  optimizer and its options, seed, budget, executor, workers, start time.
* ``trials(number, ...)`` — one row per trial number (= the optimizer's candidate
  id, so a resumed optimizer regenerates the same numbers). ``status`` moves
  ``asked -> running -> ok | failed | timeout | pruned``.
* ``events(id, time, kind, trial, payload)`` — every ask, start, finish, failure,
  repeat, retry and tell, in order.
* ``states(n_told, state)`` — the optimizer's ``state_dict`` after each tell. Only
  the newest two are kept: a state restores everything, and bridged optimizers
  (nlopt, mcmc) carry their whole answer log, so keeping all would grow
  quadratically.

A multi-fidelity run (:mod:`vprsearch.study.fidelity_loop`) adds two tables, made on
first use (a journal without them is an ordinary one):

* ``rungs(id, number, rung, epochs, from_epoch, status, value, loss, seconds, metrics,
  reason, worker, time)`` — every rung result, the trial's intermediate values, in order;
* ``fidelity_states(n, state)`` — after each rung result, the scheduler's and the
  optimizer's states and the loop's counters together (newest two kept), written in
  the same transaction as the rung, so a resume starts from a consistent point.

Each finish is written with its tell and the optimizer state that follows it, in
one transaction: a crash leaves the journal at a consistent point. In batch mode
(:meth:`Journal.batch`, the driver's loop) the records since the last
:meth:`Journal.flush` share one transaction, committed before the driver waits for
trials: a kill loses at most the records of that batch (never half a record), and
the journal is still one the resume logic reads as before.

The driver's lease (:mod:`.lease`, ``meta.driver``: pid, start time, token) is
checked inside every commit; a journal deleted, replaced or taken over rolls the batch
back and raises :class:`~.lease.LeaseLost`. SQLite errors become one line saying what
they are (:func:`~.files.sqlite_problem`: damage, a full disk, an I/O error).

Meta values keep their key order (no ``sort_keys``): the space's parameter order
is what maps the optimizer's unit-cube dimensions to parameters. Opening an
existing journal (or :func:`read_meta`) first checks that the file is a vprsearch
journal, read-only, so a foreign SQLite database is never given vprsearch tables.
"""

from __future__ import annotations

from .codec import clean as _clean, dumps as _dumps, scalar as _scalar
from .core import Journal
from .files import REQUIRED_META, JournalError, read_meta

__all__ = ["Journal", "JournalError", "read_meta", "REQUIRED_META"]
# the codec's names as the module had them (tests compare records against _dumps)
_PRIVATE = (_clean, _dumps, _scalar)
