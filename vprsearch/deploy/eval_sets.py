"""A whole data folder as one retrieval problem, for ``vprsearch evaluate``.

``load_eval_set`` reads every frame of a folder (split fractions (0, 0, 1), no gap) into
database, queries and positives. The command line's ``--queries`` / ``--database`` /
``--tolerance`` mean different reader options in each format; ``EVAL_OPTIONS`` maps them,
one small function per format. A format registered in ``vprsearch.data.formats.readers`` without
an entry there gets the generic mapping (``_generic_options``: ``--queries`` and
``--database`` to the reader's ``queries_dir`` / ``database_dir`` options when it has
them), so it needs no branch here.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..data.formats.base import DataError
from ..data.formats.readers import READERS
from ..data.loader import FORMAT_OPTIONS, load_data
from ..data.sets import EvalSet
from .model import DeployError

DATA_FORMATS = ("synthetic", *READERS)  # synthetic, sequence, vprbench, utm, places
WHOLE = (0.0, 0.0, 1.0)  # split fractions: every frame in the "test" section


def _queries_list(queries: str | Sequence[str] | None) -> list[str] | None:
    if queries is None:
        return None
    if isinstance(queries, str):
        items = [q.strip() for q in queries.split(",") if q.strip()]
    else:
        items = [str(q) for q in queries]
    if not items:
        raise DeployError(f"queries names no condition / folder: {queries!r}")
    return items


def _sequence_conditions(root: Path, database: str | None, queries: list[str] | None) -> tuple[str, list[str]]:
    """Defaults: database "summer" if present, else the first condition folder in name
    order; queries "winter" if present (and database is the default), else every other folder."""
    if not root.is_dir():
        raise DeployError(f"data folder not found: {root}")
    folders = sorted(p.name for p in root.iterdir() if p.is_dir())
    if database is None:
        if "summer" in folders:
            database = "summer"
        elif folders:
            database = folders[0]
        else:
            raise DeployError(f"{root} has no condition folders (sequence format: <path>/<condition>/<frames>)")
    if queries is None:
        if "winter" in folders and database != "winter":
            queries = ["winter"]
        else:
            queries = [f for f in folders if f != database]
        if not queries:
            raise DeployError(f"{root}: no query condition folder besides the database {database!r} (found {folders})")
    return database, queries


@dataclass(frozen=True)
class EvalRequest:
    """What the command line asked of a folder: ``--queries`` (as given and as a list),
    ``--database``, ``--tolerance``, the seed; a format's entry in ``EVAL_OPTIONS`` turns
    it into the reader's keyword arguments."""

    root: Path
    data_format: str
    queries: str | Sequence[str] | None
    qlist: list[str] | None
    database: str | None
    tolerance: float | None
    seed: int

    def refuse(self, name: str, value: Any) -> None:
        if value is not None:
            raise DeployError(f"{name} does not apply to the {self.data_format!r} format (got {value!r})")


def _sequence_options(r: EvalRequest) -> dict[str, Any]:
    db, qs = _sequence_conditions(r.root, r.database, r.qlist)
    kwargs: dict[str, Any] = {"database": db, "queries": qs, "gap": 0}
    if r.tolerance is not None:
        if float(r.tolerance) != int(r.tolerance) or int(r.tolerance) < 0:
            raise DeployError(f"sequence tolerance must be an integer >= 0 (frames), got {r.tolerance!r}")
        kwargs["tolerance"] = int(r.tolerance)
    return kwargs


def _vprbench_options(r: EvalRequest) -> dict[str, Any]:
    r.refuse("tolerance", r.tolerance)
    kwargs: dict[str, Any] = {}
    if r.qlist is not None:
        if len(r.qlist) != 1:
            raise DeployError(f"vprbench takes one query folder, got {r.qlist}")
        kwargs["query_dir"] = r.qlist[0]
    if r.database is not None:
        kwargs["ref_dir"] = r.database
    return kwargs


def _folder_pair_options(r: EvalRequest) -> dict[str, Any]:
    """``--queries`` / ``--database`` as the reader's ``queries_dir`` / ``database_dir``."""
    kwargs: dict[str, Any] = {}
    if r.qlist is not None:
        if len(r.qlist) != 1:
            raise DeployError(f"{r.data_format} takes one queries folder, got {r.qlist}")
        kwargs["queries_dir"] = r.qlist[0]
    if r.database is not None:
        kwargs["database_dir"] = r.database
    return kwargs


def _utm_options(r: EvalRequest) -> dict[str, Any]:
    kwargs = _folder_pair_options(r)
    if r.tolerance is not None:
        if not (float(r.tolerance) > 0):
            raise DeployError(f"utm tolerance is a radius in metres > 0, got {r.tolerance!r}")
        kwargs["radius"] = float(r.tolerance)
    return kwargs


def _places_options(r: EvalRequest) -> dict[str, Any]:
    r.refuse("tolerance", r.tolerance)
    r.refuse("queries", r.queries)
    kwargs: dict[str, Any] = {} if r.database is None else {"database": r.database}
    return {**kwargs, "seed": r.seed}


