"""The sub-commands other than ``run``: leaderboard, plot, optimizers, compare, replay,
table, export and evaluate. Each turns its flags into one library call; a ValueError
from it is a one-line :class:`UsageError`."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from .common import UsageError, _load_leaderboard, _os_message, _value_errors


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    from ..leaderboard.table import format_table

    lb = _load_leaderboard(args.run_dir)
    print(json.dumps(lb, indent=1) if args.json else format_table(lb, top=args.top))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from ..report.plots import plot_run

    board = _load_leaderboard(args.run_dir)
    try:
        paths = list(plot_run(board, Path(args.run_dir)))
    except OSError as e:  # a read-only run folder (EROFS, EACCES), a full disk
        raise UsageError(
            f"cannot write the plots of {args.run_dir}: {_os_message(e)}; make {Path(args.run_dir) / 'plots'} "
            f"writable or copy the run folder elsewhere"
        ) from None
    for p in paths:
        print(p)
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    """``vprsearch report RUN_DIR [--out FILE]``: write the page, print its path."""
    from ..report import write_report

    print(write_report(args.run_dir, _load_leaderboard(args.run_dir), args.out))
    return 0


def _cmd_trials(args: argparse.Namespace) -> int:
    """``vprsearch trials RUN_DIR --format F [--out FILE]``: the table, printed or written."""
    from ..deploy.records import load_run

    def write() -> None:
        text = load_run(args.run_dir).write(args.format, args.out)
        print(args.out) if text is None else print(text, end="")

    return _value_errors(write)


def _cmd_optimizers(args: argparse.Namespace) -> int:
    from ..optimizers.listing import optimizer_lines

    print("\n".join(optimizer_lines(args.verbose)))
    return 0


def _cmd_spaces(args: argparse.Namespace) -> int:
    """The shipped spaces with their descriptions, then the tables (``vprsearch.space.shipped``)."""
    import yaml

    from ..space.file import read_space_file
    from ..space.shipped import SHIPPED_DIR, shipped_spaces, shipped_surrogates, shipped_tables

    spaces, tables, surrogates = shipped_spaces(), shipped_tables(), shipped_surrogates()
    width = max(map(len, [*spaces, *tables, *surrogates]), default=0)
    print(f"shipped search spaces (vprsearch run --space NAME), in {SHIPPED_DIR}:")
    for name, path in spaces.items():
        print(f"  {name:{width}s}  {read_space_file(path)[0].get('description', '')}")
    print("shipped replay tables (vprsearch replay --table NAME):")
    for name, path in tables.items():
        table = json.loads(path.read_text())
        n = len(table.get("configs", table.get("entries", [])))
        print(f"  {name:{width}s}  {n} configurations of the space {table['space'].get('name', '?')!r}")
    if surrogates:
        print("shipped surrogate benchmarks (vprsearch replay --surrogate NAME):")
    for name, path in surrogates.items():
        doc = json.loads(path.read_text())
        val, data = doc.get("validation") or {}, doc.get("data") or {}
        space = yaml.safe_load(doc.get("space") or "") or {}
        rho = val.get("spearman")
        print(
            f"  {name:{width}s}  {doc.get('model', {}).get('kind', '?')} surrogate of {doc.get('score')!r} on the "
            f"space {space.get('name', '?')!r}, {data.get('trials', '?')} real trials, held-out Spearman "
            + ("?" if rho is None else f"{rho:.2f}")
            + _repeated_text(val)
        )
    return 0


def _repeated_text(val: dict) -> str:
    """`` (median 0.75 over 20 hold-out splits)`` where the file has the repeated validation."""
    rep = val.get("repeated") if isinstance(val, dict) else None
    med = ((rep or {}).get("chosen") or {}).get("median")
    return f" (median {med:.2f} over {rep['splits']} hold-out splits)" if isinstance(med, (int, float)) else ""


def _cmd_compare(args: argparse.Namespace) -> int:
    from ..compare.runner import compare_main
    from ..report import write_comparison_page

    return _value_errors(
        lambda: compare_main(
            args.run_dirs,
            args.out,
            args.target,
            args.rope,
            args.json,
            seed=args.seed,
            steps=args.steps,
            page=write_comparison_page,
        )
    )


def _cmd_replay(args: argparse.Namespace) -> int:
    """``vprsearch replay``: optimizers against a table (``--fidelity``: a scheduler against full fidelity)."""
    from .replay import replay_main

    if args.fidelity is not None:
        if args.surrogate is not None:
            raise UsageError("--fidelity needs --table (a table of per-epoch curves), not --surrogate")
        return _replay_fidelity(args)
    for flag, v in (("--min-epochs", args.min_epochs), ("--max-epochs", args.max_epochs), ("--eta", args.eta)):
        if v is not None:
            raise UsageError(f"{flag} needs --fidelity sha|asha|hyperband")
    if args.budget is None:
        raise UsageError("replay needs --budget N (evaluations per replay)")
    if args.seeds < 1 or args.budget < 1:
        raise UsageError("--seeds and --budget must be >= 1")
    names = [n.strip() for n in (args.optimizers or "all").split(",") if n.strip()]
    pairs = None if args.pairs is None else [p for p in args.pairs.split(",") if p.strip()]
    if args.surrogate is not None:
        return _replay_surrogate(args, names, pairs)
    return _value_errors(
        lambda: replay_main(
            args.table,
            names,
            args.seeds,
            args.budget,
            args.out,
            rope=args.rope,
            pairs=pairs,
            runs=args.runs,
            as_json=args.json,
            steps=args.steps,
        )
    )


def _replay_surrogate(args: argparse.Namespace, names: list[str], pairs: list[str] | None) -> int:
    """``vprsearch replay --surrogate FILE``: optimizers on the surrogate's continuous space."""
    from .surrogate import surrogate_replay_main

    if args.runs:
        raise UsageError("--runs is for replay --table")
    return _value_errors(
        lambda: surrogate_replay_main(
            args.surrogate,
            names,
            args.seeds,
            args.budget,
            args.out,
            rope=args.rope,
            pairs=pairs,
            as_json=args.json,
            steps=args.steps,
        )
    )


