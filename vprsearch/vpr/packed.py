"""The bit-packed, pickle-free model file of a deployed descriptor model.

Packed file, format version 2 (little-endian)::

    bytes 0..7    magic b"VPRSPACK"
    bytes 8..11   uint32 format version
    bytes 12..15  uint32 J = length of the JSON header (at most MAX_HEADER_BYTES)
    J bytes       JSON: {"metadata": {...}, "tensors": [{"name", "kind", "bits",
                  "shape", "offset", "nbytes"}], "data_nbytes", "crc32"}
    zero padding to a multiple of 8, then the data section; tensor offsets are
    relative to its start. kind "f32": float32 values; kind "codes": the k-bit
    codes of a binarized weight, k bits each, most significant first, packed
    with np.packbits (k = 1: the sign bits, 1 = +1).
    last 4 bytes  uint32 CRC32 (zlib) of every byte before them.

The trailing CRC covers the prefix, the header and the data, so an edited header
(say the descriptor code ``bits`` -> ``sign``) is detected; the header's own
``crc32`` covers the data section only (tools compare weights by it). Version 1
files (no trailer; only the data CRC) are still read.

The header is untrusted input, validated before anything is allocated
(``validate_header``): required keys and types; every tensor's ``nbytes`` equal to
what its kind, bits and shape need, inside the data section, not overlapping;
``metadata.model`` / ``metadata.config`` present and the config's sizes within
``CONFIG_BOUNDS`` (image sides within ``MAX_IMAGE_SIDE``). ``load_packed`` then
builds the model on the meta device (no memory) and refuses a config whose
parameters could not fit in the data section even at 1 bit each, before the real
build. Every failure is one :class:`PackedFileError` line naming the file and the key.

The file size is the computed size plus the header, the trailer and at most one
byte of padding per code tensor.

What is stored, and at which precision: :mod:`vprsearch.vpr.stored` (the same tensors
:func:`vprsearch.vpr.size.model_size` counts).
"""

from __future__ import annotations

import itertools
import json
import math
import struct
import zlib
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import VprsearchError
from .layers import BinaryConv2d, FoldedBatchNorm2d
from .stored import _BN_TYPES, _entries, _is_classifier

__all__ = [
    "save_packed",
    "load_packed",
    "read_packed_header",
    "PackedFileError",
    "MAGIC",
    "FORMAT_VERSION",
    "validate_header",
    "CONFIG_BOUNDS",
    "MAX_IMAGE_SIDE",
    "MAX_HEADER_BYTES",
]

MAGIC = b"VPRSPACK"
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)
_PREFIX = struct.Struct("<8sII")  # magic, version, JSON length
_TRAILER = struct.Struct("<I")  # version >= 2: CRC32 of every byte before it
MAX_HEADER_BYTES = 16 * 2**20  # a real header is a few KiB; bounds json.loads
MAX_TENSORS = 100_000
MAX_NDIM = 8
MAX_NAME_CHARS = 1024
MAX_DATA_BYTES = 2**40  # 1 TiB: far above any model this package builds
MAX_IMAGE_SIDE = 2048
# Inclusive bounds of the integer sizes in metadata["config"] (both models' keys).
# Generous for real models, small enough that no single key can ask for an
# absurd allocation; the meta-device parameter count in load_packed covers the rest.
CONFIG_BOUNDS: dict[str, tuple[int, int]] = {
    "width": (1, 4096),
    "depth": (1, 200),
    "descriptor_dim": (1, 65536),
    "mixer_layers": (0, 64),
    "out_rows": (1, 1024),
    "out_stage": (1, 8),
    "weight_bits": (1, 32),
    "activation_bits": (1, 32),
    "capsule_dim": (1, 4096),
    "primary_dim": (1, 4096),
    "primary_types": (1, 4096),
    "primary_grid": (1, 512),
    "routing_iters": (1, 100),
    "downsample": (0, 16),
}
_KINDS = ("f32", "codes")


class PackedFileError(ValueError, VprsearchError):
    """A packed model file that cannot be read (names the file)."""


