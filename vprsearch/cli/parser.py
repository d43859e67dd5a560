"""The argument parsers of the sub-commands, one function each (``add_run`` in four
groups of flags); the package's ``build_parser`` joins them and binds the handlers."""

from __future__ import annotations

import argparse

from ..leaderboard.values import EXECUTORS


def add_run(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch run``: what to search, where trials run, the data and run folder, the fidelity."""
    r = sub.add_parser("run", help="run (or resume) a search over a space file")
    _run_search_flags(r)
    _run_execution_flags(r)
    _run_data_flags(r)
    _run_fidelity_flags(r)
    r.add_argument("--keep-models", default="5", help="packed models to keep: best, all, none or a count (default 5)")
    r.add_argument(
        "--track",
        action="append",
        default=[],
        type=_tracker,
        metavar="TRACKER",
        help="log the trials, metrics and best model to a tracker at the end: mlflow "
        "(to MLFLOW_TRACKING_URI, else RUN_DIR/mlruns); repeatable",
    )
    return r  # --quiet and --log-level: every sub-command's (cli/__init__.py, _global_flags)


TRACKERS = ("mlflow",)  # each the name of a finish hook (vprsearch/__init__.py) and of its library


def _tracker(name: str) -> str:
    """``--track NAME``: a known tracker whose library is installed, checked before anything runs."""
    import importlib.util

    if name not in TRACKERS:
        raise argparse.ArgumentTypeError(f"unknown tracker {name!r}; known: {', '.join(TRACKERS)}")
    if importlib.util.find_spec(name) is None:
        raise argparse.ArgumentTypeError(f"{name} is not installed: pip install vprsearch[{name}]")
    return name


def _run_search_flags(r: argparse.ArgumentParser) -> None:
    """The space, the optimizer and its options, the budget and the seed."""
    r.add_argument("--space", help="search space YAML file, or a shipped space's name (see `vprsearch spaces`)")
    r.add_argument("--optimizer", help="optimizer name (see `vprsearch optimizers`; default roa)")
    r.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE", help="optimizer option, repeatable")
    r.add_argument("--budget", type=int, help="new evaluations (default 12 for model spaces, 200 for function spaces)")
    r.add_argument("--seed", type=int, help="run seed, an integer >= 0 (default 0)")


def _run_execution_flags(r: argparse.ArgumentParser) -> None:
    """Where and how trials run: workers, executor, threads, device, limits."""
    r.add_argument(
        "--workers", type=int, help="trials in parallel (default: one per core for model spaces, 1 for function spaces)"
    )
    r.add_argument(
        "--executor", choices=EXECUTORS, help="where trials run (default: serial, or process when --workers > 1)"
    )
    r.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT (default: a LocalCluster on 127.0.0.1)")
    r.add_argument("--threads", type=int, help="torch threads per worker (default cores/workers)")
    r.add_argument(
        "--device",
        help="where trials train: auto (CUDA when present), cpu, cuda, "
        "cuda:N or mps; a runtime setting, not part of the space (default: the "
        "space's, else auto)",
    )
    r.add_argument("--precision", help="32 (default), bf16 or 16-mixed (CUDA only)")
    r.add_argument(
        "--deterministic",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="deterministic CUDA kernels (slower; the CPU always is; a resume keeps "
        "the run's unless --no-deterministic)",
    )
    r.add_argument(
        "--trials-per-gpu", type=int, help="workers sharing one GPU on a CUDA run (default 1: one trial per GPU)"
    )
    r.add_argument("--trial-timeout", type=float, help="seconds before a trial is stopped")
    r.add_argument(
        "--max-failures", type=int, default=10, help="stop after this many trials in a row fail (default 10)"
    )


def _run_data_flags(r: argparse.ArgumentParser) -> None:
    """The dataset and fixed settings over the space's, the run folder, a resume."""
    r.add_argument("--data", help="a dataset folder (replaces the space's data)")
    r.add_argument("--data-format", help="its layout: sequence, vprbench, utm or places")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="fix a setting (or pin a searched parameter), repeatable",
    )
    r.add_argument("--run-dir", help="run folder (default runs/<space>-<optimizer>-s<seed>-<time>)")
    r.add_argument(
        "--resume", metavar="RUN_DIR", help="resume the run in this folder (with --budget N: raise its budget to N)"
    )


