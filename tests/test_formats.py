"""Readers of the standard layouts on tiny fixtures written into tmp_path, plus the real sets."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from vprsearch.data.formats.base import DataError
from vprsearch.data.formats.qdb import read_utm, read_vprbench
from vprsearch.data.formats.readers import read_places
from vprsearch.data.formats.sequence import read_sequence
from vprsearch.data.loader import load_data
from vprsearch.data.safe_pickle import UnsafePickleError, load_npy
from vprsearch.vpr.baselines import raw_pixel_descriptors

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VPRSEARCH_DATA", REPO.parent / "shared" / "datasets"))


def write_image(path: Path, seed: int, dark: bool = False, size=(12, 16)) -> None:
    """A small random colour image (BGR on disk); ``dark`` -> every pixel below 5."""
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 5 if dark else 256, size=(*size, 3), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def make_sequence(root: Path, n: int = 20, dark: dict | None = None) -> Path:
    dark = dark or {}
    for c in ("summer", "winter"):
        for i in range(n):
            write_image(
                root / c / f"images-{10 * (i + 1):05d}.png",
                seed=1000 * (c == "winter") + i,
                dark=(c, i) in dark.items() or dark.get(i) == c,
            )
    return root


def raw_pixel_recall1(database: np.ndarray, queries: np.ndarray, positives) -> float:
    """Raw-pixel baseline (vprsearch.vpr.baselines): grey 32x16, z-normalised, cosine; Recall@1."""
    top = np.argmax(raw_pixel_descriptors(queries) @ raw_pixel_descriptors(database).T, axis=1)
    return float(np.mean([t in p for t, p in zip(top, positives)]))


# --------------------------------------------------------------------------- sequence
def test_sequence_positives_dark_frames_and_sections(tmp_path):
    # 20 frames -> sections [0, 12), [12, 16), [16, 20). Frame 14 is dark in winter and
    # frame 3 in summer: both are dropped from database, queries and training.
    root = make_sequence(tmp_path / "seq", dark={14: "winter", 3: "summer"})
    out = read_sequence(root, (12, 16), tolerance=2, gap=0, drop_dark=10, place_frames=1)
    val, test = out.val, out.test
    assert val.database_names == [f"summer/images-{10 * (i + 1):05d}.png" for i in (12, 13, 15)]
    assert val.query_names == [f"winter/images-{10 * (i + 1):05d}.png" for i in (12, 13, 15)]
    # |frame - frame_q| <= 2 within the section's kept frames, worked by hand:
    assert [p.tolist() for p in val.positives] == [[0, 1], [0, 1, 2], [1, 2]]
    assert [p.tolist() for p in test.positives] == [[0, 1, 2], [0, 1, 2, 3], [0, 1, 2, 3], [1, 2, 3]]
    assert out.info["dropped_dark"] == 2
    # Train: frames 0..11 minus 3, both conditions, one place per frame.
    assert out.train.images.shape == (22, 12, 16, 3) and out.train.num_places == 11
    # default place_frames = 2 * tolerance + 1 = 5: frames 0-4, 5-9, 10-11 (3 dropped)
    grouped = read_sequence(root, (12, 16), tolerance=2, gap=0, drop_dark=10)
    assert grouped.train.num_places == 3
    assert grouped.train.labels.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 1, 2, 2] * 2
    assert out.train.labels.tolist() == list(range(11)) * 2
    # Route position and condition (0 = database) of every training image.
    assert out.train.positions.tolist() == [0, 1, 2, 4, 5, 6, 7, 8, 9, 10, 11] * 2
    assert out.train.conditions.tolist() == [0] * 11 + [1] * 11
    # Pixels are the files' pixels, converted BGR -> RGB.
    bgr = cv2.imread(str(root / "winter" / "images-00130.png"))
    np.testing.assert_array_equal(val.queries[0], bgr[..., ::-1])


def test_sequence_default_gap_and_place_frames(tmp_path):
    root = make_sequence(tmp_path / "seq")
    out = read_sequence(root, (6, 8), tolerance=1, place_frames=4)  # gap defaults to tolerance = 1
    assert [n.split("/")[1] for n in out.val.database_names] == [f"images-{10 * (i + 1):05d}.png" for i in (13, 14, 15)]
    assert len(out.test.database_names) == 3  # frame 16 is the gap
    assert out.train.labels.tolist() == [0] * 4 + [1] * 4 + [2] * 4 + [0] * 4 + [1] * 4 + [2] * 4
    assert out.val.query_conditions == ["winter"] * 3


def test_sequence_errors_name_the_path(tmp_path):
    root = make_sequence(tmp_path / "seq", n=6)
    with pytest.raises(DataError, match="spring"):
        read_sequence(root, (6, 8), queries="spring")  # missing folder
    (root / "autumn").mkdir()
    with pytest.raises(DataError, match=r"no images .*autumn"):
        read_sequence(root, (6, 8), queries="autumn")  # empty folder
    os.remove(root / "winter" / "images-00060.png")
    with pytest.raises(DataError, match=r"winter has 5 images .*summer has 6") as e:
        read_sequence(root, (6, 8))  # mismatched counts
    assert "images-00060.png" in str(e.value)
    (root / "winter" / "images-00060.png").write_bytes(b"not a png at all")
    with pytest.raises(DataError, match=r"cannot read image .*winter.images-00060\.png"):
        read_sequence(root, (6, 8))  # unreadable image


def _separated(out, tolerance: int) -> None:
    """No evaluated frame is within ``tolerance`` positions of a frame of another section."""
    frame = lambda name: int(name.split("-")[1].split(".")[0]) // 10 - 1
    sections = [
        set(out.train.positions.tolist()),
        {frame(n) for n in out.val.database_names},
        {frame(n) for n in out.test.database_names},
    ]
    for s in (1, 2):
        others = np.array(sorted(set().union(*(sections[t] for t in range(3) if t != s))))
        for p in sections[s]:
            assert np.abs(others - p).min() > tolerance, (s, p)


def test_sequence_blocks_worked_by_hand(tmp_path):
    # 40 frames, block_frames 20 cut 60/20/20: train [0, 12) val [12, 16) test [16, 20), then
    # train [20, 32) val [32, 36) test [36, 40). gap = tolerance = 2 frames at the start of
    # every block after the first: val 14, 15, 34, 35; test 18, 19, 38, 39; train 0-11, 22-31.
    root = make_sequence(tmp_path / "seq", n=40, dark={14: "winter"})
    out = read_sequence(root, (6, 8), tolerance=2, split="blocks", block_frames=20)
    fname = lambda i: f"images-{10 * (i + 1):05d}.png"
    assert out.val.database_names == [f"summer/{fname(i)}" for i in (14, 15, 34, 35)]
    assert out.test.query_names == [f"winter/{fname(i)}" for i in (18, 19, 38, 39)]
    assert [p.tolist() for p in out.val.positives] == [[0, 1], [0, 1], [2, 3], [2, 3]]
    assert out.train.positions.tolist() == [*range(12), *range(22, 32)] * 2
    # places of 5 frames per train block, counted from its first frame after the gap
    assert out.train.labels.tolist() == ([0] * 5 + [1] * 5 + [2] * 2 + [3] * 5 + [4] * 5) * 2
    assert out.train.num_places == 5
    _separated(out, 2)
    i = out.info
    assert (i["split_mode"], i["block_frames"], i["blocks"]) == ("blocks", 20, {"train": 2, "val": 2, "test": 2})
    assert i["section_frames"] == {"train": 22, "val": 4, "test": 4} and i["gap_frames"] == 10
    # frame 14 is dark in winter: a quarter of val, nothing elsewhere; not dropped by default
    assert i["dark_threshold"] == 10.0 and i["dark_fraction"] == {"train": 0.0, "val": 0.25, "test": 0.0}
    assert i["dropped_dark"] == 0
    dropped = read_sequence(
        root, (6, 8), tolerance=2, split_mode="blocks", split=(0.6, 0.2, 0.2), block_frames=20, drop_dark=10
    )
    assert dropped.info["dropped_dark"] == 1 and len(dropped.val.queries) == 3
    assert dropped.info["dark_fraction"]["val"] == 0.25  # measured before the drop


def test_sequence_blocks_default_size_and_contiguous_default(tmp_path):
    root = make_sequence(tmp_path / "seq", n=40)
    # default: max(ceil(40 / 10), smallest cycle whose 60/20/20 blocks exceed the gap of 2) = 14
    out = read_sequence(root, (6, 8), tolerance=2, split="blocks")
    # cycles [0, 14), [14, 28), [28, 40): the last test block (frame 39) lies in its gap
    assert out.info["block_frames"] == 14 and out.info["blocks"] == {"train": 3, "val": 3, "test": 2}
    _separated(out, 2)
    # the default is the contiguous cut of earlier versions
    plain = read_sequence(root, (6, 8), tolerance=2)
    assert plain.info["split_mode"] == "contiguous" and plain.info["block_frames"] is None
    assert plain.val.database_names == [f"summer/images-{10 * (i + 1):05d}.png" for i in (26, 27, 28, 29, 30, 31)]
    _separated(plain, 2)


def test_sequence_split_bad_input(tmp_path):
    root = make_sequence(tmp_path / "seq", n=40)
    bad = [
        (
            {"split": "zigzag"},
            r"split must be 3 fractions \(train, val, test\) or one of \['contiguous', 'blocks'\], got 'zigzag'",
        ),
        ({"split_mode": "zigzag"}, r"split_mode must be one of \['contiguous', 'blocks'\], got 'zigzag'"),
        ({"split": "blocks", "block_frames": 0}, r"block_frames must be an integer >= 1, got 0"),
        ({"split": "blocks", "block_frames": 2.5}, r"block_frames must be an integer >= 1, got 2.5"),
        (
            {"split": "blocks", "block_frames": 5},
            r"block_frames=5 cuts blocks of \[3, 1, 1\] .* use block_frames >= 14",
        ),
        ({"block_frames": 20}, r"block_frames is used only with split_mode 'blocks'"),
        ({"split": "blocks", "split_mode": "contiguous"}, r"disagree"),
        ({"gap": -1}, r"gap must be >= 0"),
    ]
    for kwargs, message in bad:
        with pytest.raises(ValueError, match=message):
            read_sequence(root, (6, 8), tolerance=2, **kwargs)


# --------------------------------------------------------------------------- vprbench
def make_vprbench(root: Path, rows) -> Path:
    for i in range(10):
        write_image(root / "query" / f"{i:07d}.jpg", seed=i)
        write_image(root / "ref" / f"{i:07d}.jpg", seed=100 + i)
    gt = np.empty((len(rows), 2), dtype=object)
    for k, (q, refs) in enumerate(rows):
        gt[k, 0], gt[k, 1] = q, list(refs)
    np.save(root / "ground_truth_new.npy", gt, allow_pickle=True)
    return root


def test_vprbench_sections_and_training_places(tmp_path):
    # Query i sees refs i-1..i+1, except q1 sees only ref 0 and q9 is not in the ground truth.
    rows = [(i, range(max(0, i - 1), min(10, i + 2))) for i in range(9)]
    rows[1] = (1, [0])
    out = read_vprbench(make_vprbench(tmp_path / "vb", rows), (12, 16))
    # Queries 0-5 train, 6-7 val, 8-9 test. Ref sections from the first query naming them:
    # refs 0-6 train, 7-8 val, 9 test.
    assert out.val.database_names == ["ref/0000007.jpg", "ref/0000008.jpg"]
    assert out.val.query_names == ["query/0000006.jpg", "query/0000007.jpg"]
    assert [p.tolist() for p in out.val.positives] == [[0], [0, 1]]  # q6: {5,6,7} & val = {7}
    assert out.test.database_names == ["ref/0000009.jpg"]
    assert out.test.query_names == ["query/0000008.jpg"] and out.info["dropped_queries"] == 1
    # Links: q0 -> ref 0 (middle of [0, 1]), q1 -> ref 0, q2..q5 -> ref 2..5: q0, q1 share a place.
    assert out.train.num_places == 5
    assert out.train.labels.tolist() == [0, 0, 1, 2, 3, 4, 0, 1, 2, 3, 4]
    assert load_npy(tmp_path / "vb" / "ground_truth_new.npy")[2, 1] == [1, 2, 3]


def test_vprbench_ground_truth_naming_missing_image(tmp_path):
    root = make_vprbench(tmp_path / "vb", [(0, [0, 99])])
    with pytest.raises(DataError, match=r"ground_truth_new\.npy.*reference 99.*ref has 10 images"):
        read_vprbench(root, (12, 16))
    make_vprbench(root, [(12, [0])])
    with pytest.raises(DataError, match=r"query 12"):
        read_vprbench(root, (12, 16))


class _Evil:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused(tmp_path):
    root = make_vprbench(tmp_path / "vb", [(0, [0])])
    marker = tmp_path / "pwned"
    gt = root / "ground_truth_new.npy"
    with open(gt, "wb") as f:  # a valid .npy header for an object array, then the evil pickle
        np.lib.format.write_array_header_1_0(f, {"descr": "|O", "fortran_order": False, "shape": (1, 2)})
        pickle.dump(_Evil(marker), f, protocol=2)
    with pytest.raises(UnsafePickleError, match=r"ground_truth_new\.npy.*(posix|os|nt)\.system"):
        load_npy(gt)
    with pytest.raises(DataError, match=r"ground_truth_new\.npy.*refused"):
        read_vprbench(root, (12, 16))
    assert not marker.exists()  # the command never ran


# --------------------------------------------------------------------------- utm
def test_utm_positives_within_radius(tmp_path):
    root = tmp_path / "utm"
    for i, east in enumerate([0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 500]):
        write_image(root / "database" / f"@{east:09.2f}@{4000000.0:.2f}@17@S@.jpg", seed=i)
    for i, east in enumerate([3, 17, 41, 66, 88]):
        write_image(root / "queries" / f"@{east:09.2f}@{4000000.0:.2f}@17@S@.jpg", seed=50 + i)
    out = read_utm(root, (12, 16), radius=12)
    # q3 (66 m) sees db 60, 70; q4 (88 m) sees db 80, 90 (by hand, 12 m radius).
    assert [n.split("@")[1] for n in out.val.database_names] == ["000060.00", "000070.00"]
    assert [p.tolist() for p in out.val.positives] == [[0, 1]]
    assert [p.tolist() for p in out.test.positives] == [[0, 1]]
    assert [n.split("@")[1] for n in out.test.database_names] == ["000080.00", "000090.00"]
    # Train: q0 -> db 0 m, q1 -> db 20 m, q2 -> db 40 m (nearest): three places.
    assert out.train.labels.tolist() == [0, 1, 2, 0, 1, 2] and out.train.num_places == 3
    bad = root / "queries" / "no_coordinates.jpg"
    write_image(bad, seed=9)
    with pytest.raises(DataError, match="no_coordinates.jpg"):
        read_utm(root, (12, 16))


# --------------------------------------------------------------------------- places
def test_places_folders(tmp_path):
    root = tmp_path / "places"
    for p in range(5):
        for j, cond in enumerate(("a_summer", "b_winter", "c_fall")):
            write_image(root / f"place{p}" / f"{cond}.png", seed=10 * p + j)
    out = read_places(root, (12, 16), seed=3)
    sections = [{n.split("/")[0] for n in s.database_names} for s in (out.val, out.test)]
    assert len(sections[0]) == len(sections[1]) == 1 and sections[0] != sections[1]
    for s in (out.val, out.test):
        assert [n.split("/")[1] for n in s.database_names] == ["a_summer.png"]
        assert [n.split("/")[1] for n in s.query_names] == ["b_winter.png", "c_fall.png"]
        assert all(q.split("/")[0] == s.database_names[0].split("/")[0] for q in s.query_names)
        assert [p.tolist() for p in s.positives] == [[0], [0]]
    assert out.train.labels.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    out = read_places(root, (12, 16), seed=3, database="winter")
    assert [n.split("/")[1] for n in out.val.database_names] == ["b_winter.png"]


# --------------------------------------------------------------------------- real data
def _real(name: str) -> Path:
    path = DATA / name
    if not path.is_dir():
        pytest.skip(f"real data set {path} not found (set VPRSEARCH_DATA to the folder holding {name}/)")
    return path


def test_nordland64_loads_and_raw_pixel_recall():
    path = _real("nordland64")
    # A near-full-route test section (98 % of the 2384 frames): raw pixels, winter vs summer, +-2.
    data = load_data({"path": str(path), "format": "sequence", "split": [0.01, 0.01, 0.98], "gap": 0}, (32, 64))
    t = data.test
    assert t.database.shape == (2336, 3, 32, 64) and len(t.queries) == 2336
    r1 = raw_pixel_recall1(t.database.numpy(), t.queries.numpy(), t.positives)
    # Measured 0.104 (the datasets README quotes "about 0.07"); far from chance (5/2336).
    assert 0.05 < r1 < 0.15, r1
    dark = load_data({"path": str(path), "format": "sequence", "drop_dark": 10}, (32, 64))
    assert 0 < dark.info["dropped_dark"] < 0.12 * 2384  # ~5 % of frames are tunnels


def test_nordland64_blocks_split():
    path = _real("nordland64")
    out = read_sequence(path, (32, 64), split="blocks")  # tolerance 2, block_frames ceil(2384 / 10) = 239
    i = out.info
    assert i["block_frames"] == 239 and i["blocks"] == {"train": 10, "val": 10, "test": 10}
    assert len(out.val.queries) >= 400 and len(out.test.queries) >= 400  # measured 460 and 454
    # Tunnels are clustered (43 dark runs, up to 17 frames), so the per-section dark fraction
    # still varies: measured train 0.047, val 0.026, test 0.068 (contiguous: 0.042, 0.032, 0.084).
    assert set(i["dark_fraction"]) == {"train", "val", "test"}
    assert 0.01 < i["dark_fraction"]["val"] < 0.1 and 0.01 < i["dark_fraction"]["test"] < 0.1
    _separated(out, 2)


def test_corridor_loads_and_raw_pixel_recall():
    path = _real("corridor")
    data = load_data({"path": str(path), "format": "vprbench", "split": [0.01, 0.01, 0.98]}, (120, 160))
    t = data.test
    assert t.queries.shape[1:] == (3, 120, 160) and len(t.queries) == 109
    r1 = raw_pixel_recall1(t.database.numpy(), t.queries.numpy(), t.positives)
    assert 0.22 < r1 < 0.33, r1  # measured 0.275; the README quotes about 0.27
