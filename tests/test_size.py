"""Size accounting (Larq's rule) and the bit-packed model file."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
import torch

from vprsearch.vpr import build_model, model_size
from vprsearch.vpr.resnet import BinaryResNet
from vprsearch.vpr.size import PackedFileError, load_packed, read_packed_header, save_packed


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
