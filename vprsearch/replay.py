"""``vprsearch replay``: a finished full-grid run as a lookup table (as NAS-Bench and
HPOBench do), so optimizers can be compared over many seeds in seconds.

A table maps every grid point of a space (``Space.grid_levels()``, full factorial) to
the recorded ``value``, ``metrics`` and compute ``seconds`` of its trial. Sources:

* a run folder: ``space.yaml`` + ``leaderboard.json`` (every ok, non-repeat trial);
* a table file (JSON, written by :func:`export_table`)::

    {"format": "vprsearch-table", "version": 1, "space": <resolved space dict>,
     "fingerprint": <space fingerprint>, "score": str, "direction": str, "source": str,
     "entries": [{"params": {...}, "value": float, "metrics": {...}, "seconds": float}]}

  a bare name ``NAME`` is looked up as ``search_spaces/tables/NAME.json``.

Replaying: the *replay space* has the table's space with every parameter turned into a
categorical of its grid levels (``grid.points`` = the largest level count, so the
grid optimizer enumerates every level), so ``space.decode`` always lands on a level.
Each (optimizer, seed) runs a normal :class:`vprsearch.study.Study` whose objective
answers from the table and reports the table's seconds as ``metrics["seconds"]`` (the
study's compute seconds). Run folders: ``<out>/<space>-<optimizer, ':' -> '_'>-s<seed>``.
"""
from __future__ import annotations

import datetime as _dt
import inspect
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .space import Space, SpaceError

__all__ = ["Table", "load_table", "export_table", "replay_space", "replay_objective",
           "replay_study", "run_replay", "replay_main", "TABLE_DIR"]

TABLE_FORMAT = "vprsearch-table"
TABLE_DIR = Path("search_spaces") / "tables"
_SHOW_MISSING = 5


def _level_index(levels: list, v: Any) -> int | None:
    """Index of ``v`` among ``levels``: same type first, then numbers (64 == 64.0, or
    floats equal to 1e-9 relative, for values that went through text)."""
    for i, c in enumerate(levels):
        if type(c) is type(v) and c == v:
            return i
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        for i, c in enumerate(levels):
            if (isinstance(c, (int, float)) and not isinstance(c, bool)
                    and math.isclose(c, v, rel_tol=1e-9, abs_tol=1e-300)):
                return i
    return None


@dataclass
class Table:
    """A full-grid lookup table: grid-level indices -> entry."""
    space: Space                     # the table's own (original) space
    levels: list[list]               # grid levels per parameter, in parameter order
    entries: dict[tuple, dict]       # level indices -> {"params","value","metrics","seconds"}
    score: str
    direction: str
    source: str
    off_grid: int = 0                # entries ignored: not on the grid
    duplicates: int = 0              # entries ignored: a grid point seen before

    @property
    def fingerprint(self) -> str:
        return self.space.fingerprint()

    def key(self, params: dict[str, Any]) -> tuple | None:
        """Level indices of a configuration, or None when it is not a grid point."""
        out = []
        for name, lv in zip(self.space.names, self.levels):
            if name not in params:
                return None
            i = _level_index(lv, params[name])
            if i is None:
                return None
            out.append(i)
        return tuple(out) if len(params) == len(self.levels) else None

    def lookup(self, params: dict[str, Any]) -> dict:
        """The entry of ``params``; a configuration outside the table is a ValueError."""
        k = self.key(params)
        if k is None or k not in self.entries:
            raise ValueError(f"configuration {params} is not in the table {self.source} "
                             f"(grid levels: {dict(zip(self.space.names, self.levels))})")
        return self.entries[k]

    def to_dict(self) -> dict:
        return {"format": TABLE_FORMAT, "version": 1, "space": self.space.to_dict(),
                "fingerprint": self.fingerprint, "score": self.score,
                "direction": self.direction, "source": self.source,
                "entries": [self.entries[k] for k in sorted(self.entries)]}


