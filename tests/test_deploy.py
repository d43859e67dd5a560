"""Export a run's model, load it, evaluate it on a whole folder (vprsearch/deploy/)."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from vprsearch import __version__
from vprsearch.data.norm import normalize
from vprsearch.deploy.eval_sets import load_eval_set
from vprsearch.deploy.model import DeployError, load_model
from vprsearch.deploy.records import evaluate_main, evaluate_run_or_model, export_main, export_trial
from vprsearch.vpr.build import build_model
from vprsearch.vpr.codes import encode as encode_codes
from vprsearch.vpr.packed import read_packed_header, save_packed

H = W = 32
FORESTS = {"depth": 18, "width": 8, "stem": "small", "image_size": [H, W], "descriptor_dim": 64, "mixer_layers": 1}
CAPS = {
    "depth": 2,
    "width": 8,
    "descriptor_dim": 32,
    "capsule_dim": 8,
    "primary_types": 2,
    "primary_grid": 2,
    "downsample": 1,
    "activation_binarizer": "ste_sign",
    "weight_binarizer": "ste_sign",
}
MODELS = {"forestsnet": FORESTS, "capsnet": CAPS}


def _model(name: str) -> torch.nn.Module:
    torch.manual_seed(0)
    m = build_model(name, MODELS[name], num_places=4)
    m.train()
    m(normalize(torch.randint(0, 256, (8, 3, H, W), dtype=torch.uint8)))  # move BatchNorm stats off init
    return m.eval()


def _fake_run(
    root: Path, name: str = "forestsnet", code: str = "float", keep: bool = True
) -> tuple[Path, torch.nn.Module]:
    """A run folder with trials/3/model.vprs (as the VPR trial writes it) and a leaderboard."""
    m = _model(name)
    run = root / "forestsnet-roa-s0-20260101-000000"
    metrics = {"recall@1": 0.75, "size_mib": 0.0123}
    if keep:
        (run / "trials" / "3").mkdir(parents=True)
        meta = {
            "model": name,
            "config": MODELS[name],
            "eval": {"code": code, "minkowski_p": 2.0, "eval_batch_size": 64},
            "image_size": [H, W],
            "normalisation": "imagenet",
            "metrics": metrics,
        }
        save_packed(m, run / "trials" / "3" / "model.vprs", meta)
    else:
        run.mkdir(parents=True)
    trial = {
        "number": 3,
        "params": {"width": 8},
        "seed": 12,
        "status": "ok",
        "value": 0.75,
        "tiebreak_value": None,
        "metrics": metrics,
    }
    lb = {
        "schema_version": 1,
        "run": {
            "name": run.name,
            "dir": str(run),
            "space": {"name": "forestsnet", "fingerprint": "0123456789abcdef", "file": None},
            "score": "recall@1",
            "direction": "maximize",
            "tiebreak": None,
            "optimizer": {"name": "roa"},
        },
        "best": trial,
        "trials": [trial, {"number": 1, "status": "failed", "value": None, "reason": "NaN loss"}],
    }
    (run / "leaderboard.json").write_text(json.dumps(lb))
    return run, m


def _direct(m: torch.nn.Module, images: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return m(normalize(images))  # [N, D]


# --------------------------------------------------------------------------- export / load
@pytest.mark.parametrize("name", ["forestsnet", "capsnet"])
def test_export_then_load_is_bit_identical(tmp_path: Path, name: str) -> None:
    run, m = _fake_run(tmp_path, name)
    r = export_trial(run, "best", tmp_path / "out" / "robot.vprs")
    dm = load_model(r["path"])
    assert not dm.model.training and dm.image_size == (H, W) and dm.code == "float"
    x = torch.randint(0, 256, (5, 3, H, W), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    assert torch.equal(torch.from_numpy(dm.encode(x)), _direct(m, x))
    # the data section (weights, before the 4-byte CRC trailer) is byte-identical to the trial's file
    a, b = (run / "trials/3/model.vprs").read_bytes(), Path(r["path"]).read_bytes()
    na = read_packed_header(run / "trials/3/model.vprs")["data_nbytes"]
    assert a[-4 - na : -4] == b[-4 - na : -4] and a[-4:] != b[-4:]  # new header, new trailer


def test_export_metadata_and_main(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run, _ = _fake_run(tmp_path)
    assert export_main(str(run), "3", str(tmp_path)) == 0  # a folder: <run>-trial3.vprs inside
    out = tmp_path / f"{run.name}-trial3.vprs"
    assert f"exported trial 3 of run {run.name}" in capsys.readouterr().out
    meta = read_packed_header(out)["metadata"]
    assert meta["vprsearch_version"] == __version__
    assert meta["architecture"] == {"model": "forestsnet", "config": FORESTS}
    assert meta["binarizers"] == {} and meta["code"] == "float" and meta["image_size"] == [H, W]
    src = meta["source"]
    assert (src["run"], src["trial"], src["value"], src["score"]) == (run.name, 3, 0.75, "recall@1")
    assert src["space"]["fingerprint"] == "0123456789abcdef" and src["metrics"]["size_mib"] == 0.0123
    assert src["is_best"]
    # binarizers recorded when the config names them
    meta_caps = export_trial(_fake_run(tmp_path / "c", "capsnet")[0], 3, tmp_path / "c.vprs")["metadata"]
    assert meta_caps["binarizers"] == {"activation_binarizer": "ste_sign", "weight_binarizer": "ste_sign"}


def test_encode_resizes_lists_and_codes(tmp_path: Path) -> None:
    run, m = _fake_run(tmp_path, code="sign")
    dm = load_model(run / "trials/3/model.vprs")
    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 256, (48, 40, 3), dtype=np.uint8) for _ in range(3)]
    resized = np.stack([cv2.resize(im, (W, H), interpolation=cv2.INTER_AREA) for im in imgs])  # [3, H, W, 3]
    want = _direct(m, torch.from_numpy(resized.transpose(0, 3, 1, 2).copy()))
    got = dm.encode(imgs)
    assert got.dtype == np.float32 and torch.equal(torch.from_numpy(got), want)
    codes = dm.codes(imgs)
    assert codes.shape == (3, 64 // 8) and np.array_equal(codes, encode_codes(want.numpy(), "sign"))
    with pytest.raises(DeployError, match="uint8"):
        dm.encode(torch.zeros(2, 3, H, W))


# --------------------------------------------------------------------------- bad files
def _trial_blob(tmp_path: Path) -> bytes:
    run, _ = _fake_run(tmp_path)
    return (run / "trials/3/model.vprs").read_bytes()


@pytest.mark.parametrize(
    "case, message",
    [
        ("newer", "newer than this vprsearch reads"),
        ("truncated", "truncated"),
        ("flipped", "CRC32 mismatch"),
        ("extra", "data size mismatch"),
        ("header", "tensors do not match"),
        ("edited", "CRC32 mismatch: the header or the data was changed"),
        ("foreign", "not a vprsearch packed model"),
        ("missing", "model file not found"),
    ],
)
def test_bad_model_files(tmp_path: Path, case: str, message: str) -> None:
    blob = bytearray(_trial_blob(tmp_path))
    magic, version, jlen = struct.unpack_from("<8sII", blob)
    if case == "newer":
        struct.pack_into("<I", blob, 8, version + 1)
    elif case == "truncated":
        blob = blob[:-7]
    elif case == "flipped":
        blob[-1] ^= 0xFF
    elif case == "extra":
        blob += b"\0" * 8
    elif case in ("header", "edited"):  # a header naming a tensor the payload / model does not have
        header = json.loads(blob[16 : 16 + jlen])
        header["tensors"][0]["name"] = "no.such.weight"
        new = json.dumps(header).encode().ljust(jlen)  # same length keeps the data offset
        assert len(new) == jlen
        blob[16 : 16 + jlen] = new
        if case == "header":  # crafted: the CRC32 trailer (format v2) recomputed
            blob[-4:] = struct.pack("<I", zlib.crc32(bytes(blob[:-4])))
    elif case == "foreign":
        blob = bytearray(cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes())
    path = tmp_path / "bad.vprs"
    if case != "missing":
        path.write_bytes(bytes(blob))
    with pytest.raises(DeployError, match=message) as err:
        load_model(path)
    assert str(path) in str(err.value) and isinstance(err.value, ValueError)


def test_run_without_kept_model_or_unknown_trial(tmp_path: Path) -> None:
    run, _ = _fake_run(tmp_path, keep=False)
    with pytest.raises(DeployError, match="kept no model for trial 3.*--keep-models"):
        export_trial(run, "best", tmp_path / "o.vprs")
    with pytest.raises(DeployError, match="trial 1 .*status failed: NaN loss.*--keep-models"):
        export_trial(run, 1, tmp_path / "o.vprs")
    with pytest.raises(DeployError, match=r"trial 99 is not in run .*\(trials: 1\.\.3\)"):
        export_trial(run, "99", tmp_path / "o.vprs")
    with pytest.raises(DeployError, match="'best' or a trial number"):
        export_trial(run, "last", tmp_path / "o.vprs")
    with pytest.raises(DeployError, match="no leaderboard.json"):
        export_trial(tmp_path, "best", tmp_path / "o.vprs")


# --------------------------------------------------------------------------- evaluate
def _write(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))  # PNG: lossless


def _frames(n: int, seed: int = 0) -> np.ndarray:
    """n distinct smooth-ish RGB frames uint8 [n, H, W, 3]."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (n, 8, 8, 3), dtype=np.uint8)
    return np.stack([cv2.resize(s, (W, H), interpolation=cv2.INTER_LINEAR) for s in small])


