"""The replay side's two CLI entries: ``vprsearch replay`` and ``vprsearch table``.

Apart from :mod:`vprsearch.replay.runner` (the simulation) and :mod:`vprsearch.replay.report`
(the report built on it), so that the report imports the simulation and nothing
imports back.
"""

from __future__ import annotations

import datetime as _dt
import json
import sys
from collections.abc import Callable
from pathlib import Path

from ..compare.bayes import SamplerSettings
from ..fileio import atomic_write_text
from ..replay.build import export_table, load_table
from ..replay.report import replay_markdown, replay_report
from ..replay.runner import _specs, check_specs, parse_pair, run_replay
from ..report import write_comparison_page

__all__ = ["fidelity_replay_main", "load_curve_table", "replay_main", "table_main"]


def replay_main(
    table: str,
    optimizers: list[str],
    seeds: int,
    budget: int,
    out: str | None,
    *,
    rope: float | None = None,
    pairs: list[str] | None = None,
    runs: bool = False,
    as_json: bool = False,
    steps: int | None = None,
) -> int:
    """CLI entry: the replay report (``<out>/replay.json``, ``replay.md``), printed.

    ``optimizers``: specs or ``all``; ``pairs``: ``A/B`` label pairs for BEST (default
    :data:`vprsearch.replay.report.HEADLINE`); ``runs``: also write run folders under
    ``<out>/runs`` for ``vprsearch compare``; ``steps``: emcee steps per chain (default
    3000; burn-in a third), what the "use more steps" warning asks for.
    """
    tab = load_table(table)
    specs = _specs(optimizers or ["all"])
    check_specs(tab, specs, budget)
    if out is None:
        out = f"runs/replay-{tab.space.name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    pair_list = None if pairs is None else [parse_pair(p) for p in pairs]
    rep = replay_report(
        tab, specs, seeds=seeds, budget=budget, rope=rope, pairs=pair_list, sampler=sampler_settings(steps)
    )
    outp = Path(out)
    text, md = _write_report(outp, "replay", rep, replay_markdown)
    if runs:
        run_replay(tab, specs, seeds, budget, outp / "runs")
    _print_report(text if as_json else md, rep["warnings"], outp)
    return 0