def _build(space: Space, raw_entries: list[dict], score: str, direction: str,
           source: str) -> Table:
    if space.objective.get("score", "value") != score or space.direction != direction:
        raise ValueError(f"{source}: score/direction {score!r}/{direction!r} disagree with "
                         f"the space's objective {space.objective}")
    levels = space.grid_levels()
    table = Table(space, levels, {}, score, direction, source)
    for i, e in enumerate(raw_entries):
        try:
            params, value = e["params"], float(e["value"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{source}: entry {i} needs 'params' and a numeric 'value', "
                             f"got {e!r}"[:300]) from None
        k = table.key(params)
        if k is None:
            table.off_grid += 1
        elif k in table.entries:
            table.duplicates += 1
        else:
            table.entries[k] = {"params": params, "value": value,
                                "metrics": dict(e.get("metrics") or {}),
                                "seconds": float(e.get("seconds") or 0.0)}
    size = space.grid_size
    if len(table.entries) < size:
        missing = []
        for idx in itertools.product(*(range(len(lv)) for lv in levels)):
            if idx not in table.entries:
                missing.append({n: lv[j] for n, lv, j in zip(space.names, levels, idx)})
                if len(missing) == _SHOW_MISSING:
                    break
        raise ValueError(f"{source}: the table does not cover the grid of space "
                         f"{space.name!r}: {size - len(table.entries)} of {size} grid points "
                         f"missing, first: {missing}")
    return table


def _resolve(table: str | Path) -> Path:
    p = Path(table)
    if p.exists():
        return p
    for root in (Path.cwd(), Path(__file__).resolve().parents[1]):
        cand = root / TABLE_DIR / f"{table}.json"
        if cand.is_file():
            return cand
    raise ValueError(f"table {str(table)!r}: no such run folder or table file (nor "
                     f"{TABLE_DIR}/{table}.json)")


def load_table(table: str | Path) -> Table:
    """Load a run folder or a table file (see the module doc); check full grid coverage."""
    path = _resolve(table)
    if path.is_dir():
        lb_path, sp_path = path / "leaderboard.json", path / "space.yaml"
        for f in (lb_path, sp_path):
            if not f.is_file():
                raise ValueError(f"{path}: a run folder used as a table needs {f.name}")
        try:
            space = Space.from_yaml(sp_path)
        except SpaceError as e:
            raise ValueError(f"{path}: {e}") from None
        try:
            lb = json.loads(lb_path.read_text())
            run = lb["run"]
            trials = [t for t in lb["trials"]
                      if t.get("status") == "ok" and t.get("repeat_of") is None]
            trials.sort(key=lambda t: int(t["number"]))
            score, direction = run["score"], run["direction"]
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{lb_path}: not a valid leaderboard ({type(e).__name__}: {e})"
                             ) from None
        fp = run.get("space", {}).get("fingerprint")
        if fp is not None and fp != space.fingerprint():
            raise ValueError(f"{path}: leaderboard fingerprint {fp} differs from space.yaml's "
                             f"{space.fingerprint()}")
        return _build(space, trials, score, direction, str(path))
    try:
        raw = json.loads(path.read_text())
        if raw.get("format", TABLE_FORMAT) != TABLE_FORMAT:
            raise ValueError(f"format {raw.get('format')!r}, expected {TABLE_FORMAT!r}")
        space = Space.from_dict(raw["space"], source=str(path))
        score, direction, entries = raw["score"], raw["direction"], raw["entries"]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as e:
        raise ValueError(f"{path}: not a valid table file ({type(e).__name__}: {e}); expected "
                         f"keys space, fingerprint, score, direction, entries") from None
    if raw.get("fingerprint") != space.fingerprint():
        raise ValueError(f"{path}: fingerprint {raw.get('fingerprint')!r} does not match its "
                         f"space ({space.fingerprint()}): the table was edited or is corrupt")
    return _build(space, entries, score, direction, str(path))


def export_table(run_dir: str | Path, out_file: str | Path) -> Path:
    """Write the table file of a full-grid run folder (checked for coverage first)."""
    table = load_table(Path(run_dir))
    out = Path(out_file)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(table.to_dict(), indent=1, allow_nan=False) + "\n")
    return out