def _sequence(root: Path, summer: np.ndarray, winter: np.ndarray) -> Path:
    for i, (s, w) in enumerate(zip(summer, winter)):
        _write(root / "summer" / f"frame{i:03d}.png", s)
        _write(root / "winter" / f"frame{i:03d}.png", w)
    return root


def _jitter_top1(monkeypatch: pytest.MonkeyPatch) -> list[np.ndarray]:
    """Make ``evaluate.search`` lower each top-1 confidence by a few float32 ulps, as another
    CPU's BLAS / faiss kernel may round it: query q by min(|top-1 index - q|, 3) ulps, so
    the wrong matches of the permuted sequence sit lowest (the worst order rounding can
    give: an exact comparison then reports precision 1.0 at 100 % recall, not Recall@1).
    Returns the jittered top-1 columns."""
    import vprsearch.vpr.evaluate as ev

    real, seen = ev.search, []

    def search(*a, **k):
        idx, conf, sec = real(*a, **k)
        conf = conf.copy()
        top = conf[:, 0].astype(np.float32)
        for q in range(len(top)):
            for _ in range(min(abs(int(idx[q, 0]) - q), 3)):
                top[q] = np.nextafter(top[q], np.float32(-np.inf))
        conf[:, 0] = top
        seen.append(conf[:, 0])
        return idx, conf, sec

    monkeypatch.setattr(ev, "search", search)
    return seen


