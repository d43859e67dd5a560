"""What a run's page shows, gathered from its folder: the leaderboard, the space, the
command that reproduces the run, the baselines and the warnings that come first.

Nothing here draws or writes HTML (:mod:`.figures`, :mod:`.run_page`). The space is
read from the run's own ``space.yaml`` (the resolved space the run used); a file that
no longer loads as a space (edited by hand, from another version) still gives its text
and, where it can, its ``params`` block, and the page says so.
"""

from __future__ import annotations

import json
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..leaderboard.file import read_leaderboard
from .figures import axis_position

__all__ = ["RunPage", "collect_run", "reproduce_command", "baselines", "bound_warnings"]

_EDGE = 0.01  # a best value within 1 % of a range's end (in the axis' own scale) is "on the bound"


@dataclass
class RunPage:
    """Everything the run page shows (the figures apart)."""

    dir: Path
    lb: dict
    space_text: str | None
    specs: dict[str, dict]  # parameter -> {type, low, high, log} or {type, choices}
    command: str
    description: str | None = None
    warnings: list[str] = field(default_factory=list)


def _space(run_dir: Path) -> tuple[str | None, dict[str, dict], str | None, list[str]]:
    """(text of space.yaml, parameter specs, description, problems) of the run folder."""
    f = run_dir / "space.yaml"
    if not f.is_file():
        return None, {}, None, [f"{f} is missing: the parameters are shown between the values the trials took"]
    text = f.read_text(encoding="utf-8", errors="replace")
    try:
        from ..space.core import Space

        space = Space.from_yaml(f)
        return text, {p.name: p.to_dict() for p in space.params}, getattr(space, "description", None), []
    except Exception as e:  # noqa: BLE001 - a foreign or edited file: show what can be shown
        problem = f"{f} does not load as a space ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError:
        raw = None
    params = raw.get("params") if isinstance(raw, dict) else None
    specs = {str(k): v for k, v in params.items() if isinstance(v, dict)} if isinstance(params, dict) else {}
    desc = raw.get("description") if isinstance(raw, dict) and isinstance(raw.get("description"), str) else None
    return text, specs, desc, [problem]


def reproduce_command(lb: dict, run_dir: Path) -> str:
    """The ``vprsearch run`` command line that runs this search again (a new folder, the
    same resolved space, optimizer, options, budget, seed, workers and device settings)."""
    run = lb["run"]
    space = run_dir / "space.yaml"
    argv = ["vprsearch", "run", "--space", str(space if space.is_file() else run["space"].get("file") or "SPACE.yaml")]
    argv += ["--optimizer", str(run["optimizer"]["name"])]
    for k, v in sorted((run["optimizer"].get("options") or {}).items()):
        argv += ["--opt", f"{k}={v if isinstance(v, str) else json.dumps(v)}"]
    argv += ["--budget", str(run["budget"]), "--seed", str(run["seed"])]
    argv += ["--workers", str(run["workers"]), "--executor", str(run["executor"])]
    rt = run.get("runtime")
    if isinstance(rt, dict):
        argv += ["--device", str(rt.get("device")), "--precision", str(rt.get("precision"))]
        if rt.get("deterministic"):
            argv.append("--deterministic")
        if (rt.get("trials_per_gpu") or 1) != 1:
            argv += ["--trials-per-gpu", str(rt["trials_per_gpu"])]
    return shlex.join(argv)


