"""Deployed model size (Larq's rule) and a bit-packed, pickle-free model file.

Size (DESIGN.md "Model size"): 1 bit per binarized weight (k bits for k-bit
weights), 32 bits for every other number the deployed descriptor model needs:
stem, full-precision downsampling convs, weight scales, BatchNorm as 2 numbers
per channel after folding (a = gamma/sqrt(var+eps), b = beta - mean a), the
aggregator. The training-only ``classifier`` is excluded and reported apart.
MiB = bits / 8 / 2^20.

Packed file, format version 1 (little-endian)::

    bytes 0..7    magic b"VPRSPACK"
    bytes 8..11   uint32 format version
    bytes 12..15  uint32 J = length of the JSON header
    J bytes       JSON: {"metadata": {...}, "tensors": [{"name", "kind", "bits",
                  "shape", "offset", "nbytes"}], "data_nbytes", "crc32"}
    zero padding to a multiple of 8, then the data section; tensor offsets are
    relative to its start. kind "f32": float32 values; kind "codes": the k-bit
    codes of a binarized weight, k bits each, most significant first, packed
    with np.packbits (k = 1: the sign bits, 1 = +1).

``crc32`` (zlib) covers the data section. The file size is the computed size
plus the header and at most one byte of padding per code tensor.
"""
from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
from torch import Tensor, nn

from .layers import BinaryConv2d, FoldedBatchNorm2d

__all__ = [
    "SizeRow", "SizeReport", "model_size", "save_packed", "load_packed", "read_packed_header",
    "PackedFileError", "MAGIC", "FORMAT_VERSION", "GROUPS",
]

MAGIC = b"VPRSPACK"
FORMAT_VERSION = 1
_PREFIX = struct.Struct("<8sII")  # magic, version, JSON length
GROUPS = ("stem", "binary convs", "full-precision downsampling", "batchnorm", "aggregator", "other")
_BN_TYPES = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)


class PackedFileError(ValueError):
    """A packed model file that cannot be read (names the file)."""


@dataclass
class _Entry:
    """One stored tensor of the deployed model."""

    name: str  # key in the file, e.g. "backbone.layer1.0.conv1.weight"
    group: str
    kind: str  # "f32" | "codes"
    bits: int  # bits per value
    value: Tensor  # f32 values, or uint8 codes


@dataclass
class SizeRow:
    group: str
    name: str
    numel: int
    bits_per_value: int
    bits: int


@dataclass
class SizeReport:
    """Deployed size; ``rows`` one per stored tensor (classifier excluded)."""

    total_bits: int
    mib: float
    classifier_bits: int
    fp32_equivalent_mib: float  # the same numbers, all at 32 bits, no scales
    rows: list[SizeRow] = field(default_factory=list)

    @property
    def classifier_mib(self) -> float:
        return self.classifier_bits / 8 / 2**20

    def by_group(self) -> dict[str, int]:
        """Bits per group, in ``GROUPS`` order (empty groups left out)."""
        out = {g: 0 for g in GROUPS}
        for r in self.rows:
            out[r.group] += r.bits
        return {g: b for g, b in out.items() if b}

    def table(self) -> str:
        lines = [f"{'group':<30}{'numbers':>12}{'bits':>14}{'MiB':>10}"]
        for g, bits in self.by_group().items():
            n = sum(r.numel for r in self.rows if r.group == g)
            lines.append(f"{g:<30}{n:>12,}{bits:>14,}{bits / 8 / 2**20:>10.3f}")
        lines.append(f"{'total (deployed)':<30}{'':>12}{self.total_bits:>14,}{self.mib:>10.3f}")
        lines.append(f"{'fp32 equivalent':<30}{'':>12}{'':>14}{self.fp32_equivalent_mib:>10.3f}")
        lines.append(f"{'classifier (training only)':<30}{'':>12}{self.classifier_bits:>14,}{self.classifier_mib:>10.3f}")
        return "\n".join(lines)


