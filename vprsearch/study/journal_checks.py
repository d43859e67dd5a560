"""A journal checked before a resume trusts it: the file, the trial numbering, every row.

A resume rebuilds the optimizer and the trials from the journal, so a damaged journal
would otherwise resume "fine" and go on from a wrong state. :func:`check_journal`
reads it read-only, before anything is written or locked, and refuses it with one
line naming what is wrong:

1. the file: SQLite's ``PRAGMA quick_check`` (every page and index well formed; the
   O(N) half of ``integrity_check``, without its slower cross-checks of each index);
2. the numbering: trial numbers are the optimizer's candidate ids, handed out from 0
   without a gap and never deleted by vprsearch below the newest state, so a gap
   (rows deleted by hand, a lost page) means the run's history is incomplete; the
   missing numbers are named;
3. each row, decoded with the run's own space: a known status, ``params`` with
   exactly the space's parameters and values each parameter allows, ``x`` a point of
   the unit cube of the space's dimension, numbers where numbers belong, metrics an
   object, a repeat pointing at an earlier trial; the trial is named;
4. the newest optimizer state: a JSON object with an integer ``next_id``.

The cost is one pass over the rows (a few µs each): about a second for 10^5 trials.
"""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path
from typing import Any

from ..journal.files import JournalError, sqlite_problem
from ..space.core import Space
from ..space.params import FloatParam
from ..status import FINISHED, TrialStatus

__all__ = ["check_journal", "number_ranges"]

_STATUSES = frozenset((*FINISHED, TrialStatus.RUNNING.value, TrialStatus.ASKED.value))
_COLUMNS = "number, params, x, seed, status, value, loss, metrics, attempts, repeat_of"
# params, x and metrics as one JSON array a row, built by SQLite: one json.loads per row
# (as Journal.trials reads them); a row whose array does not parse is decoded field by field
_BLOB = "'[' || params || ',' || x || ',' || COALESCE(NULLIF(metrics, ''), '{}') || ']'"


def number_ranges(numbers: list[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``'3-5, 9'`` (sorted input; at most 8 ranges, then a count)."""
    spans: list[list[int]] = []
    for n in numbers:
        if spans and n == spans[-1][1] + 1:
            spans[-1][1] = n
        else:
            spans.append([n, n])
    out = [str(a) if a == b else f"{a}-{b}" for a, b in spans]
    return ", ".join(out[:8]) + (f" and {len(out) - 8} more ranges" if len(out) > 8 else "")


def _damaged(path: Path, what: str) -> JournalError:
    return JournalError(
        f"{path}: {what}; the journal was changed outside vprsearch (or damaged) and cannot be "
        f"resumed exactly: start a new run, or repair the row and resume again"
    )


def check_journal(path: str | Path, space: Space) -> None:
    """Raise :class:`~vprsearch.journal.JournalError` (one line) unless the journal at
    ``path`` can be trusted for a resume of a run over ``space`` (see the module docstring)."""
    path = Path(path)
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=30)
        try:
            problems = [r[0] for r in db.execute("PRAGMA quick_check(5)")]
            if problems != ["ok"]:
                raise JournalError(sqlite_problem(path, sqlite3.DatabaseError("malformed: " + "; ".join(problems))))
            rows = db.execute(f"SELECT {_COLUMNS}, {_BLOB} FROM trials ORDER BY number").fetchall()
            # the candidates a resume submits again: those of the unfinished trials
            unfinished = db.execute(
                "SELECT number, candidate FROM trials WHERE status IN ('asked', 'running') ORDER BY number"
            ).fetchall()
            state = db.execute("SELECT n_told, state FROM states ORDER BY n_told DESC LIMIT 1").fetchone()
        finally:
            db.close()
    except sqlite3.Error as e:
        raise JournalError(sqlite_problem(path, e)) from None
    next_id = 0 if state is None else _check_state(path, state)
    _check_numbering(path, [r[0] for r in rows], next_id)
    check = _RowCheck(path, space)
    for row in rows:
        check(row)
    for number, candidate in unfinished:
        check.candidate(number, candidate)


def _check_numbering(path: Path, numbers: list[int], next_id: int) -> None:
    """Every number below the newest row's (and below the state's ``next_id``: each id the
    optimizer handed out was journaled with the state that counts it) must have its row."""
    top = max(numbers[-1] + 1 if numbers else 0, next_id)
    if len(numbers) == top and (not numbers or numbers[0] == 0):
        return
    present = set(numbers)
    missing = [n for n in range(top) if n not in present]
    if not missing:  # numbers outside 0..top-1: negative ones
        raise _damaged(path, f"trial number {numbers[0]} is negative")
    raise _damaged(
        path,
        f"trials {number_ranges(missing)} are missing ({len(missing)} of the numbers 0-{top - 1}): "
        f"their rows were deleted, so the run's history is incomplete",
    )


def _check_state(path: Path, state: tuple[Any, Any]) -> int:
    """The newest state's ``next_id`` (the state must be a JSON object with one)."""
    n_told, text = state
    try:
        s = json.loads(text)
    except (TypeError, ValueError):
        s = text
    if not isinstance(s, dict) or type(s.get("next_id")) is not int or not isinstance(s.get("impl", {}), dict):
        shown = repr(s)[:60]
        raise _damaged(path, f"the optimizer state saved after {n_told} tells is {shown}, not a vprsearch state")
    if s["next_id"] < 0:
        raise _damaged(path, f"the optimizer state saved after {n_told} tells has next_id {s['next_id']}")
    return int(s["next_id"])


def _number(v: Any) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v))


