"""Writing files that readers may open at any moment, and strict JSON (a leaf module).

* :func:`atomic_path` / :func:`atomic_write_text`: write beside the target, then
  ``os.replace``. A reader (or a driver killed half-way) sees the old file or the
  new one, never a part; the file gets the mode of any other file we create
  (0666 less the umask) rather than ``mkstemp``'s 0600. Only a regular file (or
  nothing) is replaced: a device (``/dev/full``, which a rename as root would turn
  into a regular file), a FIFO, a socket or a folder at the path is refused with
  :class:`NotAFileError` before anything is written (:func:`check_regular_target`).
* :func:`json_clean`: a strict-JSON copy of a value (NaN/inf -> None, numpy
  scalars and arrays -> Python, tuples -> lists, Path -> str); :func:`json_default`
  is the ``default=`` hook for ``json.dumps`` where no cleaning pass is wanted.
"""

from __future__ import annotations

import math
import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import VprsearchError

__all__ = ["NotAFileError", "atomic_path", "atomic_write_text", "check_regular_target", "json_clean", "json_default"]

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISSOCK, "a socket"),
)


class NotAFileError(ValueError, VprsearchError):
    """The path to write holds something other than a regular file (one-line message)."""


def check_regular_target(path: str | Path) -> None:
    """Raise :class:`NotAFileError` if ``path`` exists and is not a regular file.

    A symbolic link is judged by what it points to (a dangling one is a new file).
    """
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return
    except OSError:
        return  # unreadable: the write itself gives the error
    if stat.S_ISREG(mode):
        return
    kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
    raise NotAFileError(f"cannot write {path}: it is {kind}, not a regular file; give the path of a file to write")


def _umask() -> int:
    """The process umask (read by setting it and putting it back at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | Path, *, fsync: bool = True) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; on a clean exit it replaces ``path``.

    The folder is created if needed. ``fsync``: flush the new file to disk before
    the rename (so a crash cannot leave an empty file under the old name). On an
    exception the temporary file is removed and ``path`` is left as it was. A path
    that holds anything but a regular file raises :class:`NotAFileError` first.
    """
    path = Path(path)
    check_regular_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    tmp = Path(name)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        os.close(fd)
        yield tmp
        if fsync:
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: str | Path, text: str, *, fsync: bool = True) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_path`); return ``path``."""
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def json_clean(obj: Any, *, unknown: str = "raise") -> Any:
    """Strict-JSON copy of ``obj``: NaN/inf -> None, numpy values -> Python, Path -> str.

    Dict keys become strings, tuples lists. ``unknown``: what to do with any other
    type: ``"raise"`` (TypeError) or ``"keep"`` (left as it is). The exact built-in
    types are dispatched first (a leaderboard holds hundreds of thousands of them);
    subclasses and everything else take the general path.
    """
    t = type(obj)
    if t is str or t is bool or obj is None:
        return obj
    if t is float:
        return obj if math.isfinite(obj) else None
    if t is int:
        return obj
    if t is dict:
        return {(k if type(k) is str else str(k)): json_clean(v, unknown=unknown) for k, v in obj.items()}
    if t is list:
        return [json_clean(v, unknown=unknown) for v in obj]
    return _json_clean_other(obj, unknown)


def _json_clean_other(obj: Any, unknown: str) -> Any:
    """:func:`json_clean` for subclasses of the built-in types and everything else."""
    if isinstance(obj, dict):
        return {str(k): json_clean(v, unknown=unknown) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_clean(v, unknown=unknown) for v in obj]
    if isinstance(obj, bool) or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    tolist = getattr(obj, "tolist", None)  # numpy scalar or array, without importing numpy
    if callable(tolist):
        return json_clean(tolist(), unknown=unknown)
    if unknown == "keep":
        return obj
    raise TypeError(
        f"value {obj!r} of type {type(obj).__name__} is not JSON: allowed are "
        f"dict, list, str, int, float, bool, None (and numpy values)"
    )


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)``: numpy values (and tensors) as Python values."""
    if hasattr(o, "tolist"):
        return o.tolist()
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
