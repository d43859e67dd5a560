"""The package's shape: one error root, imports that point one way, no torch where none is needed."""

from __future__ import annotations

import ast
import importlib
import inspect
import itertools
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import vprsearch
from vprsearch.errors import TrialFailed, VprsearchError

PACKAGE = Path(vprsearch.__file__).parent


def _all_modules() -> list[str]:
    """Every module of the vprsearch package, by dotted name."""
    return sorted(m.name for m in pkgutil.walk_packages(vprsearch.__path__, "vprsearch."))


# ---------------------------------------------------------------- the import graph
def _module_files() -> dict[str, Path]:
    """Dotted module name -> source file, for every ``.py`` under vprsearch/."""
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(node: ast.AST, type_checking: bool = False):
    """Every import statement under ``node`` (functions included); ``if TYPE_CHECKING:``
    blocks only with ``type_checking``."""
    for child in ast.iter_child_nodes(node):
        if not type_checking and isinstance(child, ast.If) and _type_checking(child.test):
            for c in child.orelse:
                yield from _imports_in(c, type_checking)
            continue
        yield from _imports_in(child, type_checking)


def _imports_in(node: ast.AST, type_checking: bool = False):
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        yield node
    yield from _imports(node, type_checking)


def import_graph(type_checking: bool = True) -> dict[str, dict[str, int]]:
    """module -> {imported vprsearch module: line}, relative imports resolved.

    ``from X import name`` is an edge to ``X.name`` when that is a module, else to
    ``X``; parent packages a dotted import runs on the way are not edges of their own.
    Imports under ``if TYPE_CHECKING:`` count unless ``type_checking`` is False: a cycle
    hidden from the interpreter is still a cycle to a reader.
    """
    files = _module_files()
    graph: dict[str, dict[str, int]] = {}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        edges: dict[str, int] = {}
        for node in _imports(ast.parse(path.read_text(), str(path)), type_checking):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                if node.level:
                    parts = package.split(".")
                    base = ".".join(parts[: len(parts) - node.level + 1] + [node.module or ""])
                    base = base.rstrip(".")
                else:
                    base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            for t in targets:
                if t in files and t != mod:
                    edges.setdefault(t, node.lineno)
        graph[mod] = edges
    return graph


def find_cycle(graph: dict[str, dict[str, int]]) -> list[str] | None:
    """One import cycle as ``[a, b, ..., a]``, or None (depth-first search, colours)."""
    colour = dict.fromkeys(graph, 0)  # 0 new, 1 on the stack, 2 done
    stack: list[str] = []

    def visit(v: str) -> list[str] | None:
        colour[v] = 1
        stack.append(v)
        for w in sorted(graph[v]):
            if colour[w] == 1:
                return stack[stack.index(w) :] + [w]
            if colour[w] == 0 and (found := visit(w)):
                return found
        stack.pop()
        colour[v] = 2
        return None

    for v in sorted(graph):
        if colour[v] == 0 and (found := visit(v)):
            return found
    return None


def test_the_graph_sees_relative_function_level_and_type_checking_imports() -> None:
    g = import_graph()
    assert "vprsearch.space.core" in g["vprsearch.optimizers.base"]  # from ..space.core import
    src = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from a import b\n"
    assert len(list(_imports(ast.parse(src), True))) == 2 and len(list(_imports(ast.parse(src)))) == 1
    assert "vprsearch.objectives.vpr.trial" in g["vprsearch.objectives.builtin"]  # inside a function
    assert "vprsearch.errors" in g["vprsearch.objectives.vpr.trial"]
    assert find_cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b": 1}, "b": {}}) is None


def test_no_import_cycles() -> None:
    graph = import_graph()
    cycle = find_cycle(graph)
    if cycle:
        steps = [f"{a} (line {graph[a][b]}) -> {b}" for a, b in itertools.pairwise(cycle)]
        pytest.fail("import cycle:\n  " + "\n  ".join(steps))


