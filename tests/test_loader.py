"""load_data (spec checks, tensors, fingerprint), normalize and TrainBatches."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from vprsearch.data.batches import TrainBatches, augment
from vprsearch.data.loader import load_data
from vprsearch.data.norm import normalize
from vprsearch.data.sets import TrainSet


def _sequence(root: Path, n: int = 20) -> Path:
    for c in ("summer", "winter"):
        for i in range(n):
            img = np.random.default_rng((c == "winter", i)).integers(0, 256, (10, 14, 3), dtype=np.uint8)
            (root / c).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / c / f"f{i:03d}.png"), img)
    return root


def _train_set(counts: list[int]) -> TrainSet:
    labels = torch.cat([torch.full((n,), p, dtype=torch.long) for p, n in enumerate(counts)])
    g = torch.Generator().manual_seed(1)
    images = torch.randint(0, 256, (len(labels), 3, 8, 8), generator=g, dtype=torch.uint8)
    images[:, 0, 0, 0] = torch.arange(len(labels), dtype=torch.uint8)  # identify each image
    return TrainSet(images, labels, len(counts))


def test_normalise_formula():
    x = torch.tensor([0, 255, 128], dtype=torch.uint8).view(1, 3, 1, 1).expand(2, 3, 2, 2)
    y = normalize(x)
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
    want = (np.array([0, 1, 128 / 255]) - mean) / std
    assert y.dtype == torch.float32 and y.shape == (2, 3, 2, 2)
    np.testing.assert_allclose(y[0, :, 0, 0].numpy(), want, rtol=1e-6)


def test_load_sequence_tensors_and_fingerprint(tmp_path):
    root = _sequence(tmp_path / "seq")
    spec = {"path": str(root), "format": "sequence", "tolerance": 1}
    d = load_data(spec, (16, 20))
    assert d.train.images.dtype == torch.uint8 and d.train.images.shape == (24, 3, 16, 20)
    assert d.val.database.shape[1:] == (3, 16, 20) and d.train.labels.dtype == torch.int64
    # The tensor is the file (BGR -> RGB), resized with INTER_AREA.
    bgr = cv2.imread(str(root / "summer" / "f013.png"))
    want = cv2.resize(bgr, (20, 16), interpolation=cv2.INTER_AREA)[..., ::-1].transpose(2, 0, 1)
    np.testing.assert_array_equal(d.val.database[0].numpy(), want)
    # tolerance 1: training places group 2 * 1 + 1 = 3 consecutive frames (12 frames -> 4)
    assert d.info["val_queries"] == 3 and d.info["train_places"] == 4
    fp = d.fingerprint
    assert load_data(spec, (16, 20)).fingerprint == fp  # stable
    assert load_data({**spec, "database": "summer", "split": [0.6, 0.2, 0.2]}, (16, 20)).fingerprint == fp  # defaults
    assert load_data(spec, (16, 24)).fingerprint != fp  # image size
    assert load_data({**spec, "tolerance": 2}, (16, 20)).fingerprint != fp  # spec
    f = root / "winter" / "f005.png"
    st = os.stat(f)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert load_data(spec, (16, 20)).fingerprint != fp  # a file changed


def test_spec_errors(tmp_path):
    root = str(_sequence(tmp_path / "seq", n=10))
    with pytest.raises(
        ValueError, match=r"unknown key\(s\) \['tolerence'\].*allowed: \['path', 'format',.*'tolerance'"
    ):
        load_data({"path": root, "format": "sequence", "tolerence": 1}, (16, 16))
    with pytest.raises(ValueError, match=r"format 'kitti' is not one of"):
        load_data({"path": root, "format": "kitti"}, (16, 16))
    with pytest.raises(ValueError, match="not both"):
        load_data({"dataset": "synthetic", "path": root}, (16, 16))
    with pytest.raises(ValueError, match="unknown dataset 'imagenet'"):
        load_data({"dataset": "imagenet"}, (16, 16))
    with pytest.raises(ValueError, match="summing to 1"):
        load_data({"path": root, "format": "sequence", "split": [0.5, 0.5, 0.5]}, (16, 16))
    with pytest.raises(ValueError, match="image_size"):
        load_data({"path": root, "format": "sequence"}, (16,))


def test_train_batches_cover_each_image_once_in_p_by_k():
    train = _train_set([4, 4, 4, 6, 2, 1, 4, 4])  # 29 images, 8 places
    tb = TrainBatches(
        train, batch_size=8, images_per_place=4, augment=False, generator=torch.Generator().manual_seed(0)
    )
    # Groups: 1+1+1+2+1+1+1+1 = 9 groups of <= 4, 2 groups per batch -> 5 batches.
    assert len(tb) == 5
    seen = []
    batches = list(tb)
    assert len(batches) == len(tb)
    for x, y in batches:
        assert x.dtype == torch.float32 and x.shape[1:] == (3, 8, 8) and len(x) <= 8
        assert len(set(y.tolist())) <= 2 and max(Counter(y.tolist()).values()) <= 4
        ids = torch.round((x[:, 0, 0, 0] * 0.229 + 0.485) * 255).long()  # undo normalize on the id pixel
        assert (train.labels[ids] == y).all()
        seen += ids.tolist()
    counts = Counter(seen)
    assert set(counts) == set(range(29))  # every image, ...
    assert sum(counts.values()) - 29 <= 1  # ... once (a lone last image is repeated)


def test_train_batches_seeded_and_epochs_differ():
    train = _train_set([4] * 10)
    run = lambda: [y.tolist() for x, y in TrainBatches(train, 8, generator=torch.Generator().manual_seed(5))]
    assert run() == run()
    tb = TrainBatches(train, 8, generator=torch.Generator().manual_seed(5))
    e1, e2 = [y.tolist() for _, y in tb], [y.tolist() for _, y in tb]
    assert e1 != e2
    x1 = next(iter(TrainBatches(train, 8, generator=torch.Generator().manual_seed(5))))[0]
    x2 = next(iter(TrainBatches(train, 8, generator=torch.Generator().manual_seed(5))))[0]
    torch.testing.assert_close(x1, x2)


def test_train_batches_without_augment_are_normalised_images():
    train = _train_set([2, 2, 2])
    for x, _ in TrainBatches(train, 6, images_per_place=2, augment=False):
        ids = torch.round((x[:, 0, 0, 0] * 0.229 + 0.485) * 255).long()
        torch.testing.assert_close(x, normalize(train.images[ids]))


def test_augment_shift_and_photometric():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(6, 3, 25, 25, generator=g)
    y = augment(x, torch.Generator().manual_seed(1), shift=0.0, brightness=0.0, contrast=0.0)
    torch.testing.assert_close(y, x)  # nothing asked, nothing changed
    y = augment(x, torch.Generator().manual_seed(1), shift=0.08, brightness=0.0, contrast=0.0)
    assert y.shape == x.shape and 0 <= y.min() and y.max() <= 1
    # A pure integer shift of at most round(0.08 * 25) = 2 px: each output is a crop of the padded input.
    for b in range(6):
        xp = torch.nn.functional.pad(x[b : b + 1], (2, 2, 2, 2), mode="reflect")[0]
        err = min((xp[:, dy : dy + 25, dx : dx + 25] - y[b]).abs().max().item() for dy in range(5) for dx in range(5))
        assert err < 1e-6, (b, err)
    # Contrast / brightness: x' = (x - m) c + m + b keeps the per-image spatial correlation at 1.
    c = augment(
        torch.full((4, 3, 5, 5), 0.5) + 0.1 * x[:4, :, :5, :5],
        torch.Generator().manual_seed(2),
        shift=0.0,
        brightness=0.1,
        contrast=0.2,
    )
    src = (0.5 + 0.1 * x[:4, :, :5, :5]).reshape(4, -1)
    for b in range(4):
        r = np.corrcoef(src[b].numpy(), c[b].reshape(-1).numpy())[0, 1]
        assert r > 0.9999


# ------------------------------------------- sequence split modes (issue 12)
def test_sequence_split_modes_accepted_and_fingerprinted(tmp_path):
    root = str(_sequence(tmp_path / "seq", n=60))
    base = {"path": root, "format": "sequence", "tolerance": 1}
    contiguous = load_data(base, (16, 16))
    blocks = load_data({**base, "split": "blocks", "block_frames": 20}, (16, 16))
    assert blocks.fingerprint != contiguous.fingerprint
    # the same cut spelled three ways shares a fingerprint
    same = [
        load_data({**base, "split_mode": "blocks", "block_frames": 20}, (16, 16)),
        load_data({**base, "split": [0.6, 0.2, 0.2], "split_mode": "blocks", "block_frames": 20}, (16, 16)),
    ]
    assert all(d.fingerprint == blocks.fingerprint for d in same)
    assert load_data({**base, "split": "contiguous"}, (16, 16)).fingerprint == contiguous.fingerprint
    assert load_data({**base, "split_mode": "contiguous"}, (16, 16)).fingerprint == contiguous.fingerprint
    # blocks interleave the sections along the route: val queries come from more than one stretch
    val = sorted(int(n.split("/f")[1][:3]) for n in blocks.val.query_names)
    assert max(val) - min(val) > 20


@pytest.mark.parametrize("fmt", ["vprbench", "utm", "places"])
@pytest.mark.parametrize("key,value", [("split_mode", "blocks"), ("block_frames", 20)])
def test_split_mode_keys_refused_for_other_formats(tmp_path, fmt, key, value):
    with pytest.raises(ValueError) as info:
        load_data({"path": str(tmp_path), "format": fmt, key: value}, (16, 16))
    msg = str(info.value)
    assert "\n" not in msg and f"unknown key(s) ['{key}'] for '{fmt}'" in msg


def test_split_mode_name_only_for_sequence_and_checked(tmp_path):
    with pytest.raises(ValueError) as info:
        load_data({"path": str(tmp_path), "format": "vprbench", "split": "blocks"}, (16, 16))
    assert "\n" not in str(info.value) and "only sequence data" in str(info.value)
    with pytest.raises(
        ValueError, match="split must be 3 fractions .* or one of \\['contiguous', 'blocks'\\], got 'shuffled'"
    ):
        load_data({"path": str(tmp_path), "format": "sequence", "split": "shuffled"}, (16, 16))
    with pytest.raises(ValueError, match="only sequence data"):
        load_data({"dataset": "synthetic", "split": "blocks"}, (16, 16))
