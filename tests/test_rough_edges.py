"""Issue 22's rough edges, each as a new user met it: ``--version``, examples in
``--help``, ``| head`` on a long output, ``optimizers -v``, an interval printed without
its value inside, recalls in two units, and two counts of one run's trials."""

from __future__ import annotations

import io
import random
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from vprsearch import Space, Study, __version__
from vprsearch.cli import EXAMPLES, build_parser, main
from vprsearch.cli.run import _report_run
from vprsearch.deploy.evaluation import format_summary
from vprsearch.leaderboard.table import format_interval
from vprsearch.optimizers import make_optimizer
from vprsearch.optimizers.listing import optimizer_lines

SPHERE = Path(__file__).resolve().parents[1] / "search_spaces" / "functions" / "sphere.yaml"


def test_version_prints_and_exits_0(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"vprsearch {__version__}"


def test_help_ends_with_examples_that_parse(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "examples:" in out and "vprsearch optimizers -v" in out
    commands = [ln.split("#")[0].strip() for ln in EXAMPLES.splitlines() if ln.strip().startswith("vprsearch ")]
    assert 4 <= len(commands) <= 6
    for cmd in commands:  # each a real command line of today's parser
        args = build_parser().parse_args(shlex.split(cmd)[1:])
        assert callable(args.func), cmd


class _ClosedPipe(io.StringIO):
    def write(self, s: str) -> int:
        raise BrokenPipeError(32, "Broken pipe")


def test_a_closed_stdout_ends_quietly_with_141(monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    assert main(["optimizers", "-v"]) == 141
    assert capsys.readouterr().err == ""


def test_leaderboard_json_into_head_has_no_traceback(tmp_path):
    """The real pipe: the reader goes after one line of a leaderboard larger than the pipe's buffer."""
    run = tmp_path / "run"
    argv = ["run", "--space", str(SPHERE), "--optimizer", "random", "--budget", "150", "--run-dir", str(run), "--quiet"]
    assert main(argv) == 0
    assert (run / "leaderboard.json").stat().st_size > 90_000  # over a 64 KiB pipe buffer
    p = subprocess.Popen(
        [sys.executable, "-m", "vprsearch.cli", "leaderboard", str(run), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert p.stdout is not None and p.stdout.readline().strip() == b"{"
    p.stdout.close()  # as `head -1` does
    err = p.stderr.read().decode() if p.stderr else ""
    assert p.wait(timeout=60) == 141 and "Traceback" not in err and err == ""


def _block(lines: list[str], head: str) -> list[str]:
    """The lines under ``head`` up to the next line that is not an option line."""
    i = next(k for k, ln in enumerate(lines) if ln.split()[:1] == [head])
    out = []
    for ln in lines[i + 1 :]:
        if not ln.startswith(" " * 26):
            break
        out.append(ln.strip())
    return out


def test_optimizers_v_lists_each_option_once_and_under_its_sampler():
    lines = optimizer_lines(verbose=True)
    for opt in ("x0=", "initial_step=", "ftol_rel=", "n_startup_trials="):  # once, not once per algorithm
        assert sum(ln.strip().startswith(opt) for ln in lines) == 1, opt
    tpe, cmaes = _block(lines, "optuna:tpe"), _block(lines, "optuna:cmaes")
    assert [o.split("=")[0] for o in tpe] == ["multivariate", "constant_liar"]
    assert [o.split("=")[0] for o in cmaes] == ["sigma0", "popsize"]
    assert all("tpe only" in o for o in tpe) and all("cmaes only" in o for o in cmaes)
    # the checks read the same table: a TPE option on CMA-ES is refused, naming TPE
    space = Space.from_yaml(SPHERE)
    with pytest.raises(ValueError, match="option multivariate applies to optuna:tpe only"):
        make_optimizer("optuna:cmaes", space, seed=0, multivariate=True)
    with pytest.raises(ValueError, match="option sigma0 applies to optuna:cmaes only"):
        make_optimizer("optuna:tpe", space, seed=0, sigma0=0.2)
    # without -v: one line per name, as --optimizer takes them
    names = [ln.split()[0] for ln in optimizer_lines()]
    assert "optuna:tpe" in names and "nlopt:direct_l" in names and "nlopt:<algorithm>" not in names


def _parts(text: str) -> tuple[float, float, float]:
    m = re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", text)
    assert m, text
    v, lo, hi = (float(g) for g in m.groups())
    return v, lo, hi


def test_a_printed_interval_holds_its_printed_value():
    # the leaderboard's case: a saturated BCR equals its upper bound
    assert format_interval(9.048, [8.21, 9.048]) == "9.05 [8.2, 9.1]"
    assert format_interval(0.353, [0.281, 0.429]) == "0.353 [0.28, 0.43]"  # nearest where it is ordered
    assert format_interval(0.0449, [0.0449, 0.0712]) == "0.0449 [0.044, 0.071]"  # was [0.045, 0.071]
    rng = random.Random(0)
    for _ in range(3000):
        e = rng.uniform(-5, 4)
        lo = rng.uniform(-1, 1) * 10**e
        hi = lo + abs(rng.gauss(0, 1)) * 10 ** rng.uniform(e - 4, e + 1)
        v = rng.choice([lo, hi, rng.uniform(lo, hi)])
        p, a, b = _parts(format_interval(v, [lo, hi]))
        assert a <= p <= b, (v, lo, hi)


def test_recalls_are_fractions_in_evaluate_too():
    res = {
        "model": "m.vprs",
        "model_name": "forestsnet",
        "image_size": [32, 32],
        "code": "bits",
        "data": {"path": "d", "format": "places", "split": "all"},
        "num_database": 10,
        "num_queries": 20,
        **{f"recall@{n}": r for n, r in ((1, 0.35), (5, 0.6), (10, 0.75), (20, 0.9))},
        "auc_pr": 0.5,
        "extended_precision": 0.4,
        "precision_at_recall": {"0": 1.0, "20": 0.9, "100": 0.35},
        "recall@1_by_condition": {"winter": 0.25},
        "encoding_ms_per_image": 1.0,
        "matching_ms_per_query": 0.01,
        "bytes_per_descriptor": 64,
        "descriptor_dim": 512,
    }
    text = format_summary(res)
    assert "R@1 0.350  R@5 0.600" in text and "(fractions)" in text and "winter 0.250" in text
    assert "R=0.2: 0.900" in text and "%" not in text


def test_the_summary_counts_trials_as_the_leaderboard_does(tmp_path, capsys):
    """A space of 3 configurations, a budget of 3: random search asks some twice, and
    each repeat is a trial (a number on the leaderboard) but no evaluation."""
    space = Space.from_dict(
        {"name": "c", "objective": {}, "params": {"k": {"type": "categorical", "choices": [1, 2, 3]}}}
    )
    study = Study(space, "random", budget=3, objective=lambda p: float(p["k"]), run_dir=tmp_path / "r", plots=False)
    best = study.run()
    counts = __import__("json").loads((tmp_path / "r" / "leaderboard.json").read_text())["counts"]
    assert counts["repeats"] > 0 and study.n_evaluations == 3
    assert _report_run(study, best, tmp_path / "r") == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith(f"{counts['trials']} trials ({counts['ok']} ok, 0 failed, 0 timed out, ")
    assert f"{counts['repeats']} repeats; 3 evaluations)" in first
