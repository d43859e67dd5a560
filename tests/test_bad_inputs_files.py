"""Bad input files through the CLI: each is exit code 2, one line, no traceback, nothing written.

Tables (issue 10's audit, cases made in tmp_path):

* ``.vprs`` model files for ``vprsearch export`` (as a run's trial model) and
  ``vprsearch evaluate`` (as the model file). Crafted headers are re-signed with a
  correct CRC32 trailer, so they reach the header schema, as a hostile file would;
  the packer here follows the documented format (``vprsearch.vpr.size``) on its own.
* leaderboards of the wrong shape: ``leaderboard.read_leaderboard`` (what the
  ``vprsearch leaderboard`` table reads) and ``vprsearch export`` of such a run.
* space files: duplicate keys, an alias bomb inside ``fixed:``, non-UTF-8 bytes, ...
  for ``vprsearch run --space``.
"""

from __future__ import annotations

import json
import re
import struct
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from vprsearch.cli import main
from vprsearch.leaderboard.file import read_leaderboard
from vprsearch.leaderboard.values import LeaderboardError
from vprsearch.vpr.build import build_model
from vprsearch.vpr.packed import save_packed

H = W = 16
CONFIG = {"depth": 18, "width": 4, "stem": "small", "image_size": [H, W], "descriptor_dim": 32, "mixer_layers": 1}
META = {
    "model": "forestsnet",
    "config": CONFIG,
    "eval": {"code": "bits", "minkowski_p": 2.0, "eval_batch_size": 8},
    "image_size": [H, W],
    "normalisation": "imagenet",
}


# --------------------------------------------------------------------------- the packed format, by the spec
def _split(blob: bytes) -> tuple[dict, bytes]:
    """(header, data section) of a version-2 file."""
    (jlen,) = struct.unpack_from("<I", blob, 12)
    start = 16 + jlen
    return json.loads(blob[16:start]), blob[start + (-start % 8) : -4]


def _pack(header: dict | bytes, data: bytes, version: int = 2) -> bytes:
    """A version-2 file: prefix, JSON, zero padding to 8, data, CRC32 of all before it."""
    raw = header if isinstance(header, bytes) else json.dumps(header).encode()
    body = b"VPRSPACK" + struct.pack("<II", version, len(raw)) + raw + b"\0" * (-(16 + len(raw)) % 8) + data
    return body + struct.pack("<I", zlib.crc32(body))


def _edit(change: Callable[[dict], None]) -> Callable[[bytes], bytes]:
    """A mutator: parse the header, ``change`` it, re-sign (valid CRC32: a crafted file)."""

    def mutate(blob: bytes) -> bytes:
        header, data = _split(blob)
        change(header)
        return _pack(header, data)

    return mutate


def _flip_data_byte(blob: bytes) -> bytes:
    b = bytearray(blob)
    b[-5] ^= 0x01  # the last data byte; the trailer no longer matches
    return bytes(b)


def _cfg(**over) -> Callable[[dict], None]:
    return lambda h: h["metadata"]["config"].update(over)


def _drop(key: str) -> Callable[[dict], None]:
    return lambda h: h.pop(key)


def _tensor0(**over) -> Callable[[dict], None]:
    return lambda h: h["tensors"][0].update(over)


def _set_meta(key: str, value) -> Callable[[dict], None]:
    return lambda h: h["metadata"].__setitem__(key, value)