def _pack_codes(codes: np.ndarray, bits: int) -> bytes:
    """uint8 codes (< 2^bits) -> k bits each, MSB first, np.packbits."""
    flat = codes.reshape(-1, 1).astype(np.uint8)  # [n, 1]
    bitmat = np.unpackbits(flat, axis=1)[:, 8 - bits :]  # [n, k]
    return np.packbits(bitmat.reshape(-1)).tobytes()


def _unpack_codes(buf: bytes, n: int, bits: int) -> np.ndarray:
    bitmat = np.unpackbits(np.frombuffer(buf, np.uint8), count=n * bits).reshape(n, bits)  # [n, k]
    full = np.zeros((n, 8), np.uint8)
    full[:, 8 - bits :] = bitmat
    return np.packbits(full, axis=1).reshape(-1)  # [n]


def _spec(model: nn.Module, metadata: dict[str, Any]) -> dict[str, Any]:
    meta = dict(metadata)
    spec = getattr(model, "vprsearch_spec", None) or {}
    for key in ("model", "config"):
        if key not in meta:
            if key not in spec:
                raise ValueError(
                    f"save_packed: metadata needs {key!r} (the build_model name and config), "
                    "or build the model with build_model"
                )
            meta[key] = spec[key]
    return meta


def save_packed(model: nn.Module, path: str | Path, metadata: dict[str, Any] | None = None) -> int:
    """Write the deployed model to ``path`` (format above); returns the bytes written.

    ``metadata`` must hold JSON-serialisable values; "model" and "config" (for
    ``load_packed``) are taken from ``model.vprsearch_spec`` when absent. The header
    is checked with ``validate_header`` first, so no file is written that
    ``load_packed`` would refuse (e.g. a config beyond ``CONFIG_BOUNDS``).
    """
    meta = _spec(model, metadata or {})
    tensors, chunks, offset = [], [], 0
    for e in _entries(model):
        if e.kind == "codes":
            raw = _pack_codes(e.value.cpu().numpy(), e.bits)
        else:
            raw = e.value.to(torch.float32).cpu().contiguous().numpy().astype("<f4").tobytes()
        tensors.append(
            {
                "name": e.name,
                "kind": e.kind,
                "bits": e.bits,
                "shape": list(e.value.shape),
                "offset": offset,
                "nbytes": len(raw),
            }
        )
        chunks.append(raw)
        offset += len(raw)
    data = b"".join(chunks)
    try:
        header = json.dumps(
            {"metadata": meta, "tensors": tensors, "data_nbytes": len(data), "crc32": zlib.crc32(data)}
        ).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"save_packed: metadata must be JSON-serialisable ({exc})") from None
    validate_header(json.loads(header), path, len(data))
    pad = -(_PREFIX.size + len(header)) % 8
    body = _PREFIX.pack(MAGIC, FORMAT_VERSION, len(header)) + header + b"\0" * pad + data
    blob = body + _TRAILER.pack(zlib.crc32(body))
    Path(path).write_bytes(blob)
    return len(blob)


# ------------------------------------------------------------ header validation
def _fail(path: str | Path, msg: str) -> NoReturn:
    raise PackedFileError(f"{path}: {msg}")