@pytest.mark.parametrize("jitter", [False, True])
def test_recall_by_hand_on_permuted_sequence(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, jitter: bool) -> None:
    """Winter frame i is summer frame perm[i] exactly: its top-1 is db perm[i] (identical
    descriptor, cosine 1), correct iff |perm[i] - i| <= tolerance. All 8 top-1 confidences
    are one tie, so precision at 100 % recall is Recall@1. The cosines are 1 only up to
    the kernel's rounding; ``jitter`` lowers them by up to 3 float32 ulps (an exact
    comparison would split the tie) and the result must not change."""
    seen = _jitter_top1(monkeypatch) if jitter else None
    run, _ = _fake_run(tmp_path)
    frames = _frames(8)
    perm = np.array([0, 1, 3, 2, 7, 5, 6, 4])
    root = _sequence(tmp_path / "seq", frames, frames[perm])
    for tol, r1 in ((0, 4 / 8), (1, 6 / 8), (3, 8 / 8)):
        res = evaluate_run_or_model(run, root, "sequence", tolerance=tol)
        assert res["recall@1"] == r1
        assert res["precision_at_recall"]["100"] == pytest.approx(r1)  # every query answered
        assert (res["num_database"], res["num_queries"], res["trial"]) == (8, 8, 3)
        assert res["recall@1_by_condition"] == {"winter": r1}
    assert res["recall@5"] == 1.0 and res["bytes_per_descriptor"] == 64 * 4 and res["code"] == "float"
    if jitter:
        assert np.unique(seen[-1]).size > 1 and np.allclose(seen[-1], 1.0, atol=1e-5)