MODEL_CASES: list[tuple[str, Callable[[bytes], bytes], str]] = [
    ("empty", lambda b: b"", r"truncated packed model \(0 bytes"),
    ("truncated_prefix", lambda b: b[:11], "truncated packed model"),
    ("truncated_header", lambda b: b[:40], r"truncated packed model \(header cut"),
    ("truncated_data", lambda b: b[:-7], r"truncated packed model \(data"),
    ("trailing_bytes", lambda b: b + b"\0" * 8, "data size mismatch"),
    ("bad_magic", lambda b: b"PK\x03\x04" + b[4:], "not a vprsearch packed model"),
    ("foreign_text", lambda b: b"name: forestsnet\nparams: {}\n", "not a vprsearch packed model"),
    ("newer_version", lambda b: b[:8] + struct.pack("<I", 3) + b[12:], "newer than this vprsearch reads"),
    ("version_zero", lambda b: b[:8] + struct.pack("<I", 0) + b[12:], "version 0 is unknown"),
    ("giant_header_length", lambda b: b[:12] + struct.pack("<I", 2**31) + b[16:], "over the .* byte limit"),
    ("header_not_json", lambda b: _pack(b"{not json", b""), r"corrupt packed model header \(not JSON"),
    ("header_not_utf8", lambda b: _pack(b'{"\xff": 1}', b""), r"corrupt packed model header \(not JSON"),
    ("header_deeply_nested", lambda b: _pack(b"[" * 100_000 + b"]" * 100_000, b""), "not JSON"),
    ("header_a_list", lambda b: _pack(b"[1, 2]", b""), "a JSON list, expected an object"),
    ("header_without_metadata", _edit(_drop("metadata")), "header has no 'metadata' key"),
    ("header_without_tensors", _edit(_drop("tensors")), "header has no 'tensors' key"),
    ("metadata_without_config", _edit(lambda h: h["metadata"].pop("config")), "metadata has no 'config'"),
    ("metadata_a_string", _edit(_set_meta("model", 7)), "metadata.model must be a string"),
    ("giant_width", _edit(_cfg(width=200000)), r"metadata\.config\.width = 200000 is out of bounds"),
    ("giant_depth", _edit(_cfg(depth=10**12)), r"metadata\.config\.depth = 1000000000000 is out of bounds"),
    ("giant_descriptor", _edit(_cfg(descriptor_dim=2**31)), r"metadata\.config\.descriptor_dim"),
    ("giant_image", _edit(_cfg(image_size=[4096, 4096])), r"metadata\.config\.image_size = \[4096, 4096\]"),
    ("giant_image_meta", _edit(_set_meta("image_size", [4096, 4096])), r"metadata\.image_size = \[4096, 4096\]"),
    (
        "huge_model_in_bounds",
        _edit(_cfg(width=4096, depth=50, image_size=[2048, 2048])),
        r"describes a forestsnet of [\d,]+ parameters, more than the [\d,]+-byte data section",
    ),
    ("unknown_config_key", _edit(_cfg(bogus=1)), r"cannot rebuild the model from its metadata \(unknown config"),
    ("tensor_nbytes_wrong", _edit(_tensor0(nbytes=3)), r"nbytes = 3, but"),
    ("tensor_past_the_data", _edit(_tensor0(offset=10**9)), r"offset = 1000000000 is out of bounds"),
    ("tensor_giant_shape", _edit(_tensor0(shape=[2**40, 2**40])), r"nbytes = \d+, but .* needs"),
    ("tensor_kind", _edit(_tensor0(kind="pickle")), r"kind = 'pickle' is not one of"),
    ("tensors_renamed", _edit(_tensor0(name="no.such.weight")), "tensors do not match the model"),
    ("data_nbytes_lies", _edit(lambda h: h.update(data_nbytes=h["data_nbytes"] + 8)), "truncated packed model"),
    ("crc_mismatch", _flip_data_byte, "CRC32 mismatch"),
    (
        "header_edited_bits_to_sign",
        lambda b: b.replace(b'"code": "bits"', b'"code": "sign"'),
        r"CRC32 mismatch: the header or the data was changed",
    ),
    ("eval_code_unknown", _edit(_set_meta("eval", {"code": "hash"})), r"eval\.code 'hash' is not one of"),
    ("eval_not_object", _edit(_set_meta("eval", [1])), "metadata 'eval' must be an object"),
    ("eval_batch_giant", _edit(_set_meta("eval", {"eval_batch_size": 10**9})), r"eval\.eval_batch_size"),
]