def replay_space(table: Table) -> Space:
    """The table's space with every parameter a categorical of its grid levels."""
    d = table.space.to_dict()
    d["params"] = {n: {"type": "categorical", "choices": list(lv)}
                   for n, lv in zip(table.space.names, table.levels)}
    d["grid"] = {"points": max(len(lv) for lv in table.levels)}
    d["description"] = f"replay of table {table.source} ({table.fingerprint})"
    return Space.from_dict(d, source=f"replay:{table.source}")


def replay_objective(table: Table):
    """Objective answering from the table: the score, the metrics and ``seconds``.

    Misses (impossible on the replay space, whose decode lands on levels) are collected
    in ``objective.misses`` and fail the trial; :func:`replay_study` turns them into an
    error after the run.
    """
    from .study import TrialFailed

    def objective(params: dict[str, Any]) -> dict:
        try:
            e = table.lookup(params)
        except ValueError as err:
            objective.misses.append(str(err))
            raise TrialFailed(str(err)) from None
        return {**e["metrics"], table.score: e["value"], "seconds": e["seconds"]}

    objective.misses = []
    return objective


def replay_study(table: Table, optimizer: str, *, seed: int, budget: int,
                 run_dir: str | Path | None = None,
                 optimizer_options: dict[str, Any] | None = None):
    """Run one replay study (``run_dir`` writes a run folder; needs Study's run_dir)."""
    from .study import Study

    space = replay_space(table)
    objective = replay_objective(table)
    kwargs: dict[str, Any] = {}
    accepted = inspect.signature(Study.__init__).parameters
    if run_dir is not None:
        if "plots" in accepted:
            kwargs["plots"] = False      # per-run figures cost ~1 s each; compare draws its own
        if "run_dir" not in accepted:
            raise RuntimeError("vprsearch.study.Study has no run_dir argument yet: replay "
                               "cannot write run folders")
        kwargs["run_dir"] = str(run_dir)
    study = Study(space, optimizer, budget=budget, seed=seed, objective=objective,
                  optimizer_options=optimizer_options, **kwargs)
    study.run()
    if objective.misses:
        raise ValueError(objective.misses[0])
    return study


def run_replay(table: str | Path | Table, optimizers: list[str], seeds: int, budget: int,
               out_dir: str | Path) -> list[str]:
    """Replay every optimizer for seeds ``0..seeds-1``; return the run folders written."""
    if not optimizers:
        raise ValueError("replay needs at least one optimizer")
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"--seeds must be an integer >= 1, got {seeds!r}")
    if not isinstance(budget, int) or budget < 1:
        raise ValueError(f"--budget must be an integer >= 1, got {budget!r}")
    from .optimizers.base import get_optimizer

    for opt in optimizers:              # fail before any replay runs, not half-way
        get_optimizer(opt)
    tab = table if isinstance(table, Table) else load_table(table)
    out = Path(out_dir)
    dirs = []
    for opt in optimizers:
        for s in range(seeds):
            d = out / f"{tab.space.name}-{opt.replace(':', '_')}-s{s}"
            if d.exists() and any(d.iterdir()):
                raise ValueError(f"replay folder {d} already exists and is not empty: "
                                 f"choose another --out or remove it")
            replay_study(tab, opt, seed=s, budget=budget, run_dir=d)
            dirs.append(str(d))
    return dirs


def replay_main(table: str, optimizers: list[str], seeds: int, budget: int,
                out: str | None) -> int:
    """CLI entry: replay, then compare the replays (report in ``<out>/comparison``)."""
    from .compare import compare_main

    tab = load_table(table)
    if out is None:
        out = f"replay-{tab.space.name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    print(f"table {tab.source}: {len(tab.entries)} grid points of space {tab.space.name!r} "
          f"({tab.off_grid} off-grid and {tab.duplicates} duplicate entries ignored)")
    dirs = run_replay(tab, optimizers, seeds, budget, out)
    print(f"{len(dirs)} replays written under {out}/")
    return compare_main(dirs, str(Path(out) / "comparison"), None, None, False)
