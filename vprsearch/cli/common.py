"""What every sub-command shares: :class:`UsageError`, ``KEY=VALUE`` flags, one-line
messages, and the read-only readers of a run folder's journal meta and leaderboard."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from ..errors import VprsearchError


class UsageError(VprsearchError):
    """Bad input: printed as one line, exit code 2, nothing written."""


def parse_assignments(items: Sequence[str], flag: str) -> dict[str, Any]:
    """``key=value`` pairs; values parsed as YAML scalars (``3``, ``1e-3``, ``true``, ``[1,2]``)."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UsageError(f"{flag} {item!r}: expected key=value")
        try:
            out[key] = yaml.safe_load(raw) if raw else ""
        except yaml.YAMLError:
            out[key] = raw
    return out


def _one_line(e: BaseException) -> str:
    """An error's message on one line (a multi-line one has its lines joined with "; ")."""
    text = str(e)
    if "\n" not in text:
        return text
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def _os_message(e: BaseException) -> str:
    """``OSError``/``sqlite3.Error`` as one short line."""
    if isinstance(e, OSError) and e.strerror:
        where = f" ({e.filename})" if e.filename else ""
        return f"{e.strerror}{where}"
    return " ".join(str(e).split()) or type(e).__name__


def _remove_if_empty(run_dir: Path) -> None:
    """Undo a run folder this command made, when nothing (but its lock) went into it."""
    from ..study.resume import LOCK_FILE

    try:
        left = [p for p in run_dir.iterdir() if p.name != LOCK_FILE]
        if not left:
            (run_dir / LOCK_FILE).unlink(missing_ok=True)
            run_dir.rmdir()
    except OSError:
        pass


def _read_meta(run_dir: Path) -> dict:
    """The journal's meta, read-only and validated (nothing is written to a foreign file)."""
    from ..journal.files import JournalError, read_meta

    try:
        return read_meta(run_dir / "journal.sqlite")
    except JournalError as e:
        raise UsageError(str(e)) from None


def _load_leaderboard(run_dir: str) -> dict:
    """A run's leaderboard, its shape checked by the leaderboard's own reader (one-line errors)."""
    from ..leaderboard.file import read_leaderboard

    path = Path(run_dir) / "leaderboard.json"
    if not path.is_file():
        raise UsageError(f"{path}: no leaderboard (is {run_dir} a vprsearch run folder?)")
    try:
        return read_leaderboard(path)
    except (ValueError, OSError) as e:  # LeaderboardError is a ValueError
        raise UsageError(str(e)) from None


def _value_errors(fn: Any, *a: Any) -> int:
    try:
        return int(fn(*a) or 0)
    except ValueError as e:
        raise UsageError(str(e)) from None