def _group(name: str) -> str:
    if "downsample" in name:
        return "full-precision downsampling"
    if name.split(".")[0] == "aggregator":
        return "aggregator"
    if name in ("conv1", "backbone.conv1"):
        return "stem"
    return "other"


def _is_classifier(name: str) -> bool:
    return name.split(".")[0] == "classifier"


def _entries(model: nn.Module) -> Iterator[_Entry]:
    """Every tensor the deployed model stores, with its precision (shared by size and file)."""
    for mname, m in model.named_modules():
        if _is_classifier(mname):
            continue
        pre = f"{mname}." if mname else ""
        if isinstance(m, BinaryConv2d):
            if m.is_binary:
                codes, scales = m.packed_codes()
                yield _Entry(pre + "weight", "binary convs", "codes", m.weight_precision, codes)
                if scales is not None:
                    yield _Entry(pre + "weight_scale", "binary convs", "f32", 32, scales)
            else:
                yield _Entry(pre + "weight", "binary convs", "f32", 32, m.weight.detach())
            continue
        if isinstance(m, _BN_TYPES):
            a, b = _fold(m)
            yield _Entry(pre + "folded_a", "batchnorm", "f32", 32, a)
            yield _Entry(pre + "folded_b", "batchnorm", "f32", 32, b)
            continue
        for pname, p in m.named_parameters(recurse=False):
            yield _Entry(pre + pname, _group(mname), "f32", 32, p.detach())
        for bname, buf in m.named_buffers(recurse=False):
            if buf.is_floating_point() and bname in m.state_dict():  # persistent float buffers
                yield _Entry(pre + bname, _group(mname), "f32", 32, buf.detach())


def _fold(bn: nn.Module) -> tuple[Tensor, Tensor]:
    if isinstance(bn, FoldedBatchNorm2d):
        a, b = bn.folded()
        return a.detach(), b.detach()
    with torch.no_grad():
        a = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
        return a, bn.bias - bn.running_mean * a


def model_size(model: nn.Module) -> SizeReport:
    """Deployed size of ``model`` by Larq's rule (see module docstring)."""
    rows = [SizeRow(e.group, e.name, e.value.numel(), e.bits, e.value.numel() * e.bits) for e in _entries(model)]
    total = sum(r.bits for r in rows)
    fp32 = sum(r.numel for r in rows if not r.name.endswith("weight_scale")) * 32
    cls_bits = 32 * sum(p.numel() for n, p in model.named_parameters() if _is_classifier(n))
    return SizeReport(total, total / 8 / 2**20, cls_bits, fp32 / 8 / 2**20, rows)


# --------------------------------------------------------------------------- #
# packed file
# --------------------------------------------------------------------------- #
def _pack_codes(codes: np.ndarray, bits: int) -> bytes:
    """uint8 codes (< 2^bits) -> k bits each, MSB first, np.packbits."""
    flat = codes.reshape(-1, 1).astype(np.uint8)  # [n, 1]
    bitmat = np.unpackbits(flat, axis=1)[:, 8 - bits:]  # [n, k]
    return np.packbits(bitmat.reshape(-1)).tobytes()