def test_evaluate_matches_numpy_by_hand(tmp_path: Path) -> None:
    """Noisy winter frames: descriptors computed directly, recalls and AUC-PR with numpy."""
    run, m = _fake_run(tmp_path)
    n, tol = 24, 1
    summer = _frames(n, seed=1)
    noise = np.random.default_rng(2).normal(0, 40, summer.shape)
    winter = np.clip(summer.astype(float) * 0.7 + noise, 0, 255).astype(np.uint8)
    root = _sequence(tmp_path / "seq", summer, winter)
    res = evaluate_run_or_model(
        run / "trials/3/model.vprs", root, "sequence", queries="winter", database="summer", tolerance=tol
    )
    to_t = lambda a: torch.from_numpy(a.transpose(0, 3, 1, 2).copy())  # noqa: E731
    db = _direct(m, to_t(summer)).double().numpy()
    q = _direct(m, to_t(winter)).double().numpy()
    sim = q @ db.T  # [n, n] cosine (unit descriptors)
    order = np.argsort(-sim, axis=1)
    srt = np.sort(sim, axis=1)[:, ::-1]
    assert np.all(srt[:, :21] - srt[:, 1:22] > 1e-5)  # no near-ties: faiss must rank the same
    hits = np.abs(order - np.arange(n)[:, None]) <= tol  # [n, n] positive at rank j
    for k in (1, 5, 10, 20):
        assert res[f"recall@{k}"] == pytest.approx(hits[:, :k].any(1).mean(), abs=1e-12)
    # PR from top-1 confidence: accept the most confident t queries
    conf, correct = sim[np.arange(n), order[:, 0]], hits[:, 0]
    # no two top-1 confidences near a tie: float32 kernels (faiss) and float64 numpy order them alike
    assert np.all(np.diff(np.sort(conf)) > 1e-5)
    c = correct[np.argsort(-conf)]
    tp = np.cumsum(c)
    prec, rec = tp / np.arange(1, n + 1), tp / c.sum()
    auc = float(np.sum(np.diff(np.r_[0.0, rec]) * prec))
    assert res["auc_pr"] == pytest.approx(auc, abs=1e-9)
    assert res["precision_at_recall"]["0"] == pytest.approx(prec.max())
    assert 0 < res["recall@1"] < 1  # a case that could be wrong both ways


