"""Is this a leaderboard? The loose shape check every reader runs and the full schema check.

:func:`check_leaderboard` needs nothing beyond the standard library and checks only
what readers (the terminal table, plots) rely on, so files of older or newer writers
still show; :func:`validate_leaderboard` checks the JSON Schema that ships in
``vprsearch/schemas/leaderboard.schema.json`` (with ``jsonschema``) and what a schema
cannot say.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

from ..status import LISTED
from .values import COUNT_KEYS, LeaderboardError

_EXPECTED = "a vprsearch leaderboard.json (an object with 'run', 'counts', 'best' and 'trials')"
_NUMBER = (int, float)
# what format_table / plots read from every trial (and from "best")
_SHOWN_TRIAL_KEYS = ("number", "status", "params", "value", "tiebreak_value", "seconds", "repeat_of")


def _kind(v: Any) -> str:
    """JSON name of a value's type, for messages."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    return {dict: "an object", list: "a list", str: "a string", int: "a number", float: "a number"}.get(
        type(v), type(v).__name__
    )


def _need(source: Any, where: str, value: Any, types: tuple, what: str) -> None:
    """Raise :class:`LeaderboardError` unless ``value`` is one of ``types`` (a bool only when asked)."""
    if isinstance(value, bool) and bool not in types or not isinstance(value, types):
        raise LeaderboardError(f"{source}: {where} is {_kind(value)}, expected {what} in {_EXPECTED}")


def _check_trial(source: Any, where: str, t: Any) -> None:
    """The keys of one trial (or ``best``) that readers show, each of the type they expect."""
    _need(source, where, t, (dict,), "a trial object")
    for key in _SHOWN_TRIAL_KEYS:
        if key not in t:
            raise LeaderboardError(f"{source}: {where} has no {key!r} key; expected a trial in {_EXPECTED}")
    _need(source, f"{where}.number", t["number"], (int,), "an integer")
    if t["status"] not in LISTED:
        raise LeaderboardError(
            f"{source}: {where}.status is {t['status']!r}, expected one of {list(LISTED)} in {_EXPECTED}"
        )
    for key in ("value", "tiebreak_value"):
        if t[key] is not None:
            _need(source, f"{where}.{key}", t[key], _NUMBER, "a number or null")
    _need(source, f"{where}.seconds", t["seconds"], _NUMBER, "a number")
    _need(source, f"{where}.params", t["params"], (dict,), "an object")
    if t["repeat_of"] is not None:
        _need(source, f"{where}.repeat_of", t["repeat_of"], (int,), "a trial number or null")


def _check_run(source: Any, run: Any) -> None:
    """The ``run`` block's keys that the table's header reads."""
    _need(source, "run", run, (dict,), "an object")
    for key in ("name", "score", "direction", "seed", "budget"):
        if key not in run:
            raise LeaderboardError(f"{source}: run has no {key!r} key; expected {_EXPECTED}")
    for key in ("name", "score", "direction"):
        _need(source, f"run.{key}", run[key], (str,), "a string")
    for key in ("space", "optimizer"):
        block = run.get(key)
        _need(source, f"run.{key}", block, (dict,), "an object with a 'name'")
        if "name" not in block:
            raise LeaderboardError(f"{source}: run.{key} has no 'name' key; expected {_EXPECTED}")
    if run.get("tiebreak") is not None:
        _need(source, "run.tiebreak", run["tiebreak"], (str,), "a string or null")


def check_leaderboard(lb: Any, source: Any = "leaderboard") -> None:
    """Check the shape every reader relies on (no jsonschema needed); raise
    :class:`LeaderboardError` with one line naming ``source``, the key and what is
    expected. Looser than :func:`validate_leaderboard` (keys no reader uses may be
    absent, extra keys are kept), so files of older or newer writers still show."""
    _need(source, "the top level", lb, (dict,), "an object")
    missing = [k for k in ("run", "counts", "best", "trials") if k not in lb]
    if missing:
        raise LeaderboardError(f"{source}: no {missing[0]!r} key; expected {_EXPECTED}")
    _check_run(source, lb["run"])
    counts = lb["counts"]
    _need(source, "counts", counts, (dict,), "an object")
    for key in COUNT_KEYS:
        if key not in counts:
            raise LeaderboardError(f"{source}: counts has no {key!r} key; expected {_EXPECTED}")
        _need(source, f"counts.{key}", counts[key], (int,), "an integer")
    if lb["best"] is not None:
        _check_trial(source, "best", lb["best"])
    _need(source, "trials", lb["trials"], (list,), "a list of trial objects")
    for i, t in enumerate(lb["trials"]):
        _check_trial(source, f"trials[{i}]", t)


# ------------------------------------------------------------------- schema
def load_schema() -> dict:
    """The JSON Schema (draft 2020-12) of ``leaderboard.json``, from the package data."""
    ref = resources.files("vprsearch").joinpath("schemas").joinpath("leaderboard.schema.json")
    return json.loads(ref.read_text(encoding="utf-8"))


def _consistency_problems(lb: dict) -> list[str]:
    """What a schema cannot say: the counts and the best agree with the trial list."""
    problems = []
    trials = lb["trials"]
    if lb["counts"]["trials"] != len(trials):
        problems.append(f"counts/trials: {lb['counts']['trials']} but the list holds {len(trials)} trials")
    if lb["best"] is not None:
        if lb["best"]["number"] not in {t["number"] for t in trials}:
            problems.append(f"best: trial {lb['best']['number']} is not in the trial list")
        if lb["best"]["repeat_of"] is not None:
            problems.append(f"best: trial {lb['best']['number']} is a repeat")
    return problems


def validate_leaderboard(lb: dict) -> None:
    """Raise :class:`LeaderboardError` listing every schema violation (and count/best mismatches).

    Needs ``jsonschema`` (in the ``test`` extra).
    """
    try:
        import jsonschema
    except ImportError:
        raise ImportError(
            "validate_leaderboard needs the 'jsonschema' package: "
            "pip install 'vprsearch[test]' (or pip install jsonschema)"
        ) from None
    validator = jsonschema.Draft202012Validator(load_schema())
    problems = [
        f"{'/'.join(str(p) for p in e.absolute_path) or '<root>'}: {e.message}"
        for e in sorted(validator.iter_errors(lb), key=lambda e: list(map(str, e.path)))
    ]
    if not problems:  # the consistency checks assume the schema's shape
        problems = _consistency_problems(lb)
    if problems:
        raise LeaderboardError("leaderboard breaks schema version 1:\n  " + "\n  ".join(problems))