def _unpack_codes(buf: bytes, n: int, bits: int) -> np.ndarray:
    bitmat = np.unpackbits(np.frombuffer(buf, np.uint8), count=n * bits).reshape(n, bits)  # [n, k]
    full = np.zeros((n, 8), np.uint8)
    full[:, 8 - bits:] = bitmat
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
    ``load_packed``) are taken from ``model.vprsearch_spec`` when absent.
    """
    meta = _spec(model, metadata or {})
    tensors, chunks, offset = [], [], 0
    for e in _entries(model):
        if e.kind == "codes":
            raw = _pack_codes(e.value.cpu().numpy(), e.bits)
        else:
            raw = e.value.to(torch.float32).cpu().contiguous().numpy().astype("<f4").tobytes()
        tensors.append({"name": e.name, "kind": e.kind, "bits": e.bits, "shape": list(e.value.shape),
                        "offset": offset, "nbytes": len(raw)})
        chunks.append(raw)
        offset += len(raw)
    data = b"".join(chunks)
    try:
        header = json.dumps({"metadata": meta, "tensors": tensors, "data_nbytes": len(data),
                             "crc32": zlib.crc32(data)}).encode()
    except TypeError as exc:
        raise ValueError(f"save_packed: metadata must be JSON-serialisable ({exc})") from None
    pad = -(_PREFIX.size + len(header)) % 8
    blob = _PREFIX.pack(MAGIC, FORMAT_VERSION, len(header)) + header + b"\0" * pad + data
    Path(path).write_bytes(blob)
    return len(blob)


def _read(path: Path) -> tuple[dict[str, Any], bytes]:
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise PackedFileError(f"{path}: cannot read packed model ({exc.strerror})") from None
    if len(blob) < _PREFIX.size:
        raise PackedFileError(f"{path}: truncated packed model ({len(blob)} bytes, no header)")
    magic, version, jlen = _PREFIX.unpack_from(blob)
    if magic != MAGIC:
        raise PackedFileError(f"{path}: not a vprsearch packed model (magic {magic!r}, expected {MAGIC!r})")
    if version > FORMAT_VERSION:
        raise PackedFileError(
            f"{path}: packed format version {version} is newer than this vprsearch reads ({FORMAT_VERSION})"
        )
    start = _PREFIX.size + jlen
    if len(blob) < start:
        raise PackedFileError(f"{path}: truncated packed model (header cut at {len(blob)} of {start} bytes)")
    try:
        header = json.loads(blob[_PREFIX.size:start])
        nbytes, crc = int(header["data_nbytes"]), int(header["crc32"])
    except (ValueError, KeyError, TypeError) as exc:
        raise PackedFileError(f"{path}: corrupt packed model header ({exc})") from None
    data_start = start + (-start % 8)
    data = blob[data_start:]
    if len(data) < nbytes:
        raise PackedFileError(f"{path}: truncated packed model (data {len(data)} of {nbytes} bytes)")
    if len(data) > nbytes or zlib.crc32(data) != crc:
        raise PackedFileError(f"{path}: corrupt packed model (data size or CRC32 mismatch)")
    return header, data


def read_packed_header(path: str | Path) -> dict[str, Any]:
    """The validated JSON header of a packed file, plus "header_nbytes" (bytes before the data)."""
    path = Path(path)
    header, data = _read(path)
    header["header_nbytes"] = path.stat().st_size - len(data)
    return header


def load_packed(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the model saved by ``save_packed`` (eval mode, inference only) and its metadata."""
    from .build import build_model

    path = Path(path)
    header, data = _read(path)
    meta = header["metadata"]
    try:
        model = build_model(meta["model"], meta["config"], num_places=None)
    except (KeyError, TypeError, ValueError) as exc:
        raise PackedFileError(f"{path}: cannot rebuild the model from its metadata ({exc})") from None
    stored = {t["name"]: t for t in header["tensors"]}
    expected = {e.name: e for e in _entries(model)}
    if set(stored) != set(expected):
        missing, extra = sorted(set(expected) - set(stored)), sorted(set(stored) - set(expected))
        raise PackedFileError(f"{path}: tensors do not match the model (missing {missing[:5]}, extra {extra[:5]})")
    values: dict[str, Tensor] = {}
    for name, t in stored.items():
        e, shape = expected[name], tuple(t["shape"])
        if (t["kind"], t["bits"], shape) != (e.kind, e.bits, tuple(e.value.shape)):
            raise PackedFileError(f"{path}: tensor {name} is {t['kind']}/{t['bits']} bit {shape}, "
                                  f"model needs {e.kind}/{e.bits} bit {tuple(e.value.shape)}")
        raw = data[t["offset"]: t["offset"] + t["nbytes"]]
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