def test_evaluate_main_json_strict(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run, _ = _fake_run(tmp_path)
    frames = _frames(6)
    root = _sequence(tmp_path / "seq", frames, frames)
    assert evaluate_main(str(run), "best", str(root), "sequence", None, None, 0, True, None) == 0
    res = json.loads(capsys.readouterr().out, parse_constant=lambda s: pytest.fail(f"non-strict JSON {s}"))
    assert res["recall@1"] == 1.0 and res["num_queries"] == 6
    out = tmp_path / "r.json"
    assert evaluate_main(str(run), "3", str(root), "sequence", "winter", "summer", 0, True, str(out)) == 0
    text = capsys.readouterr().out
    assert "R@1 1.000" in text and f"wrote {out}" in text
    assert json.loads(out.read_text())["recall@1"] == 1.0
    with pytest.raises(DeployError, match="does not apply to the 'vprbench'"):
        evaluate_run_or_model(run, root, "vprbench", tolerance=3)
    with pytest.raises(DeployError, match="not one of"):
        evaluate_run_or_model(run, root, "kitti")


def test_whole_folder_other_layouts(tmp_path: Path) -> None:
    """Every image of the folder is evaluated (split (0, 0, 1)), positives by each layout's rule."""
    f = _frames(4, seed=5)
    # utm: db at x = 0, 100, 200; queries at 5 (-> db 0), 195 (-> db 2), 500 (none: dropped)
    for i, x in enumerate((0, 100, 200)):
        _write(tmp_path / "utm" / "database" / f"@{x}@0@{i}@.png", f[i])
    for i, x in enumerate((5, 195, 500)):
        _write(tmp_path / "utm" / "queries" / f"@{x}@0@{i}@.png", f[i])
    ev, info = load_eval_set(tmp_path / "utm", "utm", (H, W))
    assert len(ev.database) == 3 and [p.tolist() for p in ev.positives] == [[0], [2]]
    assert info["dropped_queries"] == 1
    ev, _ = load_eval_set(tmp_path / "utm", "utm", (H, W), tolerance=150)  # radius 150 m
    assert [p.tolist() for p in ev.positives] == [[0, 1], [1, 2]]
    # places: 3 places x 2 images; the first (name order) is the database image
    for p in range(3):
        for k in range(2):
            _write(tmp_path / "places" / f"place{p}" / f"img{k}.png", f[p + k])
    ev, _ = load_eval_set(tmp_path / "places", "places", (H, W))
    assert (len(ev.database), len(ev.queries)) == (3, 3)
    assert sorted(ev.database_names) == [f"place{p}/img0.png" for p in range(3)]
    for qn, pos in zip(ev.query_names, ev.positives):  # the positive is the same place's database image
        assert ev.database_names[int(pos[0])].split("/")[0] == qn.split("/")[0]
    # vprbench: 4 queries / 4 refs, query i matches ref i
    for i in range(4):
        _write(tmp_path / "vb" / "query" / f"{i:03d}.png", f[i])
        _write(tmp_path / "vb" / "ref" / f"{i:03d}.png", f[i])
    gt = np.empty((4, 2), dtype=object)
    for i in range(4):
        gt[i, 0], gt[i, 1] = i, [i]
    np.save(tmp_path / "vb" / "ground_truth_new.npy", gt, allow_pickle=True)
    ev, _ = load_eval_set(tmp_path / "vb", "vprbench", (H, W))
    assert (len(ev.database), len(ev.queries)) == (4, 4) and [p.tolist() for p in ev.positives] == [
        [i] for i in range(4)
    ]
    assert torch.equal(ev.database, ev.queries)
    # sequence: no gap frames dropped at the start (the readers' val/test gap)
    _sequence(tmp_path / "seq", f, f)
    ev, _ = load_eval_set(tmp_path / "seq", "sequence", (H, W), tolerance=2)
    assert len(ev.database) == 4 and ev.positives[0].tolist() == [0, 1, 2]
    with pytest.raises(DeployError, match="folder not found"):
        load_eval_set(tmp_path / "nope", "utm", (H, W))


def test_a_registered_format_needs_no_branch_in_evaluate(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """docs/architecture.md 5.3's ``pairs`` reader, registered in data.formats only: evaluate
    maps --queries / --database to its queries_dir / database_dir and refuses --tolerance."""
    from vprsearch.data import loader
    from vprsearch.data.formats import base as formats, qdb, readers

    def read_pairs(path, size, split=formats.DEFAULT_SPLIT, database_dir="database", queries_dir="queries"):
        root = Path(path)
        dfiles, qfiles = formats.list_images(root / database_dir), formats.list_images(root / queries_dir)
        index = {p.stem: i for i, p in enumerate(dfiles)}
        positives = [np.array([index[p.stem]] if p.stem in index else [], np.int64) for p in qfiles]
        info = {"format": "pairs", "queries_total": len(qfiles), "database_total": len(dfiles)}
        return qdb._qdb_output(
            formats.read_images(qfiles, size),
            formats.read_images(dfiles, size),
            [f"{queries_dir}/{p.name}" for p in qfiles],
            [f"{database_dir}/{p.name}" for p in dfiles],
            positives,
            lambda q, p: p[0],
            split,
            info,
            [*qfiles, *dfiles],
        )

    monkeypatch.setitem(readers.READERS, "pairs", read_pairs)
    monkeypatch.setitem(loader.FORMAT_OPTIONS, "pairs", {"split", "database_dir", "queries_dir"})
    f = _frames(3, seed=7)
    for i in range(3):
        _write(tmp_path / "pairs" / "db" / f"{i}.png", f[i])
        _write(tmp_path / "pairs" / "q" / f"{2 - i}.png", f[i])
    ev, info = load_eval_set(tmp_path / "pairs", "pairs", (H, W), queries="q", database="db")
    assert (len(ev.database), len(ev.queries)) == (3, 3) and info["format"] == "pairs"
    assert [p.tolist() for p in ev.positives] == [[0], [1], [2]]  # same stem
    with pytest.raises(DeployError, match="tolerance does not apply to the 'pairs' format"):
        load_eval_set(tmp_path / "pairs", "pairs", (H, W), tolerance=2)


def test_evaluate_synthetic_test_split(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    run, _ = _fake_run(tmp_path)
    res = evaluate_run_or_model(run, None, "synthetic", queries="winter", data_options={"places": 8})
    # places 8, the synthetic default split (0.2, 0.4, 0.4): test = 3 places; one query condition
    assert (res["num_database"], res["num_queries"]) == (3, 3)
    assert res["data"]["split"] == "test" and 0.0 <= res["recall@1"] <= 1.0


def test_whole_corridor_real_data(tmp_path: Path) -> None:
    """Real VPR-Bench folder (skipped when ../shared/datasets is absent): all 111 + 111 images."""
    import os

    data = Path(os.environ.get("VPRSEARCH_DATA", Path(__file__).resolve().parents[2] / "shared" / "datasets"))
    if not (data / "corridor" / "ground_truth_new.npy").is_file():
        pytest.skip(f"corridor data not found under {data}")
    run, _ = _fake_run(tmp_path)
    res = evaluate_run_or_model(run, data / "corridor", "vprbench")
    assert (res["num_database"], res["num_queries"], res["dropped_queries"]) == (111, 111, 0)
    assert res["recall@1"] <= res["recall@5"] <= res["recall@10"] <= res["recall@20"]
