"""Descriptor codes: how a float descriptor is stored in the database.

Five codes (ROADL-VPRSI §3.1, Eq. 6; docs/architecture.md, "Descriptor codes"):

- ``float``: the L2-normalised float32 descriptor, compared by cosine (inner
  product). 4 bytes per dimension.
- ``uint8``: ROADL Eq. 6 per descriptor, ``F_int = (F - min F) / (max F - min F) * 255``,
  rounded to the nearest integer (``np.rint``, ties to even). Compared with the
  Minkowski distance of order p (ROADL Eq. 18). 1 byte per dimension.
- ``bits``: Eq. 6, then each 8-bit value written in reflected binary Gray code
  ``g = v XOR (v >> 1)``, so neighbouring values (v, v+1) differ in exactly one
  bit (plain binary flips 8 bits from 127 to 128). Compared with Hamming
  distance. The Gray code bytes *are* the packed code: 8 bits per dimension.
  Caveat: Gray code bounds the bit distance of neighbours only; Hamming distance
  is not monotone in |a - b| (gray(0) = 0 and gray(255) = 128 are 1 bit apart).
- ``thermometer``: Eq. 6 quantised to 9 levels v in 0..8 (``round(F_cal * 8)``), each
  written as v ones followed by 8 - v zeros, so the Hamming distance of two codes
  *is* |a - b| summed over dimensions (an L1 distance on 9 levels), which the Gray
  code's is not. 8 bits per dimension, the same storage as ``bits``.
- ``sign``: 1 bit per dimension, ``x >= 0 -> 1`` (0 maps to 1, unlike
  ``np.sign``), packed with ``np.packbits`` (big-endian bit order within a byte)
  into ``ceil(D / 8)`` bytes; the last byte is zero-padded, which adds nothing
  to a Hamming distance since database and queries share the padding. Ready for
  ``faiss.IndexBinaryFlat(8 * ceil(D / 8))``.

Eq. 6's min and max (``code_range``): ``calibrated`` (default) — one min and one
max per dimension measured once on the training descriptors (:func:`calibrate`),
stored with the exported model, values outside clipped; ``per_descriptor`` (the
literal reading) — each descriptor's own min and max. Per descriptor, z-scored raw
Nordland pixels fall from Recall@1 0.200 (float) to 0.084 (uint8) because a single
bright pixel rescales the whole descriptor; calibrated keeps the float figure.

Constant descriptor rule (max == min, Eq. 6 divides by zero): every value maps
to 0, the value Eq. 6's numerator gives; no NaN is produced.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CODES: tuple[str, ...] = ("float", "uint8", "bits", "thermometer", "sign")
BINARY_CODES: tuple[str, ...] = ("bits", "thermometer", "sign")
CODE_RANGES: tuple[str, ...] = ("calibrated", "per_descriptor")
THERMOMETER_LEVELS = 9  # 8 bits per dimension, like ``bits``


@dataclass(frozen=True, eq=False)
class Calibration:
    """Eq. 6's min and max per dimension (float32 [D] each), measured on training descriptors."""

    lo: np.ndarray
    hi: np.ndarray

    def to_dict(self) -> dict:
        return {"lo": [float(v) for v in self.lo], "hi": [float(v) for v in self.hi]}

    @classmethod
    def from_dict(cls, d: dict) -> Calibration:
        lo, hi = np.asarray(d["lo"], np.float32), np.asarray(d["hi"], np.float32)
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError(f"calibration: lo and hi must be 1-D of one length, got {lo.shape}, {hi.shape}")
        return cls(lo, hi)


def calibrate(train_desc: np.ndarray, quantile: float = 0.0) -> Calibration:
    """Per-dimension min and max of training descriptors [N, D] (``code_range: calibrated``).

    ``quantile`` q > 0 takes the q and 1 - q quantiles instead (robust to outliers).
    """
    d = _check_desc(train_desc)
    if quantile > 0:
        lo, hi = np.quantile(d, quantile, axis=0), np.quantile(d, 1 - quantile, axis=0)
    else:
        lo, hi = d.min(axis=0), d.max(axis=0)
    return Calibration(lo.astype(np.float32), hi.astype(np.float32))


def check_code(code: str) -> str:
    """Return ``code`` if it is a known code name, else raise ValueError listing them."""
    if code not in CODES:
        raise ValueError(f"unknown descriptor code {code!r}; allowed: {', '.join(CODES)}")
    return code


def _check_desc(desc: np.ndarray) -> np.ndarray:
    desc = np.asarray(desc)
    if desc.ndim != 2:
        raise ValueError(f"descriptors must be a 2-D array [N, D], got shape {desc.shape}")
    if not np.issubdtype(desc.dtype, np.floating):
        raise ValueError(f"descriptors must be floating point, got dtype {desc.dtype}")
    if not np.all(np.isfinite(desc)):
        raise ValueError("descriptors contain NaN or infinite values")
    return desc.astype(np.float32, copy=False)


def l2_normalize(desc: np.ndarray) -> np.ndarray:
    """Row-wise L2 normalisation; an all-zero row stays zero (norm floored at 1e-12)."""
    norms = np.linalg.norm(desc, axis=1, keepdims=True)  # [N, 1]
    return (desc / np.maximum(norms, 1e-12)).astype(np.float32)


