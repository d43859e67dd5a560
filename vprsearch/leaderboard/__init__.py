"""The leaderboard of a run: its values and error (``values``), the order with intervals
(``rank``), the shape and schema checks (``checks``), the file (``file``), the build from trials
(``build``), the terminal table (``table``) and one row per trial (``trials``)."""

from __future__ import annotations

from .build import build_leaderboard
from .checks import check_leaderboard, validate_leaderboard
from .file import read_leaderboard, write_leaderboard
from .rank import rank_key, sort_trials
from .table import format_table
from .values import LeaderboardError

__all__ = [
    "build_leaderboard",
    "write_leaderboard",
    "check_leaderboard",
    "validate_leaderboard",
    "read_leaderboard",
    "rank_key",
    "sort_trials",
    "format_table",
    "LeaderboardError",
]
