"""The replay side's two CLI entries: ``vprsearch replay`` and ``vprsearch table``.

Apart from :mod:`vprsearch.replay` (the simulation) and :mod:`vprsearch.replay_report`
(the report built on it), so that the report imports the simulation and nothing
imports back.
"""
from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

from .replay import _specs, check_specs, parse_pair, run_replay
from .replay_build import export_table, load_table
from .replay_report import replay_report, to_markdown

__all__ = ["replay_main", "table_main"]


def replay_main(table: str, optimizers: list[str], seeds: int, budget: int,
                out: str | None, *, rope: float | None = None, pairs: list[str] | None = None,
                runs: bool = False, as_json: bool = False) -> int:
    """CLI entry: the replay report (``<out>/replay.json``, ``replay.md``), printed.

    ``optimizers``: specs or ``all``; ``pairs``: ``A/B`` label pairs for BEST (default
    :data:`vprsearch.replay_report.HEADLINE`); ``runs``: also write run folders under
    ``<out>/runs`` for ``vprsearch compare``.
    """
    tab = load_table(table)
    specs = _specs(optimizers or ["all"])
    check_specs(tab, specs, budget)
    if out is None:
        out = f"runs/replay-{tab.space.name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    pair_list = None if pairs is None else [parse_pair(p) for p in pairs]
    rep = replay_report(tab, specs, seeds=seeds, budget=budget, rope=rope, pairs=pair_list)
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    (outp / "replay.json").write_text(json.dumps(rep, indent=1, allow_nan=False) + "\n")
    md = to_markdown(rep)
    (outp / "replay.md").write_text(md)
    if runs:
        run_replay(tab, specs, seeds, budget, outp / "runs")
    print(json.dumps(rep, indent=1, allow_nan=False) if as_json else md)
    print(f"written to {outp}/")
    return 0


def table_main(run_dirs: list[str], out: str, command: str | None = None) -> int:
    """CLI entry of ``vprsearch table RUN_DIR... --out FILE``: write a version-2 table."""
    prov = {"command": command} if command else None
    path = export_table(run_dirs, out, prov)
    tab = load_table(path)
    nz = tab.noise()
    print(f"table {path}: {nz['configs']} configs, {nz['results']} results "
          f"({nz['repeated_configs']} configs with 2+ seeds, pooled seed SD "
          f"{nz['pooled_sd'] if nz['pooled_sd'] is not None else 'n/a'}); "
          f"{tab.off_grid} off-grid and {tab.duplicates} duplicate results ignored")
    return 0