def _generic_options(r: EvalRequest) -> dict[str, Any]:
    """A format with no entry in ``EVAL_OPTIONS``: ``--queries`` / ``--database`` go to
    its ``queries_dir`` / ``database_dir`` options (refused when it has none), the seed
    when its reader takes one; ``--tolerance`` is refused."""
    r.refuse("tolerance", r.tolerance)
    takes = FORMAT_OPTIONS.get(r.data_format, set())
    if "queries_dir" not in takes:
        r.refuse("queries", r.queries)
    if "database_dir" not in takes:
        r.refuse("database", r.database)
    kwargs = _folder_pair_options(r)
    if "seed" in inspect.signature(READERS[r.data_format]).parameters:
        kwargs["seed"] = r.seed
    return kwargs


# the reader's keyword arguments for --queries / --database / --tolerance, per format
EVAL_OPTIONS: dict[str, Callable[[EvalRequest], dict[str, Any]]] = {
    "sequence": _sequence_options,
    "vprbench": _vprbench_options,
    "utm": _utm_options,
    "places": _places_options,
}


def _check_data_options(data_format: str, opts: dict) -> None:
    formats = ("synthetic", *READERS)  # read now: a format registered after import counts
    if data_format not in formats:
        raise DeployError(f"data format {data_format!r} is not one of {list(formats)}")
    allowed = FORMAT_OPTIONS.get(data_format, set()) - {"split"}
    bad = sorted(set(opts) - allowed)
    if bad:
        raise DeployError(f"data option(s) {bad} do not apply to {data_format!r}; allowed: {sorted(allowed)}")


def _synthetic_set(
    opts: dict, size: tuple[int, int], database: str | None, qlist: list[str] | None, tolerance: float | None, seed: int
) -> tuple[EvalSet, dict]:
    if tolerance is not None:
        raise DeployError(f"tolerance does not apply to the 'synthetic' format (got {tolerance!r})")
    if database is not None:
        opts["database"] = database
    if qlist is not None:
        opts["queries"] = qlist
    data = load_data({"dataset": "synthetic", **opts}, size, seed=seed)
    return data.test, {**data.info, "split": "test", "fingerprint": data.fingerprint}


def _data_root(data_path: str | os.PathLike | None, data_format: str) -> Path:
    if data_path is None or str(data_path) == "":
        raise DeployError(f"the {data_format!r} format needs a data folder")
    root = Path(data_path)
    if not root.is_dir():
        raise DeployError(f"data folder not found: {root}")
    return root


def load_eval_set(
    data_path: str | os.PathLike | None,
    data_format: str,
    image_size: Sequence[int],
    queries: str | Sequence[str] | None = None,
    database: str | None = None,
    tolerance: float | None = None,
    seed: int = 0,
    data_options: dict | None = None,
) -> tuple[EvalSet, dict]:
    """The WHOLE folder as one retrieval problem (database, queries, positives) and info.

    The folder readers are called with split fractions (0, 0, 1) so every frame lands in
    the test section (``sequence``: ``gap = 0``, no frame is left out at a section edge).
    ``synthetic`` is the embedded set's test split (``load_data``), ``data_path`` unused.
    ``queries`` / ``database`` mean: sequence and synthetic: condition names (queries
    comma-separated); vprbench: the query / ref folder names; utm: the queries / database
    folder names; places: ``database`` is the name part marking database images; a format
    without an ``EVAL_OPTIONS`` entry: its ``queries_dir`` / ``database_dir``.
    ``tolerance``: sequence: +-frames (default 2); utm: radius in metres (default 25).
    ``data_options``: further reader options (``loader.FORMAT_OPTIONS``; not ``split``).
    """
    opts = dict(data_options or {})
    _check_data_options(data_format, opts)
    qlist = _queries_list(queries)
    size = (int(image_size[0]), int(image_size[1]))
    try:
        if data_format == "synthetic":
            return _synthetic_set(opts, size, database, qlist, tolerance, seed)
        root = _data_root(data_path, data_format)
        request = EvalRequest(root, data_format, queries, qlist, database, tolerance, seed)
        mapped = EVAL_OPTIONS.get(data_format, _generic_options)(request)
        out = READERS[data_format](root, size, **{"split": WHOLE, **opts, **mapped})
    except DataError as e:
        raise DeployError(str(e)) from None
    e = out.test
    to_t = lambda a: torch.from_numpy(np.ascontiguousarray(a.transpose(0, 3, 1, 2)))  # [N,H,W,3] -> [N,3,H,W]
    ev = EvalSet(to_t(e.database), to_t(e.queries), e.positives, e.database_names, e.query_names, e.query_conditions)
    if len(ev.database) == 0 or len(ev.queries) == 0:
        raise DeployError(
            f"{root}: no database images or no queries with a positive "
            f"(database {len(ev.database)}, queries {len(ev.queries)})"
        )
    return ev, {**out.info, "split": "whole folder", "source": str(root)}
