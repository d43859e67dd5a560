from __future__ import annotations

import numpy as np
import pytest

from vprsearch.vpr import codes


def _popcount(x: np.ndarray) -> np.ndarray:
    return np.unpackbits(np.asarray(x, dtype=np.uint8)[..., None], axis=-1).sum(-1)


def test_eq6_on_hand_vector():
    # min -1, max 3, span 4: (x + 1) / 4 * 255 -> 0, 63.75, 127.5, 255, 31.875
    x = np.array([[-1.0, 0.0, 1.0, 3.0, -0.5]], dtype=np.float32)
    out = codes.encode(x, "uint8")
    assert out.dtype == np.uint8
    # rint: 63.75 -> 64, 127.5 -> 128 (ties to even), 31.875 -> 32
    np.testing.assert_array_equal(out, [[0, 64, 128, 255, 32]])


def test_eq6_is_per_descriptor():
    x = np.array([[0.0, 1.0, 2.0], [10.0, 20.0, 30.0]], dtype=np.float32)
    np.testing.assert_array_equal(codes.encode(x, "uint8"), [[0, 128, 255], [0, 128, 255]])


def test_constant_descriptor_maps_to_zero_without_nan():
    x = np.full((2, 5), 0.7, dtype=np.float32)
    with np.errstate(all="raise"):  # a 0/0 would raise here
        out = codes.encode(x, "uint8")
        bits = codes.encode(x, "bits")
    np.testing.assert_array_equal(out, 0)
    np.testing.assert_array_equal(bits, 0)


def test_gray_code_neighbours_differ_by_one_bit():
    v = np.arange(256, dtype=np.uint8)
    g = codes.gray_encode(v)
    assert len(np.unique(g)) == 256  # a bijection on 0..255
    np.testing.assert_array_equal(_popcount(g[:-1] ^ g[1:]), 1)
    # plain binary is not: 127 -> 128 flips all 8 bits
    assert _popcount(np.uint8(127) ^ np.uint8(128)) == 8
    np.testing.assert_array_equal(codes.gray_decode(g), v)
    # documented caveat: Hamming is not monotone in value distance
    assert _popcount(g[0] ^ g[255]) == 1


def test_bits_code_is_gray_of_eq6():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 16)).astype(np.float32)
    v = codes.encode(x, "uint8")
    b = codes.encode(x, "bits")
    np.testing.assert_array_equal(b, v ^ (v >> 1))
    assert b.shape == (3, 16) and codes.bytes_per_descriptor(16, "bits") == 16


def test_sign_packing_round_trip_and_padding():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(4, 13)).astype(np.float32)
    x[0, 0] = 0.0  # 0 -> bit 1
    packed = codes.encode(x, "sign")
    assert packed.dtype == np.uint8 and packed.shape == (4, 2)
    bits = codes.sign_unpack(packed, 13)
    np.testing.assert_array_equal(bits, (x >= 0).astype(np.uint8))
    assert bits[0, 0] == 1
    # padding bits (13..15) are zero
    np.testing.assert_array_equal(np.unpackbits(packed, axis=1)[:, 13:], 0)
    assert codes.bytes_per_descriptor(13, "sign") == 2


def test_float_code_is_unit_norm():
    x = np.array([[3.0, 4.0], [0.0, 0.0]], dtype=np.float32)
    out = codes.encode(x, "float")
    np.testing.assert_allclose(out, [[0.6, 0.8], [0.0, 0.0]], atol=1e-7)


def test_bytes_per_descriptor():
    assert [codes.bytes_per_descriptor(256, c) for c in codes.CODES] == [1024, 256, 256, 256, 32]
    assert codes.code_bits(13, "sign") == 16 and codes.code_bits(4, "bits") == 32


def test_unknown_code_lists_names():
    with pytest.raises(ValueError, match="float, uint8, bits, thermometer, sign"):
        codes.encode(np.zeros((1, 4), np.float32), "int4")
    with pytest.raises(ValueError, match="'int4'"):
        codes.bytes_per_descriptor(8, "int4")


def test_bad_input_errors():
    with pytest.raises(ValueError, match="2-D"):
        codes.encode(np.zeros(4, np.float32), "uint8")
    with pytest.raises(ValueError, match="NaN"):
        codes.encode(np.array([[np.nan, 1.0]], np.float32), "sign")
    with pytest.raises(ValueError, match="positive integer"):
        codes.bytes_per_descriptor(0, "float")


def test_calibrated_eq6_worked_by_hand():
    # training descriptors span [-1, 1] in dim 0 and [0, 4] in dim 1
    train = np.array([[-1.0, 0.0], [1.0, 4.0], [0.0, 2.0]], np.float32)
    cal = codes.calibrate(train)
    np.testing.assert_array_equal(cal.lo, [-1.0, 0.0])
    np.testing.assert_array_equal(cal.hi, [1.0, 4.0])
    q = np.array([[0.5, 1.0], [2.0, -3.0]], np.float32)  # second row is outside: clipped
    # (0.5 + 1) / 2 * 255 = 191.25 -> 191; 1 / 4 * 255 = 63.75 -> 64; 255; 0
    np.testing.assert_array_equal(codes.minmax_uint8(q, cal), [[191, 64], [255, 0]])
    # the literal per-descriptor reading maps every 2-d descriptor to {0, 255}
    np.testing.assert_array_equal(codes.minmax_uint8(q), [[0, 255], [255, 0]])
    back = codes.Calibration.from_dict(cal.to_dict())
    np.testing.assert_array_equal(back.lo, cal.lo)
    np.testing.assert_array_equal(back.hi, cal.hi)


def test_thermometer_hamming_is_l1_on_levels():
    cal = codes.Calibration(np.zeros(3, np.float32), np.ones(3, np.float32))
    a = np.array([[0.0, 0.5, 1.0]], np.float32)  # levels 0, 4, 8
    b = np.array([[1.0, 0.625, 0.0]], np.float32)  # levels 8, 5, 0
    ca, cb = codes.encode(a, "thermometer", cal), codes.encode(b, "thermometer", cal)
    assert ca.shape == (1, 3)  # 8 bits per dimension
    np.testing.assert_array_equal(np.unpackbits(ca)[:16], [0] * 8 + [1, 1, 1, 1, 0, 0, 0, 0])
    hamming = int(np.unpackbits(ca ^ cb).sum())
    assert hamming == 8 + 1 + 8
    # Gray code of the same values is not monotone: 0 and 255 are one bit apart
    g = codes.gray_encode(np.array([0, 255], np.uint8))
    assert bin(int(g[0] ^ g[1])).count("1") == 1