# ------------------------------------------------------------ one home per name
# the packages whose __init__ names public faces; every other module exports only what it defines
FACES = {
    "vprsearch",
    "vprsearch.optimizers",
    "vprsearch.study",
    "vprsearch.journal",
    "vprsearch.leaderboard",
    "vprsearch.fidelity",
    "vprsearch.replay",
    "vprsearch.replay.surrogate",
    "vprsearch.compare",
    "vprsearch.space",
    "vprsearch.data",
    "vprsearch.data.formats",
    "vprsearch.vpr.binarizers",
    "vprsearch.vpr.train",
    "vprsearch.executors",
    "vprsearch.objectives",
    "vprsearch.report",
    "vprsearch.integrations",
    "vprsearch.cli",
}


def _defined_and_all(tree: ast.Module) -> tuple[set[str], list[str]]:
    """The names a module's own top level binds (def, class, assignment) and its ``__all__``."""
    defined: set[str] = set()
    listed: list[str] = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
            defined |= names
            if "__all__" in names and node.value is not None:
                listed = list(ast.literal_eval(node.value))
    return defined, listed


def test_no_module_re_exports_a_name() -> None:
    """A name listed in ``__all__`` is defined there (package faces excepted), and no
    module serves names through a module-level ``__getattr__``."""
    strays, getattrs = [], []
    for mod, path in _module_files().items():
        tree = ast.parse(path.read_text())
        if any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body):
            getattrs.append(mod)
        if mod in FACES:
            continue
        defined, listed = _defined_and_all(tree)
        strays += [f"{mod}.{n}" for n in listed if n not in defined]
    assert not getattrs, f"module-level __getattr__ in {getattrs}"
    assert not strays, f"re-exported (listed in __all__, defined elsewhere): {strays}"


def test_the_re_export_check_by_hand() -> None:
    defined, listed = _defined_and_all(ast.parse("from x import a\nb = 1\n__all__ = ['a', 'b']\n"))
    assert sorted(set(listed) - defined) == ["a"]


# Public names that two modules may both define, each with its reason. Nothing else: a
# second definition is either the same thing (import it from its one home) or another
# thing (give it a name that says which).
TWO_HOMES_ALLOWED = {
    # the torch-free package faces: a wrapper that imports the module it names on first
    # call, so that `import vprsearch` / `import vprsearch.vpr` loads no torch
    ("load_model", "vprsearch"): "vprsearch.deploy.model",
    ("build_model", "vprsearch.vpr"): "vprsearch.vpr.build",
    ("model_size", "vprsearch.vpr"): "vprsearch.vpr.size",
}


def _public_definitions(tree: ast.Module) -> set[str]:
    """The public names (no leading underscore) a module's own top level defines."""
    return {n for n in _defined_and_all(tree)[0] if not n.startswith("_")}


def _two_homes(sources: dict[str, str]) -> dict[str, list[str]]:
    """name -> the modules defining it at top level, for names defined in more than one."""
    homes: dict[str, list[str]] = {}
    for mod, text in sorted(sources.items()):
        for name in _public_definitions(ast.parse(text)):
            homes.setdefault(name, []).append(mod)
    return {n: mods for n, mods in homes.items() if len(mods) > 1}


def test_no_public_name_is_defined_in_two_modules() -> None:
    """One home per name: a public constant, function or class is defined at the top level
    of one module of the package (the allowed face wrappers aside), so that
    ``from vprsearch.x import NAME`` has one answer; others import it from there."""
    found = _two_homes({mod: path.read_text() for mod, path in _module_files().items()})
    allowed: dict[str, set[str]] = {}
    for (name, face), home in TWO_HOMES_ALLOWED.items():
        allowed.setdefault(name, set()).update({face, home})
    strays = {n: mods for n, mods in found.items() if set(mods) != allowed.get(n)}
    assert not strays, "defined in two modules (one home, or a name that says which):\n  " + "\n  ".join(
        f"{n}: {', '.join(mods)}" for n, mods in sorted(strays.items())
    )
    assert {n for n, _ in TWO_HOMES_ALLOWED} <= set(found), "an allowed pair is gone: drop it from TWO_HOMES_ALLOWED"


def test_the_two_homes_check_by_hand() -> None:
    sources = {
        "a": "X = 1\n_p = 1\ndef f(): pass\nclass C: pass\n",
        "b": "from a import X\nX2 = 2\n_p = 2\ndef f(): pass\n",
        "c": "C: int = 3\nif True:\n    X = 4\n",
    }
    assert _two_homes(sources) == {"C": ["a", "c"], "f": ["a", "b"]}


