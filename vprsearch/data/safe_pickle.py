"""Read ``.npy`` files whose object arrays are pickles, without running untrusted code.

VPR-Bench ships its ground truth (``ground_truth_new.npy``) as an object array, which
numpy stores as a pickle after the ``.npy`` header. ``np.load(..., allow_pickle=True)``
would execute whatever callable the pickle names (``os.system``, ``eval``, ...). Here the
pickle is read with a ``pickle.Unpickler`` whose ``find_class`` admits only the globals
that numpy arrays of ints and lists need; anything else is refused with an
``UnsafePickleError`` that names the file and the global.
"""

from __future__ import annotations

import os
import pickle

import numpy as np

from ..errors import VprsearchError

try:  # numpy >= 2 keeps the implementation in numpy._core; numpy 1.x in numpy.core
    from numpy._core import multiarray as _multiarray
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray  # type: ignore[no-redef]

# (module, name) -> object; both numpy 1.x and 2.x spellings map to the live objects, so
# importing the deprecated ``numpy.core`` alias is never needed.
_ALLOWED: dict[tuple[str, str], object] = {}
for _mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
    _ALLOWED[(_mod, "_reconstruct")] = _multiarray._reconstruct
    _ALLOWED[(_mod, "scalar")] = _multiarray.scalar
_ALLOWED[("numpy", "ndarray")] = np.ndarray
_ALLOWED[("numpy", "dtype")] = np.dtype


class UnsafePickleError(pickle.UnpicklingError, VprsearchError):
    """A pickle asked for a global outside the allowed list (or was malformed)."""


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only numpy's array reconstruction globals."""

    def __init__(self, file, source: str = "<pickle>") -> None:
        super().__init__(file)
        self.source = source

    def find_class(self, module: str, name: str):  # noqa: D401 - pickle API
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            allowed = sorted({f"{m}.{n}" for m, n in _ALLOWED})
            raise UnsafePickleError(
                f"{self.source}: refused to load global {module}.{name} from a pickle "
                f"(only numpy arrays, lists and integers are allowed: {allowed})"
            ) from None


def load_npy(path: str | os.PathLike) -> np.ndarray:
    """Load an ``.npy`` file; object arrays are unpickled with ``RestrictedUnpickler``.

    Raises ``UnsafePickleError`` (naming ``path``) for a pickle that needs anything but
    numpy arrays, lists and ints, and ``ValueError`` for a file that is not ``.npy``.
    """
    path = os.fspath(path)
    with open(path, "rb") as f:
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            else:
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        except ValueError as e:
            raise ValueError(f"{path}: not a .npy file ({e})") from e
        if not dtype.hasobject:
            f.seek(0)
            return np.load(f, allow_pickle=False)
        try:
            arr = RestrictedUnpickler(f, source=path).load()
        except UnsafePickleError:
            raise
        except Exception as e:  # truncated or corrupt pickle stream
            raise UnsafePickleError(f"{path}: cannot read the pickled object array ({type(e).__name__}: {e})") from e
    if not isinstance(arr, np.ndarray) or arr.shape != tuple(shape):
        raise UnsafePickleError(
            f"{path}: the pickle does not hold the array of shape {tuple(shape)} its header declares"
        )
    return arr
