"""Self-contained HTML reports: one file that opens from disk, with no server and no network.

- :func:`write_report` writes a run's ``report.html`` (``vprsearch report RUN``, and the
  end of every run through the ``"report"`` finish hook): the answer first (best
  trial with its intervals, how many trials are indistinguishable from it, the
  baselines), then a sortable trial table, the plots, the space and the command that
  reproduces the run;
- :func:`render_run` is the same page as a string, from :func:`collect_run`'s data;
- :func:`render_comparison` renders the JSON that ``vprsearch compare`` or
  ``vprsearch replay`` writes (warnings first, then a table of the optimizers).

Modules: ``html.py`` (escaping, the embedded JSON, the shell with its CSS and sort
script), ``collect.py`` (what the page shows, from the run folder), ``figures.py``
(the plots as inline PNG), ``run_page.py`` and ``comparison.py`` (the two pages).
"""

from __future__ import annotations

from pathlib import Path

from ..fileio import atomic_write_text
from .collect import RunPage, collect_run
from .comparison import render_comparison
from .run_page import render_run_page

__all__ = [
    "REPORT_FILE",
    "RunPage",
    "collect_run",
    "render_comparison",
    "render_run",
    "write_comparison_page",
    "write_report",
]

REPORT_FILE = "report.html"


def render_run(run_dir: str | Path, board: dict | None = None) -> str:
    """The page of the run folder ``run_dir`` as HTML text (``board``: its leaderboard, if read)."""
    from .figures import run_figures

    page = collect_run(run_dir, board)
    return render_run_page(page, run_figures(page.lb, page.dir, page.specs))


def write_report(run_dir: str | Path, board: dict | None = None, out: str | Path | None = None) -> Path:
    """Write the run's page to ``out`` (default ``<run_dir>/report.html``), atomically; return its path."""
    target = Path(out) if out is not None else Path(run_dir) / REPORT_FILE
    return atomic_write_text(target, render_run(run_dir, board))


def write_comparison_page(report: dict, out: str | Path) -> Path:
    """Write a comparison's or replay's report dict (the JSON its command writes) as one page, atomically."""
    return atomic_write_text(Path(out), render_comparison(report))
