"""Replay tables from finished full-grid run folders (``vprsearch table``).

:func:`build_table` reads run folders (``space.yaml`` + ``leaderboard.json``) on one
space and groups every ok trial of the same configuration into seeds: trials of
several runs with other seeds, or re-evaluations in one run (a trial with
``repeat_of`` set counts only when it carries metrics of its own, so the study's free
repeats do not); a (config, seed) seen twice is kept once. From a trial's metrics:
``test`` goes to the entry's ``test``, the first of :data:`CURVE_KEYS` that holds a
list to ``curve``, ``<score>_ci`` / ``<score>_interval`` / ``intervals[<score>]`` to
``interval``, ``size_mib`` to ``size_mib``; the rest stays in ``metrics``.
:func:`export_table` writes the version-2 file (:mod:`vprsearch.replay.table`);
:func:`load_table` reads any table source: a file, a shipped table's name or a run folder.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..fileio import atomic_write_text
from ..space.core import Space
from ..space.file import SpaceError
from .table import _assemble, _parse_file, _resolve
from .table_model import SeedEntry, Table

__all__ = ["CURVE_KEYS", "build_table", "export_table", "load_table", "score_curve"]

CURVE_KEYS = ("val_curve", "epoch_scores")  # where a trial's per-epoch curve may be


def score_curve(recall_curve: list[float], metrics: dict, score: str) -> list[float] | None:
    """A per-epoch Recall@1 curve in the units of the run's ``score``, or None.

    ``recall@1`` as it is; ``mae``: Eq. 12 at the trial's size; ``bcr``: Eq. 13 with the
    trial's own twin, size reduction and floor, ``max(reduction, 0) / max(R_F - r, floor)``,
    so the last point is the trial's BCR when it was scored on float descriptors.
    """
    if score == "recall@1":
        return [float(v) for v in recall_curve]
    if score == "mae" and isinstance(metrics.get("size_mib"), (int, float)) and metrics["size_mib"] > 0:
        return [float(v) / float(metrics["size_mib"]) * 100.0 for v in recall_curve]
    if score == "bcr" and all(isinstance(metrics.get(k), (int, float)) for k in ("bcr_reduction", "R_F", "bcr_floor")):
        red, r_f, floor = max(float(metrics["bcr_reduction"]), 0.0), float(metrics["R_F"]), float(metrics["bcr_floor"])
        return [red / max(r_f - float(v), floor) for v in recall_curve]
    return None


def _from_trial(t: dict, score: str) -> SeedEntry:
    """A seed entry from a leaderboard trial (metrics' test, curve and interval moved out).

    A VPR trial's ``val_curve`` (per-epoch validation Recall@1) becomes the entry's curve
    in the score's units (:func:`score_curve`); other objectives' ``val_curve`` or
    ``epoch_scores`` are taken as they are (already in the score's units).
    """
    m = dict(t.get("metrics") or {})
    test = m.pop("test", None)
    curve = None
    if isinstance(m.get("val_curve"), list) and m["val_curve"] and "recall@1" in m:  # a VPR trial
        curve = score_curve(m["val_curve"], m, score)
        if curve is not None:
            m["val_recall_curve"] = m.pop("val_curve")
    if curve is None:  # a curve already in the score's units (any objective)
        curve = next((m.pop(k) for k in CURVE_KEYS if isinstance(m.get(k), list) and m[k]), None)
    iv = None
    for cand in (
        m.get(f"{score}_ci"),
        m.get(f"{score}_interval"),
        (m.get("intervals") or {}).get(score) if isinstance(m.get("intervals"), dict) else None,
    ):
        if isinstance(cand, (list, tuple)) and len(cand) == 2 and None not in cand:
            iv = (float(cand[0]), float(cand[1]))
            break
    size = m.get("size_mib")
    return SeedEntry(
        seed=t.get("seed"),
        value=float(t["value"]),
        seconds=float(t.get("seconds") or m.get("seconds") or 0.0),
        interval=iv,
        size_mib=float(size) if isinstance(size, (int, float)) else None,
        metrics=m,
        test=dict(test) if isinstance(test, dict) else {},
        curve=None if curve is None else [float(v) for v in curve],
    )


def _read_run(path: Path) -> tuple[Space, list[dict], str, str]:
    """A run folder's space, ok trials that are results of their own, score, direction."""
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
        trials = [
            t for t in lb["trials"] if t.get("status") == "ok" and (t.get("repeat_of") is None or t.get("metrics"))
        ]
        trials.sort(key=lambda t: int(t["number"]))
        for t in trials:
            float(t["value"]), t["params"]
        score, direction = run["score"], run["direction"]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{lb_path}: not a valid leaderboard ({type(e).__name__}: {e})") from None
    fp = (run.get("space") or {}).get("fingerprint")
    if fp is not None and fp != space.fingerprint():
        raise ValueError(f"{path}: leaderboard fingerprint {fp} differs from space.yaml's {space.fingerprint()}")
    return space, trials, score, direction


def build_table(run_dirs: list[str | Path], provenance: dict | None = None) -> Table:
    """The table of finished full-grid run folder(s) on one space (see the module doc)."""
    if not run_dirs:
        raise ValueError("a table needs at least one run folder")
    results: list[tuple[dict, SeedEntry]] = []
    first = None
    for d in map(Path, run_dirs):
        space, trials, score, direction = _read_run(d)
        if first is None:
            first = (space, score, direction, d)
        elif space.fingerprint() != first[0].fingerprint():
            raise ValueError(
                f"{d}: space fingerprint {space.fingerprint()} differs from "
                f"{first[3]}'s {first[0].fingerprint()}: one table, one space"
            )
        results += [(t["params"], _from_trial(t, score)) for t in trials]
    space, score, direction, _ = first
    prov = {"runs": [str(d) for d in run_dirs], **(provenance or {})}
    return _assemble(space, results, score, direction, ", ".join(map(str, run_dirs)), provenance=prov)


def export_table(run_dirs: str | Path | list[str | Path], out_file: str | Path, provenance: dict | None = None) -> Path:
    """Write the version-2 table file of full-grid run folder(s) (coverage checked)."""
    dirs = [run_dirs] if isinstance(run_dirs, (str, Path)) else list(run_dirs)
    table = build_table(dirs, provenance)
    out = Path(out_file)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(table.to_dict(), indent=1, allow_nan=False) + "\n")
    return out


def load_table(table: str | Path) -> Table:
    """A table file (version 1 or 2), a ``search_spaces/tables`` name, or a run folder."""
    path = _resolve(table)
    if path.is_dir():
        return build_table([path])
    return _parse_file(path)
