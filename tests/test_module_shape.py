"""Issue 13, "a house that reads one way": short functions and modules of one job across
the whole package, and one spelling of each public name."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import vprsearch

PACKAGE = Path(vprsearch.__file__).parent

# Every module of the package is checked; these few are one job each at more than
# about 400 lines, and say which (issue 13: "no module over about 400 lines unless one
# job needs it").
ONE_JOB_OVER_400 = {
    "study/fidelity_loop.py": "the multi-fidelity loop of a Study: jobs, rungs, decisions, snapshots and their resume",
    "optimizers/base.py": "the optimizer contract: Candidate, Result, Optimizer, BatchedOptimizer and the registry",
    "objectives/vpr/trial.py": "the VPR trial (one call, its rungs, the twin) over its sibling modules",
    "optimizers/roa_engine.py": "the ROA procedure as the authors' MATLAB runs it, most lines its write-up",
    "vpr/packed.py": "the bit-packed model file: header, packing, and the checks of a file from elsewhere",
    "report/plots.py": "a run's five figures from its leaderboard",
    "replay/fidelity.py": "a scheduler plus an optimizer replayed over per-epoch curves in simulated time",
}
MODULES = sorted(str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py"))
MAX_FUNCTION_LINES = 60
MAX_MODULE_LINES = 400  # "about 400"; ONE_JOB_OVER_400 may take up to 600
MAX_ONE_JOB_LINES = 600


def function_lengths(source: str) -> dict[str, int]:
    """Each function's source lines, its docstring, blank and comment-only lines left out."""
    lines = source.splitlines()
    out = {}
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        first = node.body[0]
        doc: set[int] = set()
        if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
            doc = set(range(first.lineno, first.end_lineno + 1))
        out[f"{node.name} (line {node.lineno})"] = sum(
            1
            for n in range(node.lineno, node.end_lineno + 1)
            if n not in doc and lines[n - 1].strip() and not lines[n - 1].strip().startswith("#")
        )
    return out


def test_the_length_rule_by_hand() -> None:
    src = 'def f(x):\n    """Doc\n    on two lines."""\n\n    # why\n    y = x\n    return y\n'
    assert function_lengths(src) == {"f (line 1)": 3}


@pytest.mark.parametrize("module", MODULES)
def test_functions_are_short_and_modules_small(module: str) -> None:
    source = (PACKAGE / module).read_text()
    long = {k: n for k, n in function_lengths(source).items() if n > MAX_FUNCTION_LINES}
    assert not long, f"{module}: functions over {MAX_FUNCTION_LINES} lines: {long}"
    limit = MAX_ONE_JOB_LINES if module in ONE_JOB_OVER_400 else MAX_MODULE_LINES
    assert len(source.splitlines()) <= limit, f"{module}: {len(source.splitlines())} lines"


def test_the_one_job_list_names_only_modules_that_need_it() -> None:
    for module in ONE_JOB_OVER_400:
        assert len((PACKAGE / module).read_text().splitlines()) > MAX_MODULE_LINES, f"{module} fits 400 now"


BRITISH = ("normalis", "standardis", "summaris", "optimis", "binaris", "minimis", "maximis", "initialis", "serialis")


def test_public_names_spell_ize_as_optimizer_binarizer_and_minimize_do() -> None:
    """One spelling in public names, and no -ise alias left beside it."""
    found = []
    for module in MODULES:
        tree = ast.parse((PACKAGE / module).read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
                if any(stem in node.name.lower() for stem in BRITISH):
                    found.append(f"{module}: {node.name}")
    assert not found
    from vprsearch.data import norm
    from vprsearch.deploy.model import DeployedModel
    from vprsearch.vpr import codes

    assert not hasattr(norm, "normalise") and not hasattr(codes, "l2_normalise")
    assert not hasattr(DeployedModel, "normalisation")
