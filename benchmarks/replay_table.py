"""The full replay report on one lookup table: every installed optimizer, many seeds.

Usage (from the repository root)::

    python benchmarks/replay_table.py search_spaces/tables/forestsnet_grid.json
    python benchmarks/replay_table.py TABLE --seeds 30 --budget 20 --optimizers all \\
        --out runs/replay-report

``TABLE``: a table file (version 1 or 2), a name under ``search_spaces/tables/`` or a
finished full-grid run folder. Every optimizer spec (default ``all``: ROA in both
frames, grid in both orders, random, sobol, the nlopt set, mcmc, optuna:tpe and
optuna:cmaes when optuna is installed) is replayed for seeds ``0..S-1`` with
``--budget`` evaluations (default a third of the table), each trial drawing one of
its config's stored seeds (:mod:`vprsearch.replay.runner`). Printed: the markdown of
:func:`vprsearch.replay.report.replay_markdown` (trials to reach within noise of the
table's best, final regret on config means, P(best) and pairwise probabilities);
``--out`` also gets ``replay.json`` and ``replay.md``. Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from vprsearch.compare.bayes import SamplerSettings
from vprsearch.replay.build import load_table
from vprsearch.replay.report import replay_markdown, replay_report
from vprsearch.replay.runner import _specs, parse_pair


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("table", help="table file, table name or full-grid run folder")
    p.add_argument("--seeds", type=int, default=30, help="replay seeds per optimizer (30)")
    p.add_argument("--budget", type=int, help="evaluations per replay (default: table size / 3)")
    p.add_argument("--optimizers", default="all", help="comma-separated specs NAME[@key=value...], or all (default)")
    p.add_argument("--pairs", help="comma-separated A/B pairs for BEST (default: the headline optimizers' pairs)")
    p.add_argument("--rope", type=float, help="ROPE on regret (default: the noise tolerance)")
    p.add_argument("--steps", type=int, default=6000, help="emcee steps (default 6000: 21 optimizers need long chains)")
    p.add_argument("--out", help="folder for replay.json and replay.md")
    a = p.parse_args(argv)
    try:
        tab = load_table(a.table)
        specs = _specs([s for s in a.optimizers.split(",") if s.strip()])
        budget = a.budget if a.budget is not None else max(1, len(tab.configs) // 3)
        pairs = None if a.pairs is None else [parse_pair(x) for x in a.pairs.split(",") if x.strip()]
        t0 = time.perf_counter()
        rep = replay_report(
            tab,
            specs,
            seeds=a.seeds,
            budget=budget,
            rope=a.rope,
            pairs=pairs,
            sampler=SamplerSettings(steps=a.steps, burn=a.steps // 3),
            progress=True,
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rep["wall_seconds"] = time.perf_counter() - t0
    md = replay_markdown(rep)
    print(md)
    print(f"{len(specs)} optimizers x {a.seeds} seeds, budget {budget}: {rep['wall_seconds']:.0f} s")
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "replay.json").write_text(json.dumps(rep, indent=1, allow_nan=False) + "\n")
        (out / "replay.md").write_text(md)
        print(f"written to {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
