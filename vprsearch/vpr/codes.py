"""Descriptor codes: how a float descriptor is stored in the database.

Four codes (DESIGN.md "Descriptor codes"; ROADL-VPRSI §3.1, Eq. 6):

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
- ``sign``: 1 bit per dimension, ``x >= 0 -> 1`` (0 maps to 1, unlike
  ``np.sign``), packed with ``np.packbits`` (big-endian bit order within a byte)
  into ``ceil(D / 8)`` bytes; the last byte is zero-padded, which adds nothing
  to a Hamming distance since database and queries share the padding. Ready for
  ``faiss.IndexBinaryFlat(8 * ceil(D / 8))``.

Constant descriptor rule (max == min, Eq. 6 divides by zero): every value maps
to 0, the value Eq. 6's numerator gives; no NaN is produced.
"""
from __future__ import annotations

import numpy as np

CODES: tuple[str, ...] = ("float", "uint8", "bits", "sign")
BINARY_CODES: tuple[str, ...] = ("bits", "sign")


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


def l2_normalise(desc: np.ndarray) -> np.ndarray:
    """Row-wise L2 normalisation; an all-zero row stays zero (norm floored at 1e-12)."""
    norms = np.linalg.norm(desc, axis=1, keepdims=True)  # [N, 1]
    return (desc / np.maximum(norms, 1e-12)).astype(np.float32)


def minmax_uint8(desc: np.ndarray) -> np.ndarray:
    """ROADL Eq. 6 per descriptor: round((F - min F) / (max F - min F) * 255) as uint8.

    A constant descriptor (max == min) maps to all zeros.
    """
    desc = _check_desc(desc).astype(np.float64)  # float64 so 255 * ratio rounds exactly
    lo = desc.min(axis=1, keepdims=True)  # [N, 1]
    span = desc.max(axis=1, keepdims=True) - lo  # [N, 1]
    # Where span == 0 the numerator is 0 too; dividing by 1 gives the documented 0.
    scaled = (desc - lo) / np.where(span > 0, span, 1.0) * 255.0  # [N, D] in [0, 255]
    return np.rint(scaled).astype(np.uint8)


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


def encode(desc: np.ndarray, code: str) -> np.ndarray:
    """Encode float descriptors [N, D] with ``code`` (see module docstring).

    Returns float32 [N, D] (float), uint8 [N, D] (uint8, bits) or uint8
    [N, ceil(D/8)] (sign).
    """
    check_code(code)
    if code == "float":
        return l2_normalise(_check_desc(desc))
    if code == "uint8":
        return minmax_uint8(desc)
    if code == "bits":
        return gray_encode(minmax_uint8(desc))
    return sign_pack(desc)


def bytes_per_descriptor(dim: int, code: str) -> int:
    """Storage of one database descriptor of ``dim`` dimensions, in bytes."""
    check_code(code)
    if int(dim) != dim or dim < 1:
        raise ValueError(f"descriptor dim must be a positive integer, got {dim!r}")
    dim = int(dim)
    if code == "float":
        return 4 * dim
    if code in ("uint8", "bits"):
        return dim
    return (dim + 7) // 8


def code_bits(dim: int, code: str) -> int:
    """Number of bits a binary index sees for ``code`` (8 x bytes); for faiss IndexBinaryFlat."""
    if code not in BINARY_CODES:
        raise ValueError(f"code_bits is for binary codes {BINARY_CODES}, got {code!r}")
    return 8 * bytes_per_descriptor(dim, code)