def test_at_most_twelve_modules_at_the_package_root() -> None:
    root = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(root) <= 12, root


def _room(module: str) -> str:
    """A module's room: its subpackage, or itself at the package root (the top package is "")."""
    parts = module.split(".")[1:]
    return parts[0] if parts else ""


def _floors(edges: dict[str, set[str]]) -> list[str]:
    """The longest chain of rooms along the imports (an acyclic graph), top first."""
    memo: dict[str, list[str]] = {}

    def chain(room: str) -> list[str]:
        if room not in memo:
            below = [chain(r) for r in sorted(edges.get(room, ()))]
            memo[room] = [room, *max(below, key=len, default=[])]
        return memo[room]

    return max((chain(r) for r in sorted(edges)), key=len, default=[])


def test_the_house_has_at_most_eleven_floors() -> None:
    """Issue 23's measure: rooms (subpackages and root modules), floors (the longest chain of
    rooms an import path walks down). Was 55 rooms on 15 floors."""
    edges: dict[str, set[str]] = {}
    for a, targets in import_graph().items():
        edges.setdefault(_room(a), set())
        edges[_room(a)] |= {_room(b) for b in targets if _room(b) != _room(a)}
    longest = _floors(edges)
    assert len(longest) <= 11, " -> ".join(r or "<top>" for r in longest)
    assert _floors({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == ["a", "b", "c"]  # the measure by hand


# Top to bottom: an import may only point down this list (a package's modules may import
# each other). DESIGN: cli -> {compare, replay, report} -> study -> {objectives, optimizers,
# journal, executors} -> space -> errors; objectives.vpr -> {vpr, data}. The registries a
# space is checked against (objective kinds, models) sit below the space.
LAYERS = [
    "cli",
    "",  # the top package: its public API and the finish hooks it attaches
    "integrations",
    "replay",
    "report",
    "compare",
    "study",
    "deploy",
    "objectives",
    "objectives.vpr",
    "vpr",
    "data",
    "device",
    "optimizers",
    "journal",
    "executors",
    "leaderboard",
    "space",
    "registry",
    "fidelity",
    "scores",
    "intervals",
    "logs",
    "limits",
    "counts",
    "runtime",
    "fileio",
    "status",
    "_version",
    "errors",
]


def _layer(mod: str) -> str:
    parts = mod.split(".")[1:]
    if parts[:2] == ["objectives", "vpr"]:
        return "objectives.vpr"
    return parts[0] if parts else ""


def test_imports_point_one_way() -> None:
    rank = {name: i for i, name in enumerate(LAYERS)}
    up = []
    for a, edges in import_graph().items():
        for b, line in edges.items():
            la, lb = _layer(a), _layer(b)
            if la != lb and rank[la] > rank[lb]:
                up.append(f"{a} (line {line}) -> {b}")
    assert not up, "imports pointing up:\n  " + "\n  ".join(up)
    assert {_layer(m) for m in _module_files()} <= set(rank), "a new package: place it in LAYERS"


def test_errors_is_a_leaf() -> None:
    assert import_graph()["vprsearch.errors"] == {}


@pytest.mark.parametrize("module", ["vprsearch.optimizers", "vprsearch.space.core", "vprsearch.objectives"])
def test_importing_the_search_foundation_does_not_import_torch(module: str) -> None:
    # the space is checked through the objective registry, which knows no model code
    code = (
        f"import sys, {module}; from vprsearch.space.core import Space; "
        "Space.from_dict({'name': 'm', 'objective': {'model': 'forestsnet'}, "
        "'params': {'lr': {'type': 'float', 'low': 0.1, 'high': 1}}}); "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_one_model_registry_where_the_built_in_models_register_like_plugins() -> None:
    from vprsearch.registry import models as registry
    from vprsearch.vpr import build

    assert registry.model_entry("forestsnet").builder == "vprsearch.vpr.forestsnet:build_forestsnet"
    assert registry.model_entry("capsnet").builder == "vprsearch.vpr.capsnet:CapsNetDescriptor"
    source = Path(build.__file__).read_text()
    assert '== "forestsnet"' not in source and '== "capsnet"' not in source
    graph = import_graph()
    assert set(graph["vprsearch.registry.models"]) <= {"vprsearch.errors"}
    assert not any(
        b.startswith("vprsearch.objectives") for a in graph if a.startswith("vprsearch.vpr") for b in graph[a]
    )


def test_the_space_knows_objectives_only_through_the_registries_below_it() -> None:
    # the space imports nothing above it; the registries import only each other and errors
    graph = import_graph()
    above = ("vprsearch.objectives", "vprsearch.vpr")
    up = {b for a in graph if a.startswith("vprsearch.space") for b in graph[a] if b.startswith(above)}
    assert not up, up
    below = {b for a in graph if a.startswith("vprsearch.registry") for b in graph[a]}
    assert below <= {"vprsearch.errors", "vprsearch.registry.models", "vprsearch.registry.objectives"}, below


# ---------------------------------------------------------------- the error root
def test_every_exception_class_derives_from_the_root() -> None:
    # Exception subclasses only: a KeyboardInterrupt subclass (the CLI's SIGTERM) must
    # stay outside ``except Exception``
    strays = []
    for name in _all_modules():
        module = importlib.import_module(name)
        for obj_name, obj in vars(module).items():
            if (
                inspect.isclass(obj)
                and issubclass(obj, Exception)
                and obj.__module__ == name
                and not issubclass(obj, VprsearchError)
            ):
                strays.append(f"{name}.{obj_name}")
    assert not strays, f"exception classes outside VprsearchError: {strays}"


def test_errors_keep_their_older_bases() -> None:
    from vprsearch.journal import JournalError
    from vprsearch.optimizers import OptimizerError
    from vprsearch.space.file import SpaceError
    from vprsearch.study import StudyError

    assert issubclass(SpaceError, ValueError) and issubclass(OptimizerError, ValueError)
    assert issubclass(StudyError, RuntimeError) and issubclass(JournalError, RuntimeError)


def test_trial_failed_is_one_class_wherever_it_is_imported() -> None:
    from vprsearch import study

    assert study.TrialFailed is TrialFailed is vprsearch.TrialFailed


def test_cli_turns_any_vprsearch_error_into_one_line_and_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from vprsearch import cli
    from vprsearch.journal import JournalError

    def boom(args: object) -> int:
        raise JournalError("first line\nsecond line")

    monkeypatch.setattr(cli, "_cmd_optimizers", boom)
    assert cli.main(["optimizers"]) == 2
    err = capsys.readouterr().err
    assert err == "vprsearch: error: first line; second line\n"


# ---------------------------------------------------- Study.best = leaderboard's first row
_RANKINGS = [
    # score, direction, tiebreak (the two minimised tiebreaks, and the noise-aware BCR)
    ("recall@1", "maximize", "size_mib"),
    ("size_mib", "minimize", "eta_m"),
    ("bcr", "maximize", "size_mib"),
]


def _tied_objective(score: str, tiebreak: str):
    """Scores from three levels (many ties); the tiebreak missing, NaN or set by turns."""

    def objective(params: dict) -> dict:
        a = params["a"]
        out = {score: [0.5, 0.7, 0.7][a % 3], "bcr_saturated": a % 4 == 0}
        if a % 5 == 1:
            out[tiebreak] = float("nan")
        elif a % 5 != 0:
            out[tiebreak] = float((a * 7) % 11)
        return out

    return objective


@pytest.mark.parametrize(("score", "direction", "tiebreak"), _RANKINGS)
def test_study_best_is_the_leaderboards_first_row(tmp_path: Path, score: str, direction: str, tiebreak: str) -> None:
    from vprsearch.leaderboard.rank import rank_key, sort_trials
    from vprsearch.space.core import Space
    from vprsearch.study import Study

    space = Space.from_dict(
        {
            "name": "ties",
            "objective": {"model": "forestsnet", "score": score, "direction": direction, "tiebreak": tiebreak},
            "params": {"a": {"type": "categorical", "choices": list(range(20))}},
        }
    )
    study = Study(
        space, "grid", budget=20, objective=_tied_objective(score, tiebreak), run_dir=tmp_path / "run", plots=False
    )
    best = study.run()
    lb = json.loads((tmp_path / "run" / "leaderboard.json").read_text())
    first = lb["trials"][0]
    assert best is not None and lb["best"]["number"] == first["number"] == best.number
    # ... and the same sort reached either way: the leaderboard's order is rank_key's
    again = sort_trials([dict(t) for t in lb["trials"]], direction, tiebreak, score)
    assert [t["number"] for t in again] == [t["number"] for t in lb["trials"]]
    ranked = [t for t in study.history if t.status == "ok"]
    by_key = min(
        ranked,
        key=lambda t: rank_key(
            t.value, t.metrics.get(tiebreak), t.number, t.metrics, score=score, direction=direction, tiebreak=tiebreak
        ),
    )
    assert by_key.number == best.number
    assert any(tiebreak not in t.metrics for t in ranked)  # the case this is about


# ------------------------------------------------------------------ statuses
def test_trial_statuses_are_defined_once_and_stay_plain_strings() -> None:
    from vprsearch import leaderboard, optimizers
    from vprsearch.status import FINISHED as TOLD, LISTED, TrialStatus

    # one home: the optimizers and the leaderboard read vprsearch.status, no alias of their own
    assert not hasattr(optimizers, "STATUSES") and not hasattr(leaderboard, "STATUSES")
    assert TOLD == ("ok", "failed", "timeout", "pruned")  # pruned kept for issue 15
    assert LISTED == (*TOLD, "running")
    assert {s.value for s in TrialStatus} >= set(LISTED)
    assert TrialStatus.OK == "ok" and f"{TrialStatus.PRUNED}" == "pruned"
    assert json.dumps([TrialStatus.TIMEOUT]) == '["timeout"]'


# ------------------------------------------------------- one atomic write, one JSON clean
def test_atomic_write_leaves_the_old_file_on_failure_and_no_temporary(tmp_path: Path) -> None:
    from vprsearch.fileio import atomic_path, atomic_write_text

    target = tmp_path / "sub" / "f.json"
    atomic_write_text(target, "old\n")
    assert target.read_text() == "old\n" and (target.stat().st_mode & 0o777) != 0o600
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed half-way")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in target.parent.iterdir()) == ["f.json"]


def test_json_clean_makes_strict_json() -> None:
    np = pytest.importorskip("numpy")
    from vprsearch.fileio import json_clean

    raw = {
        1: (np.float32(0.5), float("nan"), np.int64(3), np.array([1.0, np.inf])),
        "p": Path("a/b"),
        "b": np.bool_(True),
    }
    assert json_clean(raw) == {"1": [0.5, None, 3, [1.0, None]], "p": "a/b", "b": True}
    with pytest.raises(TypeError):
        json_clean({"x": object()})
    keep = object()
    assert json_clean([keep], unknown="keep") == [keep]


def test_the_study_imports_no_plotting_and_draws_through_a_finish_hook(tmp_path):
    from vprsearch.space.core import Space
    from vprsearch.study import FINISH_HOOKS, Study, register_finish_hook

    files = _module_files()
    for name, path in files.items():
        if name.startswith("vprsearch.study"):
            tree = ast.parse(path.read_text())
            names = {getattr(n, "module", None) or "" for n in _imports(tree)} | {
                a.name for n in _imports(tree) for a in n.names
            }
            assert not any("plots" in n or "matplotlib" in n for n in names), name
    assert "plot" in FINISH_HOOKS  # attached by the top package

    seen = []
    register_finish_hook("test_seen", lambda board, run_dir: seen.append((board["counts"]["trials"], run_dir)))
    register_finish_hook("test_fails", lambda board, run_dir: 1 / 0)
    try:
        space = Space.from_dict(
            {"name": "s", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": 0, "high": 1}}}
        )
        run = tmp_path / "run"
        Study(
            space,
            "random",
            budget=3,
            objective=lambda p: p["x"],
            run_dir=run,
            plots=False,
            finish_hooks=["test_seen", "test_fails", "nope"],
        ).run()
        assert seen == [(3, run)]
        assert not (run / "plots").exists()
        from vprsearch.journal import Journal

        with Journal(run / "journal.sqlite") as j:
            kinds = [k for (k,) in j.db.execute("SELECT kind FROM events WHERE kind LIKE '%_error'")]
        assert kinds == ["test_fails_error", "nope_error"]
    finally:
        FINISH_HOOKS.pop("test_seen", None)
        FINISH_HOOKS.pop("test_fails", None)


# ------------------------------------------------- Study and Journal by composition
def _classes_under(package: str) -> list[tuple[str, ast.ClassDef]]:
    """Every class statement (nested ones too) in the modules of ``package``."""
    out = []
    for mod, path in sorted(_module_files().items()):
        if mod == package or mod.startswith(package + "."):
            tree = ast.parse(path.read_text(), str(path))
            out += [(mod, node) for node in ast.walk(tree) if isinstance(node, ast.ClassDef)]
    return out


def _raises_not_implemented(cls: ast.ClassDef) -> list[int]:
    """The lines where ``cls`` raises NotImplementedError (the class or an instance of it)."""
    lines = []
    for node in ast.walk(cls):
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(exc, ast.Name) and exc.id == "NotImplementedError":
                lines.append(node.lineno)
    return lines


def _stub_annotations(cls: ast.ClassDef) -> list[str]:
    """Attributes a plain class only declares at class level (``x: int``, no value): a
    mixin's promise that another class of the stack sets them. Dataclasses, protocols
    and named tuples declare their fields that way on purpose, so they are left out."""
    decorators = {getattr(d, "id", getattr(d, "attr", None)) for d in cls.decorator_list}
    decorators |= {
        getattr(d.func, "id", getattr(d.func, "attr", None)) for d in cls.decorator_list if isinstance(d, ast.Call)
    }
    bases = {getattr(b, "id", getattr(b, "attr", None)) for b in cls.bases}
    if "dataclass" in decorators or bases & {"Protocol", "NamedTuple", "TypedDict"}:
        return []
    return [
        n.target.id
        for n in cls.body
        if isinstance(n, ast.AnnAssign) and n.value is None and isinstance(n.target, ast.Name)
    ]


def test_no_class_of_the_study_or_the_journal_is_a_stub_waiting_for_a_mixin() -> None:
    """Issue 23: the study and the journal are composed of parts, each made with what it
    needs, so no class raises NotImplementedError for another class of a stack to fill
    in, nor declares attributes it never sets (there is no plugin base class here)."""
    stubs, declared = [], []
    for package in ("vprsearch.study", "vprsearch.journal"):
        for mod, cls in _classes_under(package):
            stubs += [f"{mod}.{cls.name} (line {n})" for n in _raises_not_implemented(cls)]
            declared += [f"{mod}.{cls.name}.{a}" for a in _stub_annotations(cls)]
    assert not stubs, f"NotImplementedError placeholders: {stubs}"
    assert not declared, f"class-level attribute stubs: {declared}"
    # the checks see what they look for
    mixin = ast.parse("class M:\n    db: int\n    def f(self):\n        raise NotImplementedError\n").body[0]
    assert isinstance(mixin, ast.ClassDef)
    assert _raises_not_implemented(mixin) == [4] and _stub_annotations(mixin) == ["db"]


def test_study_and_journal_derive_from_object_alone_and_hold_their_parts() -> None:
    from vprsearch.journal import Journal
    from vprsearch.journal.fidelity import FidelityRecords
    from vprsearch.space.core import Space
    from vprsearch.study import Study
    from vprsearch.study.board import RunBoard
    from vprsearch.study.fidelity_loop import FidelityLoop
    from vprsearch.study.loop import PlainLoop

    assert Study.__bases__ == (object,) and Journal.__bases__ == (object,)
    assert RunBoard.__bases__ == (object,) and FidelityRecords.__bases__ == (object,)
    space = Space.from_dict(
        {"name": "s", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": 0, "high": 1}}}
    )
    study = Study(space, "random", budget=2, objective=lambda p: p["x"], plots=False)
    assert isinstance(study.loop, PlainLoop) and isinstance(study.board, RunBoard) and study.folder is None
    fid = Space.from_dict(
        {
            "name": "f",
            "objective": {"function": "sphere"},
            "params": {"x": {"type": "float", "low": 0, "high": 1}},
            "fidelity": {"scheduler": "asha", "min_epochs": 1, "max_epochs": 3},
        }
    )
    study = Study(fid, "random", budget=2, objective=lambda p, epochs: p["x"] * epochs, plots=False)
    assert isinstance(study.loop, FidelityLoop)