def _run_fidelity_flags(r: argparse.ArgumentParser) -> None:
    """``--fidelity`` and its rungs (over the space's fidelity block)."""
    r.add_argument(
        "--fidelity",
        choices=("sha", "asha", "hyperband", "none"),
        help="multi-fidelity scheduler with epochs as the fidelity (overrides the "
        "space's fidelity block; none: every trial trains its full epochs)",
    )
    r.add_argument(
        "--min-epochs", type=int, help="with --fidelity: the lowest rung (default: the space's fidelity block, else 1)"
    )
    r.add_argument(
        "--max-epochs",
        type=int,
        help="with --fidelity: max fidelity (default: the space's fidelity block, else its fixed epochs)",
    )
    r.add_argument("--eta", type=int, help="with --fidelity: reduction factor (default 3)")


def add_train(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch train --space FILE --set KEY=VALUE ...``: one configuration, one trial."""
    t = sub.add_parser(
        "train", help="train and evaluate one configuration (--set for every searched parameter) into a run folder"
    )
    t.add_argument("--space", help="search space YAML file (every parameter it searches pinned with --set)")
    t.add_argument("--seed", type=int, help="run seed, an integer >= 0 (default 0)")
    _run_execution_flags(t)
    _run_data_flags(t)
    t.add_argument("--keep-models", default="5", help="packed models to keep: best, all, none or a count (default 5)")
    return t  # --quiet and --log-level: every sub-command's (cli/__init__.py, _global_flags)


def add_leaderboard(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch leaderboard RUN_DIR``."""
    lb = sub.add_parser("leaderboard", help="show a run's leaderboard")
    lb.add_argument("run_dir")
    lb.add_argument("--top", type=int, default=10)
    lb.add_argument("--json", action="store_true", help="print the leaderboard JSON")
    return lb


def add_plot(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch plot RUN_DIR``."""
    pl = sub.add_parser("plot", help="(re)draw a run's plots into RUN_DIR/plots")
    pl.add_argument("run_dir")
    return pl


def add_report(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch report RUN_DIR [--out FILE]``."""
    rp = sub.add_parser("report", help="(re)write a run's self-contained HTML page, RUN_DIR/report.html")
    rp.add_argument("run_dir")
    rp.add_argument("--out", help="where to write the page (default RUN_DIR/report.html)")
    return rp


def add_trials(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch trials RUN_DIR --format csv|json|parquet [--out FILE]``."""
    tr = sub.add_parser("trials", help="a run's trials as a table: one row per trial, params and metrics as columns")
    tr.add_argument("run_dir")
    tr.add_argument("--format", default="csv", choices=("csv", "json", "parquet"), help="default csv")
    tr.add_argument("--out", help="file to write (default: print; parquet needs --out)")
    return tr


def add_optimizers(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch optimizers [-v]``."""
    o = sub.add_parser("optimizers", help="list installed optimizers")
    o.add_argument("-v", "--verbose", action="store_true", help="show options")
    return o


def add_spaces(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch spaces``: the shipped search spaces and replay tables, by name."""
    return sub.add_parser("spaces", help="list the shipped search spaces and replay tables (for --space/--table NAME)")


def add_compare(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch compare RUN_DIR...``."""
    c = sub.add_parser("compare", help="compare optimizers over runs of one space")
    c.add_argument("run_dirs", nargs="+")
    c.add_argument("--out", help="output folder for comparison.json/.md and PNGs")
    c.add_argument("--target", type=float, help="score to reach (default: best seen minus 1%% of the range)")
    c.add_argument("--rope", type=float, help="region of practical equivalence (default 0.5%% of the range)")
    c.add_argument("--json", action="store_true", help="print comparison.json")
    c.add_argument("--steps", type=int, default=3000, help="emcee steps per chain (default 3000)")
    c.add_argument("--seed", type=int, default=0, help="seed of the samplers (default 0)")
    return c


def add_replay(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch replay --table T ...`` (``--fidelity``: a scheduler against full fidelity)."""
    rp = sub.add_parser("replay", help="replay optimizers against a full-grid run used as a table")
    src = rp.add_mutually_exclusive_group(required=True)
    src.add_argument("--table", help="a full-grid run folder, a table JSON or a shipped table's name")
    src.add_argument("--surrogate", help="a surrogate file (vprsearch surrogate): optimizers on its continuous space")
    rp.add_argument(
        "--optimizers",
        help="comma-separated NAME[@key=value...], or all (default all; with --fidelity: roa,random,sobol)",
    )
    rp.add_argument("--seeds", type=int, default=30)
    rp.add_argument(
        "--budget",
        type=int,
        help="evaluations per replay (required); with "
        "--fidelity: epochs per replay (default configurations x max epochs)",
    )
    rp.add_argument(
        "--fidelity",
        choices=("sha", "asha", "hyperband"),
        help="replay this scheduler against full fidelity on a table of per-epoch curves, in epoch units",
    )
    rp.add_argument("--min-epochs", type=int, help="with --fidelity: the lowest rung (default 1)")
    rp.add_argument("--max-epochs", type=int, help="with --fidelity: max fidelity (default the curves' length)")
    rp.add_argument("--eta", type=int, help="with --fidelity: reduction factor (default 3)")
    rp.add_argument("--workers", type=int, default=1, help="with --fidelity: simulated parallel workers (default 1)")
    rp.add_argument("--out", help="folder for the replay report (default runs/replay-<time>)")
    rp.add_argument(
        "--rope",
        type=float,
        help="ROPE on regret (default: the table's noise "
        "tolerance); with --fidelity: relative ROPE on epochs (default 0.1)",
    )
    rp.add_argument("--pairs", help="comma-separated A/B pairs for BEST (default: ROA/grid/random variants)")
    rp.add_argument("--runs", action="store_true", help="also write run folders under OUT/runs for compare")
    rp.add_argument("--steps", type=int, help="emcee steps per chain of the Bayesian figures (default 3000)")
    rp.add_argument("--json", action="store_true")
    return rp


def add_table(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch table RUN_DIR... --out FILE``."""
    t = sub.add_parser("table", help="write the replay table of finished grid runs (seeds grouped per config)")
    t.add_argument("run_dirs", nargs="+")
    t.add_argument("--out", required=True, help="table JSON, e.g. search_spaces/tables/NAME.json")
    return t


def add_surrogate(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch surrogate RUN_DIR... --out FILE``."""
    s = sub.add_parser("surrogate", help="fit a surrogate benchmark to finished runs of one space")
    s.add_argument("run_dirs", nargs="+")
    s.add_argument("--out", required=True, help="surrogate JSON, e.g. search_spaces/tables/NAME_surrogate.json")
    s.add_argument("--holdout", type=float, default=0.25, help="fraction of configurations held out (default 0.25)")
    s.add_argument("--seed", type=int, default=0, help="seed of the hold-out draw and the models (default 0)")
    s.add_argument("--score", help="what to model (default the runs' score): bcr, recall@1, ...")
    s.add_argument(
        "--splits",
        type=int,
        default=0,
        help="also repeat the validation over this many hold-out splits, the model chosen inside each "
        "(nested; about 50 s a split on ~120 configurations); default 0",
    )
    s.add_argument(
        "--kinds",
        default="gp,warped_gp,forest,ensemble",
        help="the candidate models, comma-separated, among gp, warped_gp, forest, ensemble, hurdle "
        "(default gp,warped_gp,forest,ensemble: the hurdle is available, not a default candidate)",
    )
    return s


def add_export(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch export RUN_DIR --out FILE``."""
    e = sub.add_parser("export", help="write a trial's deployable packed model")
    e.add_argument("run_dir")
    e.add_argument("--trial", default="best", help="best or a trial number")
    e.add_argument("--out", required=True)
    e.add_argument(
        "--device",
        help="also load the written file back and encode two images on "
        "this device (auto, cpu, cuda, cuda:N, mps) to check it runs there",
    )
    return e


def add_evaluate(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``vprsearch evaluate FILE_OR_RUN_DIR --data PATH --data-format F``."""
    ev = sub.add_parser("evaluate", help="evaluate a model file or run on a dataset folder")
    ev.add_argument("target", metavar="FILE_OR_RUN_DIR")
    ev.add_argument("--trial", default="best")
    ev.add_argument("--data", required=True)
    ev.add_argument("--data-format", required=True, help="synthetic, sequence, vprbench, utm or places")
    ev.add_argument("--queries", help="query condition/folder name")
    ev.add_argument("--database", help="database condition/folder name")
    ev.add_argument("--tolerance", type=int, help="frames of tolerance (sequence)")
    ev.add_argument(
        "--device",
        help="encode the images on this device: auto, cpu, cuda, "
        "cuda:N or mps (faiss searches on the host; default: the CPU)",
    )
    ev.add_argument(
        "--json",
        nargs="?",
        const=True,
        default=None,
        metavar="FILE",
        help="print the figures as JSON (or write them to FILE)",
    )
    return ev