class _RowCheck:
    """One trial row against the run's space; raises :func:`_damaged` naming the trial."""

    def __init__(self, path: Path, space: Space):
        self.path, self.space = path, space
        self.names = space.names
        self.name_set = set(space.names)
        # each parameter's membership test; floats inlined (10^6 calls at 10^5 trials)
        self.checks = [(n, _membership(space[n])) for n in space.names]

    def __call__(self, row: tuple) -> None:
        number, params, x, seed, status, value, loss, metrics, attempts, repeat_of, blob = row
        decoded = _loads(blob)
        if isinstance(decoded, list) and len(decoded) == 3:
            p, u, m = decoded
        else:  # one of the three is not JSON: find which
            p, u, m = _loads(params), _loads(x), (_loads(metrics) if metrics not in (None, "") else {})
        problem = self._problem(number, params, x, seed, status, value, loss, metrics, attempts, repeat_of, p, u, m)
        if problem:
            raise _damaged(self.path, f"trial {number}: {problem}")

    def candidate(self, number: int, text: Any) -> None:
        """An unfinished trial's candidate (what the resume submits again): its own number,
        a point of the cube and the parameters of the run's space."""
        c = _loads(text)
        ok = (
            isinstance(c, dict)
            and c.get("id") == number
            and isinstance(c.get("x"), list)
            and len(c["x"]) == len(self.names)
            and _unit_point(c["x"])
            and isinstance(c.get("params"), dict)
            and c["params"].keys() == self.name_set
            and isinstance(c.get("tag", {}), dict)
        )
        if not ok:
            raise _damaged(self.path, f"trial {number}: its candidate {str(text)[:60]!r} is not one of this run's")

    def _problem(  # noqa: PLR0911 - one return per kind of damage
        self,
        number: int,
        params: Any,
        x: Any,
        seed: Any,
        status: Any,
        value: Any,
        loss: Any,
        metrics: Any,
        attempts: Any,
        repeat_of: Any,
        p: Any,
        u: Any,
        m: Any,
    ) -> str | None:
        if status not in _STATUSES:
            return f"status {status!r} is not one of {sorted(_STATUSES)}"
        if not isinstance(p, dict):
            return f"params {str(params)[:60]!r} is not a JSON object"
        if p.keys() != self.name_set:
            missing, unknown = sorted(self.name_set - p.keys()), sorted(p.keys() - self.name_set)
            return f"params {str(params)[:60]} do not match the run's space (missing {missing}, unknown {unknown})"
        for name, contains in self.checks:
            if not contains(p[name]):
                return f"params[{name!r}] = {p[name]!r:.40} is not a value the run's space allows"
        if not (isinstance(u, list) and len(u) == len(self.names) and _unit_point(u)):
            return f"x {str(x)[:60]} is not a point of [0, 1]^{len(self.names)}"
        for key, v in (("value", value), ("loss", loss)):
            if not _number(v):
                return f"{key} {v!r:.40} is not a finite number"
        if status == "ok" and repeat_of is None and value is None:
            return "status ok without a value"
        if type(seed) is not int or type(attempts) is not int or attempts < 0:
            return f"seed {seed!r:.30} and attempts {attempts!r:.30} must be integers"
        if not isinstance(m, dict):
            return f"metrics {str(metrics)[:60]!r} is not a JSON object"
        if repeat_of is not None and not (type(repeat_of) is int and 0 <= repeat_of < number):
            return f"repeat_of {repeat_of!r:.30} is not an earlier trial"
        return None


_BAD = object()


def _loads(text: Any) -> Any:
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return _BAD


def _unit_point(u: list) -> bool:
    """Every coordinate a number in [0, 1] (type test, min and max at C speed)."""
    return bool(u) and set(map(type, u)) <= _NUMBER_TYPES and min(u) >= 0.0 and max(u) <= 1.0


_NUMBER_TYPES = {float, int}


def _membership(prm: Any) -> Any:
    """``prm.contains``, with a float parameter's test inlined (bool excluded, as there)."""
    if not isinstance(prm, FloatParam):
        return prm.contains
    lo, hi = prm.low, prm.high
    return lambda v: (type(v) is float or type(v) is int) and lo <= v <= hi
