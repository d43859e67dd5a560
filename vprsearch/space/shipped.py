"""The search spaces, replay tables and surrogates that ship with vprsearch, found by name.

The files live in the repository's ``search_spaces/`` folder (``forestsnet.yaml``,
``capsnet.yaml``, the ablation grids, ``functions/*.yaml``, ``tables/*.json``,
``surrogates/*.json``). The
package reaches them as ``vprsearch/search_spaces``: in a source checkout (and an
editable install) that is a symbolic link to ``../search_spaces``; in a wheel it is a
folder of real files, since setuptools copies what the link points at
(``[tool.setuptools.package-data]`` in ``pyproject.toml``). So the repository's paths
(``search_spaces/forestsnet.yaml``) keep working, and an installed package has the same
files.

A *shipped name* is a file's path below that folder without its suffix:
``forestsnet``, ``functions/sphere``, ``nordland_grid`` (a table), ``nordland_surrogate``
(a surrogate benchmark, ``vprsearch replay --surrogate NAME``). Resolution, used by
:func:`vprsearch.space.file.read_space_file` (so by ``Space.from_yaml`` and
``vprsearch run --space``): an existing file always wins; otherwise the name, with or
without ``.yaml`` and with or without a leading ``search_spaces/``, is looked up among
the shipped spaces. A leaf module: it imports nothing from vprsearch.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "SHIPPED_DIR",
    "shipped_label",
    "shipped_spaces",
    "shipped_surrogates",
    "shipped_tables",
    "space_path",
    "surrogate_path",
    "table_path",
]

#: The folder of the shipped files, inside the package.
SHIPPED_DIR = Path(__file__).resolve().parent.parent / "search_spaces"
_PREFIX = "search_spaces/"


def _files(pattern: str, root: Path) -> dict[str, Path]:
    """``{name: path}`` of the files matching ``pattern`` below ``root``, the name being
    the path relative to ``root`` without its suffix, ``/``-separated, sorted."""
    if not root.is_dir():
        return {}
    found = {p.relative_to(root).with_suffix("").as_posix(): p for p in root.glob(pattern) if p.is_file()}
    return dict(sorted(found.items()))


def shipped_spaces() -> dict[str, Path]:
    """Every shipped search space: ``{"capsnet": .../capsnet.yaml, "functions/ackley": ...}``."""
    return {**_files("*.yaml", SHIPPED_DIR), **_files("functions/*.yaml", SHIPPED_DIR)}


def shipped_tables() -> dict[str, Path]:
    """Every shipped replay table (``tables/*.json``) by its bare name: ``{"forestsnet_grid": ...}``."""
    return _files("*.json", SHIPPED_DIR / "tables")


def shipped_surrogates() -> dict[str, Path]:
    """Every shipped surrogate benchmark (``surrogates/*.json``) by its bare name."""
    return _files("*.json", SHIPPED_DIR / "surrogates")


def _bare(name: str, suffix: str) -> str:
    """``search_spaces/forestsnet.yaml`` -> ``forestsnet`` (the prefix and the suffix off)."""
    name = name.replace("\\", "/")
    if name.startswith(_PREFIX):
        name = name[len(_PREFIX) :]
    return name[: -len(suffix)] if name.endswith(suffix) else name


def space_path(name: str | Path) -> Path:
    """The space file that ``name`` means: ``name`` itself when it is a file, else the
    shipped space of that name (``forestsnet``, ``forestsnet.yaml``,
    ``search_spaces/forestsnet.yaml`` from any folder), else ``Path(name)`` unchanged,
    so that the reader reports the missing file as it always has."""
    path = Path(name)
    if path.is_file():
        return path
    return shipped_spaces().get(_bare(str(name), ".yaml"), path)


def _shipped_json(name: str | Path, folder: str, found: dict[str, Path]) -> Path | None:
    bare = _bare(str(name), ".json")
    if bare.startswith(folder + "/"):
        bare = bare[len(folder) + 1 :]
    return found.get(bare)


def table_path(name: str | Path) -> Path | None:
    """The shipped table that ``name`` means (``nordland_grid``, ``nordland_grid.json``,
    ``search_spaces/tables/nordland_grid.json``), or None when there is none."""
    return _shipped_json(name, "tables", shipped_tables())


def surrogate_path(name: str | Path) -> Path:
    """The surrogate file that ``name`` means: ``name`` itself when it is a file, else the
    shipped surrogate of that name (``nordland_surrogate``, with or without ``.json`` or
    ``search_spaces/surrogates/``), else ``Path(name)`` unchanged (the reader reports it)."""
    path = Path(name)
    if path.is_file():
        return path
    return _shipped_json(name, "surrogates", shipped_surrogates()) or path


def shipped_label(path: str | Path) -> str:
    """How a report names a file: ``shipped:NAME`` for a shipped file (``NAME`` its path
    below the shipped folder without suffix, e.g. ``shipped:surrogates/nordland_surrogate``),
    the same on every machine and install; any other path as given."""
    try:
        rel = Path(path).resolve().relative_to(SHIPPED_DIR.resolve())
    except ValueError:
        return str(path)
    return "shipped:" + rel.with_suffix("").as_posix()