def unit_range(desc: np.ndarray, calibration: Calibration | None = None) -> np.ndarray:
    """Eq. 6's (F - min) / (max - min) in [0, 1], float64 [N, D].

    ``calibration`` None: each descriptor's own min and max (the literal reading); else
    the calibrated per-dimension min and max, values outside them clipped. A zero span
    maps to 0 (Eq. 6's numerator).
    """
    desc = _check_desc(desc).astype(np.float64)  # float64 so 255 * ratio rounds exactly
    if calibration is None:
        lo = desc.min(axis=1, keepdims=True)  # [N, 1]
        span = desc.max(axis=1, keepdims=True) - lo  # [N, 1]
    else:
        if calibration.lo.shape[0] != desc.shape[1]:
            raise ValueError(f"calibration has {calibration.lo.shape[0]} dimensions, descriptors {desc.shape[1]}")
        lo = calibration.lo.astype(np.float64)[None]  # [1, D]
        span = calibration.hi.astype(np.float64)[None] - lo  # [1, D]
    # Where span == 0 the numerator is 0 too; dividing by 1 gives the documented 0.
    return np.clip((desc - lo) / np.where(span > 0, span, 1.0), 0.0, 1.0)  # [N, D]


def minmax_uint8(desc: np.ndarray, calibration: Calibration | None = None) -> np.ndarray:
    """ROADL Eq. 6: round((F - min) / (max - min) * 255) as uint8 (min, max: see :func:`unit_range`).

    A constant descriptor (max == min) maps to all zeros.
    """
    return np.rint(unit_range(desc, calibration) * 255.0).astype(np.uint8)


def thermometer_pack(
    desc: np.ndarray, calibration: Calibration | None = None, levels: int = THERMOMETER_LEVELS
) -> np.ndarray:
    """Eq. 6 on ``levels`` levels, v -> v ones then zeros ((levels - 1) bits), packed [N, D * (levels-1) / 8].

    Hamming distance of two codes = sum over dimensions of |v_a - v_b|.
    """
    v = np.rint(unit_range(desc, calibration) * (levels - 1)).astype(np.int64)  # [N, D] in 0..levels-1
    bits = np.arange(levels - 1)[None, None, :] < v[:, :, None]  # [N, D, levels-1]
    return np.packbits(bits.reshape(len(v), -1), axis=1)


def gray_encode(values: np.ndarray) -> np.ndarray:
    """Reflected binary Gray code of uint8 values: g = v XOR (v >> 1)."""
    v = np.asarray(values, dtype=np.uint8)
    return v ^ (v >> 1)


def gray_decode(codes: np.ndarray) -> np.ndarray:
    """Inverse of :func:`gray_encode` for uint8: v = g ^ (g>>1) ^ (g>>2) ^ ... ^ (g>>7)."""
    g = np.asarray(codes, dtype=np.uint8)
    v = g.copy()
    for shift in (1, 2, 4):  # prefix XOR in log2(8) steps
        v ^= v >> shift
    return v


def sign_pack(desc: np.ndarray) -> np.ndarray:
    """1 bit per dimension (x >= 0 -> 1), packed to uint8 [N, ceil(D/8)]."""
    bits = _check_desc(desc) >= 0  # [N, D] bool
    return np.packbits(bits, axis=1)


def sign_unpack(packed: np.ndarray, dim: int) -> np.ndarray:
    """Inverse of :func:`sign_pack`: uint8 [N, ceil(D/8)] -> {0,1} uint8 [N, dim]."""
    return np.unpackbits(np.asarray(packed, dtype=np.uint8), axis=1, count=dim)


def encode(desc: np.ndarray, code: str, calibration: Calibration | None = None) -> np.ndarray:
    """Encode float descriptors [N, D] with ``code`` (see module docstring).

    Returns float32 [N, D] (float), uint8 [N, D] (uint8, bits, thermometer) or uint8
    [N, ceil(D/8)] (sign). ``calibration`` is Eq. 6's min and max (None: per descriptor).
    """
    check_code(code)
    if code == "float":
        return l2_normalize(_check_desc(desc))
    if code == "uint8":
        return minmax_uint8(desc, calibration)
    if code == "bits":
        return gray_encode(minmax_uint8(desc, calibration))
    if code == "thermometer":
        return thermometer_pack(desc, calibration)
    return sign_pack(desc)


def bytes_per_descriptor(dim: int, code: str) -> int:
    """Storage of one database descriptor of ``dim`` dimensions, in bytes."""
    check_code(code)
    if int(dim) != dim or dim < 1:
        raise ValueError(f"descriptor dim must be a positive integer, got {dim!r}")
    dim = int(dim)
    if code == "float":
        return 4 * dim
    if code in ("uint8", "bits", "thermometer"):
        return dim
    return (dim + 7) // 8


def code_bits(dim: int, code: str) -> int:
    """Number of bits a binary index sees for ``code`` (8 x bytes); for faiss IndexBinaryFlat."""
    if code not in BINARY_CODES:
        raise ValueError(f"code_bits is for binary codes {BINARY_CODES}, got {code!r}")
    return 8 * bytes_per_descriptor(dim, code)
