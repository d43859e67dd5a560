"""A leaderboard on disk: written atomically as strict JSON, one trial a line; read back checked.

Readers never see a half-written file, and a file that is not a leaderboard is
reported in one line naming it (:func:`read_leaderboard`), never as a KeyError
half-way through a table.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

from ..fileio import atomic_write_text, json_clean
from .checks import check_leaderboard
from .values import LeaderboardError


def write_leaderboard(
    leaderboard: dict, path: str | Path, *, clean: bool = True, lines: Mapping[int, str] | None = None
) -> Path:
    """Write strict JSON (indent 1, NaN/inf -> null) atomically (:mod:`vprsearch.fileio`).

    Readers never see a half-written file: they get the old one or the new one. The
    file gets the mode of any other file we create (0666 less the umask, so 0644
    usually). ``clean=False`` skips the strict-JSON copy for a dict that should be one
    already (the study's rewrites of what it read from its journal); should a NaN or
    a numpy value be left in it after all, the copy is made then, so a rewrite never
    fails and never writes a NaN. ``lines``: trial lines made already (:func:`leaderboard_text`).
    """
    path = Path(path)
    if clean:
        text = leaderboard_text(json_clean(leaderboard), lines)
    else:
        try:
            text = leaderboard_text(leaderboard, lines)
        except (TypeError, ValueError):  # a NaN or a numpy value after all: clean it, never fail
            text = leaderboard_text(json_clean(leaderboard))
    atomic_write_text(path, text)
    return path


def trial_line(trial: dict) -> str:
    """One trial's line in the file: strict JSON with json's default separators."""
    return _LINE.encode(trial)


# built once: json.dumps with a keyword builds an encoder per call, and there is a call a trial
_LINE = json.JSONEncoder(allow_nan=False)


def leaderboard_text(lb: dict, lines: Mapping[int, str] | None = None) -> str:
    """The file's text: the blocks indented by 1 as before, each trial on one line.

    ``json.dumps(indent=...)`` takes json's pure-Python encoder, ~10x slower than
    its C one; a trial on a line of its own is the C encoder's work and still reads
    (and greps) one trial at a time, so a 100 000-trial leaderboard is written in
    seconds. The text parses to the same object as ``json.dumps(lb, indent=1)``.

    ``lines``: trial number -> that trial's :func:`trial_line`, made already (the run's
    board keeps the lines of finished trials between rewrites, so a rewrite joins
    them instead of encoding every trial again); a trial not in it is encoded here.
    """
    parts = []
    have = lines or {}
    for key, value in lb.items():
        name = json.dumps(key)
        if key == "trials" and isinstance(value, list) and value:
            if have:
                rows = ",\n".join("  " + (have.get(t["number"]) or trial_line(t)) for t in value)
            else:  # any list: a hand-made leaderboard's trials may lack a number
                rows = ",\n".join("  " + trial_line(t) for t in value)
            parts.append(f" {name}: [\n{rows}\n ]")
        else:
            block = json.dumps(value, indent=1, allow_nan=False).replace("\n", "\n ")
            parts.append(f" {name}: {block}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def read_leaderboard(path: str | Path, check: bool = True) -> dict:
    """Load a run's ``leaderboard.json`` (``path``: the file or its run folder).

    With ``check`` (the default) its shape is checked by :func:`check_leaderboard`,
    so readers (the terminal table, plots) never fail half-way with a KeyError on a
    foreign or hand-edited file. Raises ``FileNotFoundError`` when there is no
    file and :class:`LeaderboardError` (one line, naming the file) otherwise; the
    full schema check is :func:`validate_leaderboard`.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "leaderboard.json"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"no leaderboard at {path}") from None
    except UnicodeDecodeError as e:
        raise LeaderboardError(
            f"{path}: not UTF-8 text (byte offset {e.start}); expected a vprsearch leaderboard.json"
        ) from None
    except OSError as e:
        raise LeaderboardError(f"{path}: cannot read the leaderboard ({e.strerror or e})") from None
    try:
        lb = json.loads(text)
    except json.JSONDecodeError as e:
        raise LeaderboardError(f"{path} is not valid JSON: {e}") from None
    except RecursionError:
        raise LeaderboardError(f"{path}: JSON nested too deeply; expected a vprsearch leaderboard.json") from None
    if check:
        check_leaderboard(lb, path)
    return lb
