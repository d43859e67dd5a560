"""Issue 13, "a house that reads one way": short functions and modules of one job across
the whole package, and the names that moved between modules still importable (the very
same objects) from where they used to live."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import vprsearch

PACKAGE = Path(vprsearch.__file__).parent

# Every module of the package is checked; these few are one job each at more than
# about 400 lines, and say which (issue 13: "no module over about 400 lines unless one
# job needs it").
ONE_JOB_OVER_400 = {
    "study/fidelity_loop.py": "the multi-fidelity half of Study: jobs, rungs, decisions, snapshots and their resume",
    "study/loop.py": "the study loop: ask, de-duplicate, submit, wait, tell, the budget, failures, the commit rule",
    "optimizers/base.py": "the optimizer contract: Candidate, Result, Optimizer, BatchedOptimizer and the registry",
    "objectives/vpr.py": "the VPR trial (one call, its rungs, the twin) over the vpr_* modules it re-exports",
    "optimizers/roa_engine.py": "the ROA procedure as the authors' MATLAB runs it, most lines its write-up",
    "vpr/packed.py": "the bit-packed model file: header, packing, and the checks of a file from elsewhere",
    "plots.py": "a run's five figures from its leaderboard",
    "fidelity_replay.py": "a scheduler plus an optimizer replayed over per-epoch curves in simulated time",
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


MOVED = {
    "vprsearch.train": {
        "vprsearch.train_state": ["TrainStats", "TrainCheckpoint", "save_checkpoint", "load_checkpoint"],
        "vprsearch.train_recipe": ["OPTIMIZERS", "SCHEDULES", "real_activations"],
    },
    "vprsearch.data.synthetic": {
        "vprsearch.data.synthetic_scene": [
            "GENERATOR_VERSION",
            "SUPERSAMPLE",
            "KNOWN_CONDITIONS",
            "place_layout",
            "render_image",
        ],
    },
    "vprsearch.replay_table": {
        "vprsearch.replay_table_model": ["TABLE_FORMAT", "TABLE_VERSION", "ConfigEntry", "SeedEntry", "Table"],
    },
    "vprsearch.vpr.size": {
        "vprsearch.vpr.packed": [
            "save_packed",
            "load_packed",
            "read_packed_header",
            "validate_header",
            "PackedFileError",
            "MAGIC",
            "FORMAT_VERSION",
            "CONFIG_BOUNDS",
            "MAX_IMAGE_SIDE",
            "MAX_HEADER_BYTES",
        ],
        "vprsearch.vpr.stored": ["GROUPS"],
    },
    "vprsearch.vpr.binarizers": {
        "vprsearch.vpr.ste": ["sign_pm1", "SteSignFn"],
        "vprsearch.vpr.activation_binarizers": [
            "ActivationBinarizer",
            "ApproxSign",
            "ApproxSignFn",
            "DorefaActFn",
            "DorefaActivation",
            "LeakySign",
            "LeakySignEq3",
            "LeakySignEq3Fn",
            "LeakySignFn",
            "LeakyTanh",
            "LeakyTanhFn",
            "PReluActivation",
            "ReluActivation",
            "RSign",
            "SteSign",
            "ACTIVATION_BINARIZERS",
            "get_activation_binarizer",
        ],
        "vprsearch.vpr.weight_binarizers": [
            "WeightBinarizer",
            "SteSignWeight",
            "MagnitudeAwareSign",
            "DorefaWeight",
            "IdentityWeight",
            "ScaledSignFn",
            "RoundSteFn",
            "WEIGHT_BINARIZERS",
            "get_weight_binarizer",
        ],
    },
    "vprsearch.data.loader": {
        "vprsearch.data.norm": [
            "MEAN",
            "STD",
            "INPUT_NORMS",
            "InputNorm",
            "normalise",
            "per_image_zscore",
            "dataset_stats",
        ],
        "vprsearch.data.batches": ["augment", "VPR_AUGMENT", "TrainBatches"],
    },
}


@pytest.mark.parametrize("old", MOVED)
def test_moved_names_are_the_same_objects_at_their_old_address(old: str) -> None:
    before = importlib.import_module(old)
    for new, names in MOVED[old].items():
        after = importlib.import_module(new)
        for name in names:
            assert getattr(before, name) is getattr(after, name), f"{old}.{name} is not {new}.{name}"


def test_the_private_names_tests_import_from_train_still_work() -> None:
    from vprsearch import train, train_recipe

    assert train._Ema is train_recipe.Ema and train._lr_factor is train_recipe.lr_factor


BRITISH = ("normalis", "standardis", "summaris", "optimis", "binaris", "minimis", "maximis", "initialis", "serialis")


def test_public_names_spell_ize_as_optimizer_binarizer_and_minimize_do() -> None:
    """One spelling in public names; the old -ise ones stay only as plain aliases."""
    found = []
    for module in MODULES:
        tree = ast.parse((PACKAGE / module).read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
                if any(stem in node.name.lower() for stem in BRITISH):
                    found.append(f"{module}: {node.name}")
    assert not found
    from vprsearch.data import normalise, normalize
    from vprsearch.vpr.codes import l2_normalise, l2_normalize

    assert normalise is normalize and l2_normalise is l2_normalize
