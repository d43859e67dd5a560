"""Command line: argparse subcommands, nothing else."""
from __future__ import annotations

import argparse
import sys
from typing import Any, Sequence

import yaml


class UsageError(Exception):
    """Bad input: printed as one line, exit code 2."""


def parse_assignments(items: Sequence[str], flag: str) -> dict[str, Any]:
    """``key=value`` pairs; values parsed as YAML scalars (``3``, ``1e-3``, ``true``, ``[1,2]``)."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UsageError(f"{flag} {item!r}: expected key=value")
        try:
            out[key] = yaml.safe_load(raw) if raw else ""
        except yaml.YAMLError:
            out[key] = raw
    return out


def _cmd_run(args: argparse.Namespace) -> int:
    from .optimizers.base import OptimizerError, make_optimizer
    from .space import Space, SpaceError
    from .study import Study

    if args.budget is not None and args.budget < 1:
        raise UsageError(f"--budget must be >= 1, got {args.budget}")
    try:
        space = Space.from_yaml(args.space)
    except SpaceError as e:
        raise UsageError(str(e)) from None
    budget = args.budget or 50
    options = parse_assignments(args.opt, "--opt")
    try:
        optimizer = make_optimizer(args.optimizer, space, seed=args.seed, budget=budget, **options)
    except OptimizerError as e:
        raise UsageError(str(e)) from None
    study = Study(space, optimizer, budget=budget, seed=args.seed)
    best = study.run()
    print(f"{space.name}: {args.optimizer}, seed {args.seed}: {study.n_evaluations} evaluations, "
          f"{study.n_repeats} repeats, "
          f"{sum(t.status != 'ok' for t in study.trials)} failed")
    if best is None:
        print("no trial finished ok")
        return 1
    score = space.objective.get("score", "value")
    print(f"best {score} = {best.value:.6g} (trial {best.number}): {best.params}")
    return 0


def _cmd_optimizers(args: argparse.Namespace) -> int:
    from .optimizers.base import available_optimizers

    for name, cls in available_optimizers().items():
        print(f"{name:24s} {cls.description}")
        if args.verbose:
            for opt, default in cls.option_defaults.items():
                if opt == "algorithm":
                    continue
                doc = cls.option_docs.get(opt, "")
                print(f"{'':26s}{opt}={default!r}  {doc}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vprsearch", description=__doc__.splitlines()[0] if __doc__ else "")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a search over a space file")
    r.add_argument("--space", required=True, help="search space YAML file")
    r.add_argument("--optimizer", default="roa", help="optimizer name (see `vprsearch optimizers`)")
    r.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                   help="optimizer option, repeatable")
    r.add_argument("--budget", type=int, default=None, help="evaluations (default 50)")
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=_cmd_run)
    o = sub.add_parser("optimizers", help="list installed optimizers")
    o.add_argument("-v", "--verbose", action="store_true", help="show options")
    o.set_defaults(func=_cmd_optimizers)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UsageError as e:
        print(f"vprsearch: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vprsearch: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