def sampler_settings(steps: int | None) -> SamplerSettings:
    """The Bayesian figures' emcee settings: ``steps`` per chain (default 3000), burn-in a third."""
    if steps is None:
        return SamplerSettings()
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 30:
        raise ValueError(f"--steps {steps!r}: must be an integer >= 30 (emcee steps per chain)")
    return SamplerSettings(steps=steps, burn=steps // 3)


def _print_report(text: str, warnings: list[str], outp: Path) -> None:
    """The report on stdout, each warning a line on stderr, then where it was written."""
    print(text)
    for w in warnings:
        print(f"WARNING: {w}", file=sys.stderr)
    print(f"written to {outp}/")


def load_curve_table(table: str):
    """A table of per-epoch curves: any table source (:func:`load_table`) whose seeds
    carry ``curve``, or a JSON list of ``{"config", "curve" | "curves"}`` entries."""
    from ..replay.fidelity import curve_table
    from ..replay.table import _resolve

    path = _resolve(table)
    source = None
    if path.is_file():
        try:
            raw = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not a readable JSON table ({type(e).__name__}: {e})") from None
        if isinstance(raw, list):
            source = raw
    if source is None:
        source = load_table(path)
    try:
        return curve_table(source, name=Path(str(table)).stem or "curves")
    except ValueError as e:
        raise ValueError(
            f"{table}: {e}; replay --fidelity needs a table of per-epoch validation curves (each seed's 'curve')"
        ) from None


def fidelity_replay_main(
    table: str,
    fidelity: str,
    optimizers: list[str] | None,
    seeds: int,
    budget: int | None,
    out: str | None,
    *,
    min_epochs: int | None = None,
    max_epochs: int | None = None,
    eta: int | None = None,
    rope: float | None = None,
    workers: int = 1,
    as_json: bool = False,
    steps: int | None = None,
) -> int:
    """CLI entry of ``vprsearch replay --fidelity``: the scheduler against full fidelity
    (``<out>/fidelity_replay.json``, ``fidelity_replay.md``), printed.

    ``min_epochs`` default 1, ``max_epochs`` the table's curve length, ``eta`` 3;
    ``budget``: epochs per replay run (default: configurations x max_epochs).
    """
    from ..fidelity.spec import FidelitySpec
    from ..replay.fidelity_report import fidelity_markdown, fidelity_report

    _check_rung_flags(eta, min_epochs, max_epochs)
    names = _plain_optimizer_names(optimizers)
    tab = load_curve_table(table)
    lo, hi = _epoch_bounds(tab.epochs, min_epochs, max_epochs)
    spec = FidelitySpec.from_dict(
        {"scheduler": fidelity, "min_epochs": lo, "max_epochs": hi, "eta": 3 if eta is None else eta},
        source="--fidelity",
    )
    epoch_budget = len(tab.configs) * hi if budget is None else budget
    rep = fidelity_report(
        tab,
        spec,
        optimizers=names,
        seeds=seeds,
        epoch_budget=epoch_budget,
        workers=workers,
        rope=rope,
        source=str(table),
        sampler=sampler_settings(steps),
    )
    if out is None:
        out = f"runs/replay-fidelity-{tab.space.name}-{fidelity}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    outp = Path(out)
    text, md = _write_report(outp, "fidelity_replay", rep, fidelity_markdown)
    _print_report(text if as_json else md, rep["warnings"], outp)
    return 0


def _check_rung_flags(eta: int | None, min_epochs: int | None, max_epochs: int | None) -> None:
    """ValueError (one line, naming the flag) for --eta < 2, --min-epochs < 1 or above --max-epochs."""
    if eta is not None and eta < 2:
        raise ValueError(f"--eta {eta}: must be an integer >= 2")
    if min_epochs is not None and min_epochs < 1:
        raise ValueError(f"--min-epochs {min_epochs}: must be an integer >= 1")
    if min_epochs is not None and max_epochs is not None and min_epochs > max_epochs:
        raise ValueError(f"--min-epochs {min_epochs} must be <= --max-epochs {max_epochs}")


def _plain_optimizer_names(optimizers: list[str] | None) -> list[str]:
    """The --optimizers of replay --fidelity (default: the report's), each a known plain name, none twice."""
    from ..optimizers.base import get_optimizer
    from ..replay.fidelity_report import DEFAULT_OPTIMIZERS

    names = list(optimizers or DEFAULT_OPTIMIZERS)
    for n in names:
        if "@" in n:
            raise ValueError(f"--optimizers {n!r}: replay --fidelity takes plain optimizer names (no @options)")
        get_optimizer(n)  # an unknown name: OptimizerError, one line
    if len(set(names)) != len(names):
        raise ValueError(f"--optimizers: a name is given twice in {names}")
    return names


def _epoch_bounds(epochs: int, min_epochs: int | None, max_epochs: int | None) -> tuple[int, int]:
    """(min_epochs, max_epochs) of the replayed scheduler: default 1 and the table's curve length."""
    hi = epochs if max_epochs is None else max_epochs
    lo = 1 if min_epochs is None else min_epochs
    if hi > epochs:
        raise ValueError(f"--max-epochs {hi} exceeds the table's curves ({epochs} epochs)")
    if lo > hi:
        raise ValueError(
            f"--min-epochs {lo} must be <= max_epochs {hi} (the table's curve length; or give --max-epochs)"
        )
    return lo, hi


def _write_report(outp: Path, stem: str, rep: dict, markdown: Callable[[dict], str]) -> tuple[str, str]:
    """Write ``<outp>/<stem>.json`` (strict JSON), then ``<stem>.md`` (``markdown(rep)``) and
    ``<stem>.html`` (the self-contained page of :func:`vprsearch.report.render_comparison`);
    return the JSON and Markdown texts."""
    outp.mkdir(parents=True, exist_ok=True)
    text = json.dumps(rep, indent=1, allow_nan=False)
    atomic_write_text(outp / f"{stem}.json", text + "\n", fsync=False)
    md = markdown(rep)
    atomic_write_text(outp / f"{stem}.md", md, fsync=False)
    write_comparison_page(rep, outp / f"{stem}.html")
    return text, md


def _git_commit() -> str | None:
    """HEAD of the git checkout this package runs from, or None (not a checkout, no git)."""
    import subprocess

    try:
        r = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            cwd=Path(__file__).resolve().parent,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return (r.stdout.strip() or None) if r.returncode == 0 else None


def table_main(run_dirs: list[str], out: str, command: str | None = None) -> int:
    """CLI entry of ``vprsearch table RUN_DIR... --out FILE``: write a version-2 table."""
    prov = {"command": command} if command else {}
    commit = _git_commit()
    if commit:
        prov["commit"] = commit  # the code that built the table (the runs' own is in their journals)
    path = export_table(run_dirs, out, prov or None)
    tab = load_table(path)
    nz = tab.noise()
    print(
        f"table {path}: {nz['configs']} configs, {nz['results']} results "
        f"({nz['repeated_configs']} configs with 2+ seeds, pooled seed SD "
        f"{nz['pooled_sd'] if nz['pooled_sd'] is not None else 'n/a'}); "
        f"{tab.off_grid} off-grid and {tab.duplicates} duplicate results ignored"
    )
    return 0
