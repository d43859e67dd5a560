"""Size accounting (Larq's rule) and the bit-packed model file."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
import torch

from vprsearch.vpr import build_model, model_size
from vprsearch.vpr.packed import PackedFileError, load_packed, read_packed_header, save_packed
from vprsearch.vpr.resnet import BinaryResNet

TINY = {"depth": 18, "width": 4, "stem": "small", "image_size": [16, 16], "descriptor_dim": 32, "mixer_layers": 1}


def test_resnet18_binary_backbone_size() -> None:
    r = model_size(BinaryResNet(18, 64, "imagenet"))
    assert r.mib == pytest.approx(2.04, rel=0.02)
    assert r.classifier_bits == 0
    g = r.by_group()
    # 1 bit per block-conv weight, 32 per stem/downsample weight
    assert g["binary convs"] - 32 * sum(row.numel for row in r.rows if row.name.endswith("weight_scale")) == sum(
        row.numel for row in r.rows if row.group == "binary convs" and row.bits_per_value == 1
    )
    assert g["stem"] == 32 * 64 * 3 * 7 * 7


def test_resnet18_fp32_twin_size() -> None:
    twin = BinaryResNet(18, 64, "imagenet", 4, "none", "none")
    r = model_size(twin)
    assert r.mib == pytest.approx(42.67, rel=0.01)
    n_conv = sum(p.numel() for n, p in twin.named_parameters() if n.endswith("weight") and p.dim() == 4)
    n_bn = sum(m.num_features for m in twin.modules() if isinstance(m, torch.nn.BatchNorm2d))
    assert r.total_bits == 32 * (n_conv + 2 * n_bn)  # BN folded to 2 numbers per channel


# BinaryResNet(18, width 2, stem small, out_stage 3), leaky_sign + dorefa (1 scale per layer).
# 12 binary 3x3 convs (cin, cout): 4 x (2, 2); (2, 4), 3 x (4, 4); (4, 8), 3 x (8, 8).
_W_BITS = 9 * (4 * 4 + 2 * 4 + 3 * 16 + 4 * 8 + 3 * 64)  # 2664 one-bit weights
_SCALES = 32 * 12  # one DoReFa scale per conv
_STEM = 32 * (3 * 2 * 9 + 2 * 2)  # conv1 [2, 3, 3, 3] + bn1 folded (a, b)
_DOWN = 32 * ((2 * 4 + 2 * 4) + (4 * 8 + 2 * 8))  # 1x1 FP conv + BN (a, b), stages 2 and 3
_SUM_CIN = 2 * 5 + 4 * 4 + 8 * 3  # 50: input channels of the 12 convs
_SUM_COUT = 2 * 4 + 4 * 4 + 8 * 4  # 56: output channels
_HAND_BITS = {
    # paper: BN (2 numbers per input channel) in front of every binary conv
    ("paper", False): _W_BITS + _SCALES + _STEM + _DOWN + 32 * 2 * _SUM_CIN,
    # bireal: BN after every binary conv (2 per output channel); the avg-pool has no numbers
    ("bireal", False): _W_BITS + _SCALES + _STEM + _DOWN + 32 * 2 * _SUM_COUT,
    # reactnet: + RSign threshold per input channel, RPReLU (gamma, beta, zeta) per output channel
    ("reactnet", False): _W_BITS + _SCALES + _STEM + _DOWN + 32 * (2 * _SUM_COUT + _SUM_CIN + 3 * _SUM_COUT),
    # twins: 32-bit weights, no scales; reactnet's twin adds a PReLU slope per input channel
    ("paper", True): 32 * _W_BITS + _STEM + _DOWN + 32 * 2 * _SUM_CIN,
    ("bireal", True): 32 * _W_BITS + _STEM + _DOWN + 32 * 2 * _SUM_COUT,
    ("reactnet", True): 32 * _W_BITS + _STEM + _DOWN + 32 * (2 * _SUM_COUT + 2 * _SUM_CIN + 3 * _SUM_COUT),
}


@pytest.mark.parametrize("block,twin", list(_HAND_BITS))
def test_block_size_by_hand(block: str, twin: bool) -> None:
    binarizers = ("none", "none") if twin else ("leaky_sign", "dorefa")
    r = model_size(BinaryResNet(18, 2, "small", 3, *binarizers, block=block))
    assert r.total_bits == _HAND_BITS[block, twin]
    g = r.by_group()
    assert g["full-precision downsampling"] + g["batchnorm"] + g["stem"] == _DOWN + _STEM + 32 * 2 * (
        _SUM_CIN if block == "paper" else _SUM_COUT
    )
    if block == "reactnet":
        assert g["other"] == 32 * 3 * _SUM_COUT  # RPReLU
        # thresholds (and the twin's PReLU slopes) count with the binary convs
        assert g["binary convs"] == (32 * _W_BITS if twin else _W_BITS + _SCALES) + 32 * _SUM_CIN * (2 if twin else 1)
    else:
        assert "other" not in g


def test_classifier_reported_apart() -> None:
    with_head = model_size(build_model("forestsnet", TINY, num_places=10))
    without = model_size(build_model("forestsnet", TINY, num_places=None))
    assert with_head.total_bits == without.total_bits
    assert with_head.classifier_bits == 32 * (32 * 10 + 1)  # cosine head: W [10, 32] and its scale


@pytest.mark.parametrize("aggregator", ["mixer_forests", "cosplace"])
def test_size_grows_with_descriptor_dim_as_parameters_say(aggregator: str) -> None:
    sizes, params = {}, {}
    for d in (256, 512, 1024):
        m = build_model("forestsnet", {**TINY, "aggregator": aggregator, "descriptor_dim": d}, None)
        sizes[d] = model_size(m).total_bits
        params[d] = sum(p.numel() for p in m.aggregator.parameters())
    for a, b in ((256, 512), (512, 1024)):
        assert sizes[b] - sizes[a] == 32 * (params[b] - params[a]) > 0


def _roundtrip(tmp_path: Path, cfg: dict, name: str = "m.vpr") -> tuple[torch.Tensor, torch.Tensor, Path, int]:
    torch.manual_seed(0)
    m = build_model("forestsnet", cfg, num_places=5)
    x = torch.randn(4, 3, 16, 16)
    m.train()
    m(x)  # move the BatchNorm statistics off their init
    m.eval()
    path = tmp_path / name
    nbytes = save_packed(m, path, {"note": "test"})
    m2, meta = load_packed(path)
    assert meta["model"] == "forestsnet" and meta["config"] == cfg and meta["note"] == "test"
    assert m2.classifier is None
    with torch.no_grad():
        return m(x), m2(x), path, nbytes


@pytest.mark.parametrize(
    "extra",
    [
        {},
        {"weight_binarizer": "magnitude_aware_sign", "activation_binarizer": "approx_sign"},
        {"weight_binarizer": "dorefa", "weight_bits": 3, "activation_binarizer": "dorefa", "activation_bits": 2},
        {"activation_binarizer": "none", "weight_binarizer": "none", "aggregator": "gem"},
    ],
)
def test_export_import_bit_identical(tmp_path: Path, extra: dict) -> None:
    cfg = {**TINY, **extra}
    d1, d2, path, nbytes = _roundtrip(tmp_path, cfg)
    assert torch.equal(d1, d2)
    # file size = computed size + header (+ <= 1 byte padding per code tensor)
    header = read_packed_header(path)
    computed = model_size(build_model("forestsnet", cfg, None)).total_bits / 8
    n_codes = sum(t["kind"] == "codes" for t in header["tensors"])
    assert nbytes == path.stat().st_size
    assert 0 <= nbytes - header["header_nbytes"] - computed <= n_codes


@pytest.mark.parametrize("block", ["paper", "bireal", "reactnet"])
@pytest.mark.parametrize("twin", [False, True])
def test_export_import_bit_identical_per_block(tmp_path: Path, block: str, twin: bool) -> None:
    cfg = {**TINY, "block": block, "stage1_stride": 2, "out_stage": 3, "weight_binarizer": "magnitude_aware_sign"}
    if twin:
        cfg = {**cfg, "activation_binarizer": "none", "weight_binarizer": "none"}
    torch.manual_seed(0)
    m = build_model("forestsnet", cfg, num_places=5)
    with torch.no_grad():  # move the new parameters off their init, so a missed one shows
        for n, p in m.named_parameters():
            if "threshold" in n or "shift" in n or n.endswith("act.inner.weight") or "act1.weight" in n:
                p.add_(0.1 * torch.randn_like(p))
    x = torch.randn(4, 3, 16, 16)
    m.train()
    m(x)
    m.eval()
    save_packed(m, tmp_path / "b.vpr")
    m2, _ = load_packed(tmp_path / "b.vpr")
    with torch.no_grad():
        assert torch.equal(m(x), m2(x))
    stored = {t["name"] for t in read_packed_header(tmp_path / "b.vpr")["tensors"]}
    if block == "reactnet":
        assert {
            "backbone.layer2.0.conv1.act.threshold",
            "backbone.layer2.0.act1.shift_in",
            "backbone.layer2.0.act1.weight",
            "backbone.layer2.0.act1.shift_out",
        } <= stored
    if block != "paper":
        assert {"backbone.layer2.0.bn1.folded_a", "backbone.layer2.0.downsample.1.weight"} <= stored


@pytest.mark.parametrize("block", ["paper", "bireal", "reactnet"])
def test_capsnet_export_import_bit_identical_per_block(tmp_path: Path, block: str) -> None:
    cfg = {
        "depth": 3,
        "width": 8,
        "descriptor_dim": 32,
        "capsule_dim": 8,
        "primary_types": 2,
        "primary_grid": 2,
        "downsample": 2,
        "activation_binarizer": "ste_sign",
        "weight_binarizer": "magnitude_aware_sign",
        "block": block,
    }
    torch.manual_seed(0)
    m = build_model("capsnet", cfg, num_places=5)
    x = torch.randn(4, 3, 16, 16)
    m.train()
    m(x)
    m.eval()
    save_packed(m, tmp_path / "c.vpr")
    m2, _ = load_packed(tmp_path / "c.vpr")
    with torch.no_grad():
        assert torch.equal(m(x), m2(x))


def test_binary_weights_are_bit_packed(tmp_path: Path) -> None:
    _, _, path, _ = _roundtrip(tmp_path, TINY)
    header = read_packed_header(path)
    t = next(t for t in header["tensors"] if t["name"] == "backbone.layer1.0.conv1.weight")
    assert t["kind"] == "codes" and t["bits"] == 1 and t["nbytes"] == -(-4 * 4 * 9 // 8)


def test_truncated_corrupt_and_foreign_files(tmp_path: Path) -> None:
    _, _, path, _ = _roundtrip(tmp_path, TINY)
    blob = path.read_bytes()
    cut = tmp_path / "cut.vpr"
    cut.write_bytes(blob[:-10])
    with pytest.raises(PackedFileError, match=r"cut\.vpr.*truncated"):
        load_packed(cut)
    flipped = tmp_path / "flip.vpr"
    flipped.write_bytes(blob[:-1] + bytes([blob[-1] ^ 0xFF]))
    with pytest.raises(PackedFileError, match=r"flip\.vpr.*corrupt"):
        load_packed(flipped)
    bad = tmp_path / "bad.vpr"
    bad.write_bytes(b"PK\x03\x04" + blob[4:])
    with pytest.raises(PackedFileError, match=r"bad\.vpr.*magic"):
        load_packed(bad)
    newer = tmp_path / "newer.vpr"
    newer.write_bytes(blob[:8] + struct.pack("<I", 99) + blob[12:])
    with pytest.raises(PackedFileError, match=r"newer\.vpr.*version 99"):
        load_packed(newer)
    (tmp_path / "tiny.vpr").write_bytes(blob[:5])
    with pytest.raises(PackedFileError, match="tiny.vpr"):
        load_packed(tmp_path / "tiny.vpr")


def test_header_is_json_without_pickle(tmp_path: Path) -> None:
    _, _, path, _ = _roundtrip(tmp_path, TINY)
    blob = path.read_bytes()
    assert blob[:8] == b"VPRSPACK"
    (jlen,) = struct.unpack_from("<I", blob, 12)
    header = json.loads(blob[16 : 16 + jlen])
    assert {"metadata", "tensors", "data_nbytes", "crc32"} <= set(header)
    assert b"\x80\x04" not in blob[:16]  # no pickle protocol marker at the start


def test_save_without_spec_needs_model_and_config(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'model'"):
        save_packed(BinaryResNet(18, 4, "small"), tmp_path / "x.vpr", {})


def _as_version1(blob: bytes) -> bytes:
    """The same model in packed format version 1: no CRC32 trailer, version field 1."""
    return blob[:8] + struct.pack("<I", 1) + blob[12:-4]


def test_format_v2_trailer_covers_header_and_v1_still_reads(tmp_path: Path) -> None:
    import zlib

    _, _, path, _ = _roundtrip(tmp_path, TINY)
    blob = path.read_bytes()
    assert struct.unpack_from("<I", blob, 8)[0] == 2
    assert struct.unpack("<I", blob[-4:])[0] == zlib.crc32(blob[:-4])
    assert read_packed_header(path)["format_version"] == 2
    # a header edit of the same length (the note "test" -> "tost") is caught by the trailer
    assert blob.count(b'"note": "test"') == 1
    edited = tmp_path / "edited.vpr"
    edited.write_bytes(blob.replace(b'"note": "test"', b'"note": "tost"'))
    with pytest.raises(PackedFileError, match=r"edited\.vpr: corrupt .*CRC32 mismatch"):
        read_packed_header(edited)
    # version 1 (data CRC only) still loads, bit-identical
    old = tmp_path / "old.vpr"
    old.write_bytes(_as_version1(blob))
    m, _ = load_packed(old)
    assert read_packed_header(old)["format_version"] == 1
    m2, _ = load_packed(path)
    x = torch.randn(2, 3, 16, 16)
    with torch.no_grad():
        assert torch.equal(m(x), m2(x))


def test_save_refuses_what_load_would_refuse(tmp_path: Path) -> None:
    m = build_model("forestsnet", TINY, None)
    with pytest.raises(PackedFileError, match=r"x\.vpr: header metadata\.config\.width = 5000 is out of bounds"):
        save_packed(m, tmp_path / "x.vpr", {"model": "forestsnet", "config": {**TINY, "width": 5000}})
    assert not (tmp_path / "x.vpr").exists()


def _header(**over) -> dict:
    t = {"name": "w", "kind": "f32", "bits": 32, "shape": [2, 3], "offset": 0, "nbytes": 24}
    h = {"metadata": {"model": "forestsnet", "config": dict(TINY)}, "tensors": [t], "data_nbytes": 24, "crc32": 0}
    for k, v in over.items():
        if k.startswith("t_"):
            t[k[2:]] = v
        elif k.startswith("c_"):
            h["metadata"]["config"][k[2:]] = v
        else:
            h[k] = v
    return h


@pytest.mark.parametrize(
    "over, message",
    [
        ({}, None),
        ({"c_width": 200000}, r"metadata\.config\.width = 200000 is out of bounds \(an integer in \[1, 4096\]\)"),
        ({"c_width": True}, r"metadata\.config\.width = True is out of bounds"),
        ({"c_depth": 10**9}, r"metadata\.config\.depth"),
        ({"c_descriptor_dim": 2**20}, r"metadata\.config\.descriptor_dim"),
        ({"c_image_size": [4096, 4096]}, r"metadata\.config\.image_size = \[4096, 4096\] is out of bounds"),
        ({"c_image_size": [16]}, r"metadata\.config\.image_size = \[16\] must be \[H, W\]"),
        ({"metadata": {"config": {}}}, r"metadata has no 'model'"),
        ({"metadata": {"model": "forestsnet", "config": []}}, r"metadata\.config must be an object"),
        ({"metadata": {"model": "forestsnet", "config": {}, "image_size": [64, 9999]}}, r"metadata\.image_size"),
        ({"tensors": {}}, r"tensors must be a list"),
        ({"t_kind": "f64"}, r"kind = 'f64' is not one of"),
        ({"t_kind": "codes", "t_bits": 9}, r"tensor 'w' bits = 9 is out of bounds"),
        ({"t_shape": [2, 4]}, r"tensor 'w' nbytes = 24, but f32/32 bit \[2, 4\] needs 32"),
        ({"t_shape": [10**15, 10**15]}, r"tensor 'w' shape = 1000000000000000 is out of bounds"),
        ({"t_shape": [2**40, 2**40, 2**40]}, r"nbytes = 24, but f32/32 bit"),  # no int64 overflow
        ({"t_shape": [1] * 9}, r"shape = .* at most 8"),
        ({"t_offset": 8}, r"tensor 'w' nbytes = 24 is out of bounds \(an integer in \[0, 16\]\)"),
        ({"t_offset": -1}, r"tensor 'w' offset = -1"),
        ({"data_nbytes": -5}, r"data_nbytes = -5"),
        ({"crc32": 2**32}, r"crc32 = 4294967296"),
    ],
)
def test_validate_header_schema(over: dict, message: str | None) -> None:
    from vprsearch.vpr.packed import validate_header

    h = _header(**over)
    if message is None:
        validate_header(h, "f.vprs")
        return
    with pytest.raises(PackedFileError, match=message) as err:
        validate_header(h, "f.vprs")
    assert str(err.value).startswith("f.vprs: header ") and "\n" not in str(err.value)


def test_validate_header_overlap_and_repeats() -> None:
    from vprsearch.vpr.packed import validate_header

    h = _header(data_nbytes=48)
    h["tensors"].append({**h["tensors"][0], "name": "v", "offset": 16})
    with pytest.raises(PackedFileError, match="'w' and 'v' overlap"):
        validate_header(h, "f.vprs")
    h["tensors"][1].update(name="w", offset=24)
    with pytest.raises(PackedFileError, match=r"tensors\[1\]\.name 'w' is repeated"):
        validate_header(h, "f.vprs")
    h["tensors"][1]["name"] = "v"
    validate_header(h, "f.vprs")
    with pytest.raises(PackedFileError, match="data_nbytes = 48 but the data section holds 40 bytes"):
        validate_header(h, "f.vprs", 40)


def test_config_within_bounds_but_too_big_for_the_data_is_refused_before_building(tmp_path: Path) -> None:
    """Width 4096 and depth 50 pass the per-key bounds, but would need ~100 G parameters:
    the meta-device dry run refuses it without allocating."""
    import zlib

    _, _, path, _ = _roundtrip(tmp_path, TINY)
    blob = path.read_bytes()
    (jlen,) = struct.unpack_from("<I", blob, 12)
    header = json.loads(blob[16 : 16 + jlen])
    header["metadata"]["config"].update(width=4096, depth=50, image_size=[2048, 2048])
    raw = json.dumps(header).encode()
    pad = -(16 + len(raw)) % 8
    body = blob[:12] + struct.pack("<I", len(raw)) + raw + b"\0" * pad + blob[16 + jlen + (-(16 + jlen) % 8) : -4]
    big = tmp_path / "big.vpr"
    big.write_bytes(body + struct.pack("<I", zlib.crc32(body)))
    read_packed_header(big)  # the header itself is well-formed
    with pytest.raises(
        PackedFileError,
        match=r"big\.vpr: header metadata\.config describes a forestsnet of "
        r"[\d,]+ parameters, more than the [\d,]+-byte data section",
    ):
        load_packed(big)