def baselines(lb: dict) -> list[dict[str, Any]]:
    """The baselines the leaderboard records, beside the best trial: the raw-pixel
    Recall@1 on the same validation split (with the median trial and how many beat it)
    and each full-precision reference twin's Recall@1 with its interval."""
    out: list[dict[str, Any]] = []
    ok = [t for t in lb["trials"] if t.get("status") == "ok" and isinstance(t.get("metrics"), dict)]
    pairs = [
        (t["metrics"]["recall@1"], t["metrics"]["raw_pixels_recall_at_1"])
        for t in ok
        if _num(t["metrics"].get("recall@1")) and _num(t["metrics"].get("raw_pixels_recall_at_1"))
    ]
    if pairs:
        recalls = sorted(r for r, _ in pairs)
        mid = len(recalls) // 2
        median = recalls[mid] if len(recalls) % 2 else 0.5 * (recalls[mid - 1] + recalls[mid])
        out.append(
            {
                "name": "raw pixels (z-normalised, cosine)",
                "recall@1": pairs[0][1],
                "ci": None,
                "note": f"median trial {median:.3f}; {sum(r > b for r, b in pairs)} of {len(pairs)} trials above it",
            }
        )
    for ref in lb.get("references") or []:
        m = ref.get("metrics") if isinstance(ref, dict) else None
        if not isinstance(m, dict) or not _num(m.get("recall@1")):
            continue
        keys = ", ".join(f"{k}={v}" for k, v in (ref.get("keys") or {}).items())
        out.append(
            {
                "name": f"full-precision twin ({keys})" if keys else "full-precision twin",
                "recall@1": m["recall@1"],
                "ci": m.get("recall@1_ci"),
                "note": f"{_twin_lr(ref)}, model {ref.get('model', '?')}",
            }
        )
    return out


def _twin_lr(ref: dict) -> str:
    """The twin's learning rate: its config's, else the best of its lr sweep (``mode: sweep``)."""
    lr = (ref.get("config") or {}).get("lr")
    if _num(lr):
        return f"lr {lr:g}"
    sweep = [p for p in ref.get("sweep") or [] if isinstance(p, dict) and _num(p.get("lr")) and _num(p.get("recall@1"))]
    if not sweep:
        return "lr ?"
    best = max(sweep, key=lambda p: p["recall@1"])
    tried = ", ".join(f"{p['lr']:g}" for p in sweep)
    return f"lr {best['lr']:g} (best of the sweep {tried})"


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == v


def bound_warnings(best: dict | None, specs: dict[str, dict]) -> list[str]:
    """One line per numeric parameter whose best value sits on an end of its range: the
    optimum may lie outside the searched range (DESIGN, "A fair comparison")."""
    if not best:
        return []
    out = []
    for name, spec in specs.items():
        v = (best.get("params") or {}).get(name)
        if spec.get("type") not in ("float", "int") or not _num(v):
            continue
        try:
            pos = axis_position(spec, v, [v])
        except (KeyError, TypeError, ValueError):
            continue
        if pos is not None and (pos <= _EDGE or pos >= 1 - _EDGE):
            end = "lower" if pos <= _EDGE else "upper"
            out.append(
                f"the best trial's {name} = {v} is at the {end} end of its range "
                f"[{spec.get('low')}, {spec.get('high')}]: the optimum may lie outside the searched range"
            )
    return out


def _run_warnings(lb: dict) -> list[str]:
    """What a reader must know before the answer: an unfinished run, failures, no score."""
    run, counts = lb["run"], lb["counts"]
    out = []
    if not run.get("finished"):
        out.append(f"the run is not finished: {counts['trials']} of its budget of {run['budget']} trials so far")
    bad = counts.get("failed", 0) + counts.get("timeout", 0)
    if bad:
        out.append(f"{bad} of {counts['trials']} trials failed or timed out (their reasons are in the table)")
    if lb.get("best") is None:
        out.append("no trial has a score yet")
    return out


def collect_run(run_dir: str | Path, board: dict | None = None) -> RunPage:
    """The page's data for ``run_dir`` (``board``: its leaderboard, when already read)."""
    run_dir = Path(run_dir)
    lb = board if board is not None else read_leaderboard(run_dir / "leaderboard.json")
    text, specs, desc, problems = _space(run_dir)
    warnings = _run_warnings(lb) + bound_warnings(lb.get("best"), specs) + problems
    return RunPage(run_dir, lb, text, specs, reproduce_command(lb, run_dir), desc, warnings)