def _replay_fidelity(args: argparse.Namespace) -> int:
    """``vprsearch replay --fidelity sha|asha|hyperband``: the scheduler's replay, in epoch units."""
    from .replay import fidelity_replay_main

    if args.seeds < 1 or args.workers < 1 or (args.budget is not None and args.budget < 1):
        raise UsageError("--seeds, --workers and --budget must be >= 1")
    if args.pairs is not None or args.runs:
        raise UsageError("--pairs and --runs are not for replay --fidelity")
    names = None if args.optimizers is None else [n.strip() for n in args.optimizers.split(",") if n.strip()]
    return _value_errors(
        lambda: fidelity_replay_main(
            args.table,
            args.fidelity,
            names,
            args.seeds,
            args.budget,
            args.out,
            min_epochs=args.min_epochs,
            max_epochs=args.max_epochs,
            eta=args.eta,
            rope=args.rope,
            workers=args.workers,
            as_json=args.json,
            steps=args.steps,
        )
    )


def _cmd_surrogate(args: argparse.Namespace) -> int:
    """``vprsearch surrogate RUN_DIR... --out FILE``: fit, validate and write a surrogate benchmark."""
    from .surrogate import surrogate_main

    command = "vprsearch " + shlex.join(sys.argv[1:])
    return _value_errors(
        lambda: surrogate_main(
            args.run_dirs,
            args.out,
            holdout=args.holdout,
            seed=args.seed,
            score=args.score,
            command=command,
            splits=args.splits,
            kinds=tuple(k.strip() for k in args.kinds.split(",") if k.strip()),
        )
    )


def _cmd_table(args: argparse.Namespace) -> int:
    from .replay import table_main

    return _value_errors(table_main, args.run_dirs, args.out, "vprsearch " + shlex.join(sys.argv[1:]))


def _cmd_export(args: argparse.Namespace) -> int:
    # the run folder is read here (run_records), the deploy code gets the trial record
    from ..deploy.records import export_main

    return _value_errors(export_main, args.run_dir, args.trial, args.out, args.device)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from ..deploy.records import evaluate_main

    json_out = args.json if isinstance(args.json, str) else None
    return _value_errors(
        evaluate_main,
        args.target,
        args.trial,
        args.data,
        args.data_format,
        args.queries,
        args.database,
        args.tolerance,
        args.json is not None,
        json_out,
        args.device,
    )