def _clip(text: str, limit: int) -> str:
    """``text`` on one line, at most ``limit`` characters (a hostile header may hold a huge value)."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _show(value: Any, limit: int = 60) -> str:
    """A short repr for one-line messages."""
    return _clip(repr(value), limit)


def _bounded_int(path: str | Path, key: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        _fail(path, f"header {key} = {_show(value)} is out of bounds (an integer in [{lo}, {hi}])")
    return value


def _image_size(path: str | Path, key: str, value: Any) -> None:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        _fail(path, f"header {key} = {_show(value)} must be [H, W]")
    for side in value:
        if isinstance(side, bool) or not isinstance(side, int) or not 1 <= side <= MAX_IMAGE_SIDE:
            _fail(
                path, f"header {key} = {_show(value)} is out of bounds (each side an integer in [1, {MAX_IMAGE_SIDE}])"
            )


def _validate_metadata(path: str | Path, meta: Any) -> None:
    if not isinstance(meta, dict):
        _fail(path, f"header metadata must be an object, got {type(meta).__name__}")
    for key, kind in (("model", str), ("config", dict)):
        if key not in meta:
            _fail(path, f"header metadata has no {key!r} (the model name and config to rebuild it)")
        if not isinstance(meta[key], kind):
            _fail(
                path,
                f"header metadata.{key} must be a{'n object' if kind is dict else ' string'}, "
                f"got {type(meta[key]).__name__}",
            )
    if "image_size" in meta:
        _image_size(path, "metadata.image_size", meta["image_size"])
    config = meta["config"]
    for key, (lo, hi) in CONFIG_BOUNDS.items():
        if key in config:
            _bounded_int(path, f"metadata.config.{key}", config[key], lo, hi)
    if "image_size" in config:
        _image_size(path, "metadata.config.image_size", config["image_size"])


def _tensor_nbytes(kind: str, bits: int, numel: int) -> int:
    return 4 * numel if kind == "f32" else -(-numel * bits // 8)


def _validate_tensors(path: str | Path, tensors: Any, data_nbytes: int) -> None:
    if not isinstance(tensors, list):
        _fail(path, f"header tensors must be a list, got {type(tensors).__name__}")
    if len(tensors) > MAX_TENSORS:
        _fail(path, f"header tensors lists {len(tensors)} tensors (at most {MAX_TENSORS})")
    names: set[str] = set()
    spans: list[tuple[int, int, str]] = []
    for i, t in enumerate(tensors):
        where = f"tensors[{i}]"
        if not isinstance(t, dict):
            _fail(path, f"header {where} must be an object, got {type(t).__name__}")
        missing = [k for k in ("name", "kind", "bits", "shape", "offset", "nbytes") if k not in t]
        if missing:
            _fail(path, f"header {where} has no {missing[0]!r}")
        name = t["name"]
        if not isinstance(name, str) or not 0 < len(name) <= MAX_NAME_CHARS:
            _fail(path, f"header {where}.name = {_show(name)} must be a non-empty string")
        if name in names:
            _fail(path, f"header {where}.name {_show(name)} is repeated")
        names.add(name)
        where = f"tensor {_show(name)}"
        if t["kind"] not in _KINDS:
            _fail(path, f"header {where} kind = {_show(t['kind'])} is not one of {list(_KINDS)}")
        bits = _bounded_int(path, f"{where} bits", t["bits"], *((32, 32) if t["kind"] == "f32" else (1, 8)))
        shape = t["shape"]
        if not isinstance(shape, list) or len(shape) > MAX_NDIM:
            _fail(path, f"header {where} shape = {_show(shape)} must be a list of at most {MAX_NDIM} sizes")
        for d in shape:
            _bounded_int(path, f"{where} shape", d, 0, 8 * MAX_DATA_BYTES)
        numel = math.prod(shape)  # Python ints: no overflow
        offset = _bounded_int(path, f"{where} offset", t["offset"], 0, data_nbytes)
        nbytes = _bounded_int(path, f"{where} nbytes", t["nbytes"], 0, data_nbytes - offset)
        need = _tensor_nbytes(t["kind"], bits, numel)
        if nbytes != need:
            _fail(path, f"header {where} nbytes = {nbytes}, but {t['kind']}/{bits} bit {shape} needs {need}")
        spans.append((offset, offset + nbytes, name))
    spans.sort()
    for (_, end, a), (start, _, b) in itertools.pairwise(spans):
        if start < end:
            _fail(path, f"header tensors {_show(a)} and {_show(b)} overlap in the data section")


def validate_header(header: Any, path: str | Path = "<header>", data_nbytes: int | None = None) -> None:
    """Check a parsed packed-file header against the schema (module docstring).

    ``data_nbytes``: the actual size of the data section (default: the header's own
    ``data_nbytes``). Raises :class:`PackedFileError` naming ``path`` and the key.
    Nothing is allocated from the header's sizes: this is what makes it safe to
    call on untrusted files.
    """
    if not isinstance(header, dict):
        _fail(path, f"header must be a JSON object, got {type(header).__name__}")
    for key in ("metadata", "tensors", "data_nbytes", "crc32"):
        if key not in header:
            _fail(path, f"header has no {key!r} key (required: metadata, tensors, data_nbytes, crc32)")
    declared = _bounded_int(path, "data_nbytes", header["data_nbytes"], 0, MAX_DATA_BYTES)
    _bounded_int(path, "crc32", header["crc32"], 0, 2**32 - 1)
    if data_nbytes is not None and data_nbytes != declared:
        _fail(path, f"header data_nbytes = {declared} but the data section holds {data_nbytes} bytes")
    _validate_metadata(path, header["metadata"])
    _validate_tensors(path, header["tensors"], declared)


# ------------------------------------------------------------------- reading
def _read(path: Path) -> tuple[dict[str, Any], bytes]:
    """(validated header, data section) of a packed file; every failure a PackedFileError.

    Order: sizes from the prefix, the JSON header (bounded length), the file length
    the header implies (truncated / trailing bytes), the CRCs, then the schema; a
    file edited without fixing the CRC fails as corrupt, a crafted one with a valid
    CRC fails on the schema.
    """
    try:
        if not path.is_file():
            _fail(path, "not a regular file (a packed model is a .vprs file)")
        blob = path.read_bytes()
    except OSError as exc:
        raise PackedFileError(f"{path}: cannot read packed model ({exc.strerror or exc})") from None
    if len(blob) < _PREFIX.size:
        _fail(path, f"truncated packed model ({len(blob)} bytes, no header)")
    magic, version, jlen = _PREFIX.unpack_from(blob)
    if magic != MAGIC:
        _fail(path, f"not a vprsearch packed model (magic {magic!r}, expected {MAGIC!r})")
    if version > FORMAT_VERSION:
        _fail(path, f"packed format version {version} is newer than this vprsearch reads ({FORMAT_VERSION})")
    if version not in READ_VERSIONS:
        _fail(path, f"packed format version {version} is unknown (this vprsearch reads {list(READ_VERSIONS)})")
    if jlen > MAX_HEADER_BYTES:
        _fail(path, f"header length {jlen} bytes is over the {MAX_HEADER_BYTES} byte limit")
    start = _PREFIX.size + jlen
    if len(blob) < start:
        _fail(path, f"truncated packed model (header cut at {len(blob)} of {start} bytes)")
    try:
        header = json.loads(blob[_PREFIX.size : start])
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
        _fail(path, f"corrupt packed model header (not JSON: {_clip(str(exc), 80)})")
    if not isinstance(header, dict):
        _fail(path, f"corrupt packed model header (a JSON {type(header).__name__}, expected an object)")
    if "data_nbytes" not in header:
        _fail(path, "header has no 'data_nbytes' key (required: metadata, tensors, data_nbytes, crc32)")
    nbytes = _bounded_int(path, "data_nbytes", header["data_nbytes"], 0, MAX_DATA_BYTES)
    data_start = start + (-start % 8)
    trailer = _TRAILER.size if version >= 2 else 0
    end = data_start + nbytes
    if len(blob) < end + trailer:
        got = max(0, len(blob) - trailer - data_start)
        _fail(path, f"truncated packed model (data {got} of {nbytes} bytes)")
    if len(blob) > end + trailer:
        _fail(
            path, f"corrupt packed model (data size mismatch: {len(blob) - end - trailer} bytes after the data section)"
        )
    if trailer and zlib.crc32(blob[:end]) != _TRAILER.unpack_from(blob, end)[0]:
        _fail(path, "corrupt packed model (CRC32 mismatch: the header or the data was changed)")
    data = blob[data_start:end]
    if header.get("crc32") != zlib.crc32(data):
        _fail(path, "corrupt packed model (data CRC32 mismatch)")
    validate_header(header, path, len(data))
    header["format_version"] = version
    return header, data


def read_packed_header(path: str | Path) -> dict[str, Any]:
    """The validated JSON header of a packed file, plus "format_version" and "header_nbytes"
    (the bytes that are not the data section: prefix, JSON, padding, CRC trailer)."""
    path = Path(path)
    header, data = _read(path)
    header["header_nbytes"] = path.stat().st_size - len(data)
    return header


def _rebuild(path: Path, meta: dict[str, Any], data_nbytes: int) -> nn.Module:
    """The model ``meta`` describes, built only after a meta-device dry run shows it fits.

    The bounds on single config keys still allow combinations (width 4096 x depth 50
    x image 2048) that would need hundreds of GB; on the meta device the build
    allocates nothing, and a model whose parameters could not be stored in the data
    section even at 1 bit each is refused before the real build. Any failure to
    build from the metadata is the file's fault, hence the broad except.
    """
    from .build import build_model

    name, config = meta["model"], meta["config"]
    try:
        with torch.device("meta"):
            probe = build_model(name, config, num_places=None)
        n_params = sum(p.numel() for p in probe.parameters())
        del probe
        if n_params > 8 * data_nbytes:
            _fail(
                path,
                f"header metadata.config describes a {name} of {n_params:,} parameters, "
                f"more than the {data_nbytes:,}-byte data section can hold",
            )
        return build_model(name, config, num_places=None)
    except PackedFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - see docstring
        _fail(path, f"cannot rebuild the model from its metadata ({_clip(str(exc), 200)})")


def load_packed(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the model saved by ``save_packed`` (eval mode, inference only) and its metadata."""
    path = Path(path)
    header, data = _read(path)
    meta = header["metadata"]
    model = _rebuild(path, meta, len(data))
    stored = {t["name"]: t for t in header["tensors"]}
    expected = {e.name: e for e in _entries(model)}
    if set(stored) != set(expected):
        missing, extra = sorted(set(expected) - set(stored)), sorted(set(stored) - set(expected))
        raise PackedFileError(f"{path}: tensors do not match the model (missing {missing[:5]}, extra {extra[:5]})")
    values: dict[str, Tensor] = {}
    for name, t in stored.items():
        e, shape = expected[name], tuple(t["shape"])
        if (t["kind"], t["bits"], shape) != (e.kind, e.bits, tuple(e.value.shape)):
            raise PackedFileError(
                f"{path}: tensor {name} is {t['kind']}/{t['bits']} bit {shape}, "
                f"model needs {e.kind}/{e.bits} bit {tuple(e.value.shape)}"
            )
        raw = data[t["offset"] : t["offset"] + t["nbytes"]]
        n = int(np.prod(shape, dtype=np.int64))
        arr = _unpack_codes(raw, n, t["bits"]) if t["kind"] == "codes" else np.frombuffer(raw, "<f4", count=n)
        values[name] = torch.from_numpy(arr.reshape(shape).copy())
    _assign(model, values)
    return model.eval(), meta


def _assign(model: nn.Module, values: dict[str, Tensor]) -> None:
    with torch.no_grad():
        for mname, m in model.named_modules():
            pre = f"{mname}." if mname else ""
            if isinstance(m, BinaryConv2d):
                if m.is_binary:
                    m.load_codes(values[pre + "weight"], values.get(pre + "weight_scale"))
                else:
                    m.weight.copy_(values[pre + "weight"])
            elif isinstance(m, FoldedBatchNorm2d):
                m.load_folded(values[pre + "folded_a"], values[pre + "folded_b"])
            elif isinstance(m, _BN_TYPES):
                # plain BatchNorm: y = (x - 0) / sqrt(1 + 0) * a + b
                m.weight.copy_(values[pre + "folded_a"])
                m.bias.copy_(values[pre + "folded_b"])
                m.running_mean.zero_()
                m.running_var.fill_(1.0)
                m.eps = 0.0
            elif not _is_classifier(mname):
                for pname, p in list(m.named_parameters(recurse=False)) + list(m.named_buffers(recurse=False)):
                    if pre + pname in values:
                        p.copy_(values[pre + pname])