@pytest.fixture(scope="module")
def good_blob(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    torch.manual_seed(0)
    m = build_model("forestsnet", CONFIG, num_places=None)
    path = tmp_path_factory.mktemp("good") / "good.vprs"
    save_packed(m.eval(), path, META)
    blob = path.read_bytes()
    assert blob.count(b'"code": "bits"') == 1 and _pack(*_split(blob)) == blob  # the packer here is the spec's
    return blob


def _fake_run(root: Path, model_bytes: bytes | None, leaderboard: object | None = None) -> Path:
    run = root / "run"
    (run / "trials" / "3").mkdir(parents=True)
    if model_bytes is not None:
        (run / "trials" / "3" / "model.vprs").write_bytes(model_bytes)
    trial = {"number": 3, "status": "ok", "value": 0.5, "params": {}, "seed": 0}
    lb = {"run": {"name": "run", "score": "recall@1"}, "best": trial, "trials": [trial]}
    (run / "leaderboard.json").write_text(json.dumps(lb if leaderboard is None else leaderboard))
    return run


def _one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    """Run the CLI (an escaping exception fails the test: a traceback); return its one error line."""
    capsys.readouterr()
    rc = main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("vprsearch: error: "), (rc, out, err)
    assert "Traceback" not in err
    return lines[0]


def test_good_file_loads(tmp_path: Path, good_blob: bytes, capsys: pytest.CaptureFixture) -> None:
    """The base of every case is a file the CLI accepts."""
    run = _fake_run(tmp_path, good_blob)
    assert main(["export", str(run), "--out", str(tmp_path / "ok.vprs")]) == 0
    assert (tmp_path / "ok.vprs").is_file()


@pytest.mark.parametrize("command", ["export", "evaluate"])
@pytest.mark.parametrize("case, mutate, message", MODEL_CASES, ids=[c[0] for c in MODEL_CASES])
def test_bad_model_file(
    tmp_path: Path,
    good_blob: bytes,
    capsys: pytest.CaptureFixture,
    command: str,
    case: str,
    mutate: Callable[[bytes], bytes],
    message: str,
) -> None:
    bad = mutate(good_blob)
    t0 = time.perf_counter()
    if command == "export":
        run = _fake_run(tmp_path, bad)
        out_dir = tmp_path / "out"
        out_dir.mkdir()
        line = _one_line_exit_2(["export", str(run), "--out", str(out_dir / "robot.vprs")], capsys)
        assert list(out_dir.iterdir()) == []  # nothing written, no temp file left
        target = run / "trials" / "3" / "model.vprs"
    else:
        target = tmp_path / "bad.vprs"
        target.write_bytes(bad)
        report = tmp_path / "report.json"
        line = _one_line_exit_2(
            ["evaluate", str(target), "--data", str(tmp_path), "--data-format", "synthetic", "--json", str(report)],
            capsys,
        )
        assert not report.exists()
    assert str(target) in line, line
    assert re.search(message, line), line
    assert time.perf_counter() - t0 < 30  # refused, not attempted (a 4096x4096 model would take minutes)


def test_model_path_is_a_folder_or_missing(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    line = _one_line_exit_2(["evaluate", str(tmp_path), "--data", str(tmp_path), "--data-format", "synthetic"], capsys)
    assert "no leaderboard.json" in line
    line = _one_line_exit_2(
        ["evaluate", str(tmp_path / "nope.vprs"), "--data", str(tmp_path), "--data-format", "synthetic"], capsys
    )
    assert "model file not found" in line


# --------------------------------------------------------------------------- leaderboards
TRIAL = {
    "number": 1,
    "status": "ok",
    "params": {"lr": 0.1},
    "value": 0.5,
    "tiebreak_value": None,
    "seconds": 1.0,
    "repeat_of": None,
}
GOOD_LB = {
    "schema_version": 1,
    "run": {
        "name": "r",
        "space": {"name": "s"},
        "optimizer": {"name": "roa"},
        "score": "bcr",
        "direction": "maximize",
        "tiebreak": None,
        "seed": 0,
        "budget": 2,
    },
    "counts": {"trials": 1, "ok": 1, "failed": 0, "timeout": 0, "pruned": 0, "repeats": 0, "retries": 0, "running": 0},
    "best": TRIAL,
    "trials": [TRIAL],
}


def _lb(**over) -> dict:
    lb = json.loads(json.dumps(GOOD_LB))
    for k, v in over.items():
        lb[k] = v
    return lb


def _lb_without(*path: str) -> dict:
    lb = json.loads(json.dumps(GOOD_LB))
    block = lb
    for k in path[:-1]:
        block = block[k]
    del block[path[-1]]
    return lb


LEADERBOARD_CASES: list[tuple[str, bytes, str]] = [
    ("a_list", b"[]", "the top level is a list, expected an object"),
    ("a_string", b'"leaderboard"', "the top level is a string, expected an object"),
    ("empty_object", b"{}", "no 'run' key"),
    ("no_trials", json.dumps(_lb_without("trials")).encode(), "no 'trials' key"),
    ("trials_an_object", json.dumps(_lb(trials={"1": TRIAL})).encode(), "trials is an object, expected a list"),
    ("trial_a_string", json.dumps(_lb(trials=["trial 1"])).encode(), r"trials\[0\] is a string, expected a trial"),
    ("trial_without_number", json.dumps(_lb(trials=[{"status": "ok"}])).encode(), r"trials\[0\] has no 'number'"),
    (
        "trial_number_text",
        json.dumps(_lb(trials=[{**TRIAL, "number": "1"}])).encode(),
        r"trials\[0\]\.number is a string, expected an integer",
    ),
    (
        "trial_status_unknown",
        json.dumps(_lb(trials=[{**TRIAL, "status": "done"}])).encode(),
        r"trials\[0\]\.status is 'done'",
    ),
    ("trial_value_text", json.dumps(_lb(trials=[{**TRIAL, "value": "high"}])).encode(), r"trials\[0\]\.value"),
    ("best_a_list", json.dumps(_lb(best=[1])).encode(), "best is a list, expected a trial"),
    ("run_a_list", json.dumps(_lb(run=[])).encode(), "run is a list, expected an object"),
    ("run_without_score", json.dumps(_lb_without("run", "score")).encode(), "run has no 'score'"),
    ("space_a_string", json.dumps(_lb(run={**GOOD_LB["run"], "space": "s"})).encode(), r"run\.space is a string"),
    ("counts_missing_key", json.dumps(_lb_without("counts", "ok")).encode(), "counts has no 'ok'"),
    ("not_json", b"{trials: []}", "is not valid JSON"),
    ("not_utf8", b'{"run": "\xff"}', "not UTF-8"),
    ("deeply_nested", b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
]


LEADERBOARD_TEXT = {case: text for case, text, _ in LEADERBOARD_CASES}


def test_good_leaderboard_reads_and_shows(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from vprsearch.leaderboard.table import format_table

    (tmp_path / "leaderboard.json").write_text(json.dumps(GOOD_LB))
    assert "best: trial 1" in format_table(read_leaderboard(tmp_path))  # a run folder or the file
    assert read_leaderboard(tmp_path / "leaderboard.json") == GOOD_LB
    assert main(["leaderboard", str(tmp_path)]) == 0


@pytest.mark.parametrize("case, text, message", LEADERBOARD_CASES, ids=[c[0] for c in LEADERBOARD_CASES])
def test_bad_leaderboard_shape(tmp_path: Path, case: str, text: bytes, message: str) -> None:
    f = tmp_path / "leaderboard.json"
    f.write_bytes(text)
    with pytest.raises(LeaderboardError) as err:
        read_leaderboard(tmp_path)
    line = str(err.value)
    assert "\n" not in line and line.startswith(str(f)), line
    assert re.search(message, line), line


@pytest.mark.parametrize("case", ["a_list", "no_trials", "trial_a_string"])
def test_bad_leaderboard_cli(tmp_path: Path, capsys: pytest.CaptureFixture, case: str) -> None:
    text = LEADERBOARD_TEXT[case]
    (tmp_path / "leaderboard.json").write_bytes(text)
    line = _one_line_exit_2(["leaderboard", str(tmp_path)], capsys)
    assert str(tmp_path / "leaderboard.json") in line


EXPORT_LB_CASES = [
    "a_list",
    "trials_an_object",
    "trial_a_string",
    "trial_without_number",
    "trial_number_text",
    "best_a_list",
    "run_a_list",
    "not_json",
    "not_utf8",
]


@pytest.mark.parametrize("case", EXPORT_LB_CASES)
def test_export_of_a_run_with_a_bad_leaderboard(
    tmp_path: Path, good_blob: bytes, capsys: pytest.CaptureFixture, case: str
) -> None:
    run = _fake_run(tmp_path, good_blob)
    (run / "leaderboard.json").write_bytes(LEADERBOARD_TEXT[case])
    line = _one_line_exit_2(["export", str(run), "--out", str(tmp_path / "o.vprs")], capsys)
    assert str(run / "leaderboard.json") in line and not (tmp_path / "o.vprs").exists()


# --------------------------------------------------------------------------- space files
GOOD_SPACE = """name: demo
objective: {function: sphere}
params:
  x: {type: float, low: -1.0, high: 1.0, size: 2}
"""
BOMB = "fixed:\n  a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"  {chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(8)
)

SPACE_CASES: list[tuple[str, bytes, str]] = [
    (
        "duplicate_top_key",
        (GOOD_SPACE + "name: again\n").encode(),
        r"not valid YAML at line 5: duplicate key 'name' \(first at line 1\)",
    ),
    (
        "duplicate_param_key",
        GOOD_SPACE.replace("size: 2}", "size: 2}\n  x: {type: float, low: 0, high: 1}").encode(),
        r"line 5: duplicate key 'x' \(first at line 4\)",
    ),
    ("duplicate_flow_key", GOOD_SPACE.replace("low: -1.0,", "low: -1.0, low: 0.0,").encode(), r"duplicate key 'low'"),
    ("alias_bomb_in_fixed", (GOOD_SPACE + BOMB).encode(), r"expands to more than 100000 values .*alias bomb"),
    (
        "many_aliases",
        (GOOD_SPACE + "fixed:\n  a: &a 1\n  b: [" + ", ".join(["*a"] * 150) + "]\n").encode(),
        r"more than 100 aliases",
    ),
    ("recursive_alias", (GOOD_SPACE + "fixed:\n  a: &a [1, *a]\n").encode(), "recursive alias"),
    ("deep_nesting", (GOOD_SPACE + "fixed:\n  a: " + "[" * 5000 + "]" * 5000 + "\n").encode(), "nested more than 100"),
    ("latin1", GOOD_SPACE.replace("demo", "d\xe9mo").encode("latin-1"), r"not UTF-8 text \(byte 0xe9 at offset 7\)"),
    ("utf16", GOOD_SPACE.encode("utf-16"), r"not UTF-8 text \(byte 0xff at offset 0\)"),
    ("binary", bytes(range(256)), "not UTF-8 text"),
]


def test_good_space_and_merge_keys_load(tmp_path: Path) -> None:
    from vprsearch.space.core import Space

    f = tmp_path / "ok.yaml"
    f.write_text(GOOD_SPACE + "fixed:\n  base: &b {u: 1, v: 2}\n  ext: {<<: *b, v: 3}\n")
    s = Space.from_yaml(f)  # a merge key may be overridden: not a duplicate
    assert s.fixed["ext"] == {"u": 1, "v": 3} and s.fixed["base"] == {"u": 1, "v": 2}


@pytest.mark.parametrize("case, text, message", SPACE_CASES, ids=[c[0] for c in SPACE_CASES])
def test_bad_space_file(tmp_path: Path, capsys: pytest.CaptureFixture, case: str, text: bytes, message: str) -> None:
    f = tmp_path / "space.yaml"
    f.write_bytes(text)
    run_dir = tmp_path / "run"
    t0 = time.perf_counter()
    line = _one_line_exit_2(["run", "--space", str(f), "--run-dir", str(run_dir)], capsys)
    assert time.perf_counter() - t0 < 10  # fails fast (the alias bomb does not expand)
    assert str(f) in line and re.search(message, line), line
    assert not run_dir.exists()
