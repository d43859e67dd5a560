"""The embedded synthetic forest places: determinism, cache, difficulty, splits."""

from __future__ import annotations

import numpy as np
import pytest

from vprsearch.data import synthetic
from vprsearch.data.loader import load_data
from vprsearch.data.synthetic import render_bank
from vprsearch.data.synthetic_scene import place_layout, render_image
from vprsearch.vpr.baselines import raw_pixel_descriptors


def raw_pixel_recall1(database: np.ndarray, queries: np.ndarray, positives) -> float:
    """Raw-pixel baseline (vprsearch.vpr.baselines): grey 32x16, z-normalised, cosine; Recall@1."""
    top = np.argmax(raw_pixel_descriptors(queries) @ raw_pixel_descriptors(database).T, axis=1)
    return float(np.mean([t in p for t, p in zip(top, positives)]))


@pytest.fixture(scope="module")
def default_data(tmp_path_factory):
    return load_data({"dataset": "synthetic"}, (64, 64), seed=0, cache_dir=str(tmp_path_factory.mktemp("cache")))


def test_determinism_and_seed():
    a = render_image(0, 7, "winter", 0, (32, 48))
    assert a.shape == (32, 48, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, render_image(0, 7, "winter", 0, (32, 48)))
    assert np.abs(a.astype(int) - render_image(1, 7, "winter", 0, (32, 48))).mean() > 10  # another seed
    assert np.abs(a.astype(int) - render_image(0, 7, "winter", 1, (32, 48))).mean() > 3  # another view
    with pytest.raises(ValueError, match="monsoon"):
        render_image(0, 7, "monsoon", 0, (32, 48))


def test_layout_depends_only_on_seed_and_place():
    lay = place_layout(3, 11)
    assert [t["x"] for t in lay["trees"]] == [t["x"] for t in place_layout(3, 11)["trees"]]
    assert lay["horizon"] != place_layout(3, 12)["horizon"]


def test_conditions_of_one_place_differ():
    imgs = {c: render_image(0, 5, c, 0, (64, 64)).astype(float) for c in synthetic.KNOWN_CONDITIONS}
    conds = list(imgs)
    for i in range(len(conds)):
        for j in range(i + 1, len(conds)):
            assert np.abs(imgs[conds[i]] - imgs[conds[j]]).mean() > 8, (conds[i], conds[j])
    # Snow: the bottom quarter (ground) is much brighter in winter than in summer.
    assert imgs["winter"][48:].mean() > imgs["summer"][48:].mean() + 60
    # Autumn leaves are warm: more red than green in the image, the reverse in summer.
    r, g = imgs["autumn"][..., 0].mean(), imgs["autumn"][..., 1].mean()
    assert r > g and imgs["summer"][..., 1].mean() > imgs["summer"][..., 0].mean()


def test_cache_hit_returns_identical_arrays(tmp_path, monkeypatch):
    triples = [(0, "summer", 0), (1, "winter", 0), (2, "autumn", 1)]
    first = render_bank(0, triples, (24, 24), cache_dir=tmp_path)
    files = list(tmp_path.glob("synthetic-*.npz"))
    assert len(files) == 1 and not list(tmp_path.glob(".synthetic-*"))  # renamed, no temp left
    monkeypatch.setattr(synthetic, "render_image", lambda *a: pytest.fail("cache miss: rendered again"))
    second = render_bank(0, triples, (24, 24), cache_dir=tmp_path)
    np.testing.assert_array_equal(first, second)
    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path))  # the env variable points to the same cache
    np.testing.assert_array_equal(first, render_bank(0, triples, (24, 24)))


def test_default_sizes_splits_disjoint(default_data):
    d = default_data
    # 500 places cut 20/40/40: the same 100 training places as the old default (200 places
    # cut 50/25/25), 200 validation and 200 test places with 3 query conditions each.
    assert d.info["places"] == 500 and d.train.num_places == 100
    assert d.train.images.shape == (400, 3, 64, 64) and d.train.images.dtype.is_floating_point is False
    assert d.train.labels.bincount().tolist() == [4] * 100  # 4 conditions x 1 view per place
    assert d.val.database.shape == (200, 3, 64, 64) and d.val.queries.shape == (600, 3, 64, 64)
    assert d.info["val_queries"] >= 500 and d.info["test_queries"] == 600
    # the bank's cache key hashes every image it holds: the old default's key is not reused
    assert d.info["cache_key"] != "81e6c80365a853c23db6"
    place = lambda names: {n.split("/")[0] for n in names}
    assert place(d.val.database_names).isdisjoint(place(d.test.database_names))
    assert place(d.val.query_names) == place(d.val.database_names)
    # No training image is pixel-identical to an evaluation image (different places).
    train = d.train.images.reshape(len(d.train.images), -1).numpy()
    evals = np.concatenate([d.val.database.reshape(200, -1).numpy(), d.test.database.reshape(200, -1).numpy()])
    assert not (train[:, None, :256] == evals[None, :, :256]).all(-1).any()
    # Positives: query k of each condition block sees database image k.
    assert [p.tolist() for p in d.val.positives[:3]] == [[0], [1], [2]]
    assert d.val.query_names[200] == d.val.database_names[0].replace("summer", "winter")


def test_default_training_images_are_unchanged(default_data, tmp_path):
    # The training split (which decides a trial's cost) is the old default's, pixel for pixel.
    old = synthetic.build_synthetic((64, 64), places=200, split=(0.5, 0.25, 0.25), use_cache=False)
    assert old.val.queries.shape[0] == 150  # what the old default gave
    np.testing.assert_array_equal(old.train.images[:8], default_data.train.images[:8].permute(0, 2, 3, 1).numpy())


def test_raw_pixels_do_worse_on_winter_than_autumn(default_data):
    """Measured (seed 0, 200 val places): autumn 0.295, winter 0.135, spring 0.33 (test: 0.27 / 0.10 / 0.275)."""
    v = default_data.val
    cond = np.array(v.query_conditions)
    rec = {}
    for c in ("autumn", "winter", "spring"):
        idx = np.flatnonzero(cond == c)
        rec[c] = raw_pixel_recall1(v.database.numpy(), v.queries.numpy()[idx], [v.positives[i] for i in idx])
    assert rec["winter"] < rec["autumn"] - 0.1, rec
    assert rec["winter"] > 10 / 200, rec  # well above chance (1/200): structure survives the snow
    assert rec["autumn"] < 0.6 and rec["spring"] < 0.7, rec  # viewpoint + light leave room to improve


def test_synthetic_spec_errors(tmp_path):
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['trees'\].*allowed: .*places"):
        load_data({"dataset": "synthetic", "trees": 3}, (32, 32), cache_dir=str(tmp_path))
    with pytest.raises(ValueError, match="monsoon"):
        load_data({"dataset": "synthetic", "queries": ["monsoon"]}, (32, 32), cache_dir=str(tmp_path))
    small = load_data(
        {
            "dataset": "synthetic",
            "places": 8,
            "conditions": ["summer", "winter"],
            "views": 2,
            "split": [0.5, 0.25, 0.25],
        },
        (32, 32),
        cache_dir=str(tmp_path),
    )
    assert small.train.images.shape == (16, 3, 32, 32) and small.val.query_conditions == ["winter"] * 2
    spec = {
        "dataset": "synthetic",
        "places": 8,
        "conditions": ["summer", "winter"],
        "views": 2,
        "split": [0.5, 0.25, 0.25],
    }
    assert load_data(spec, (32, 32), cache_dir=str(tmp_path)).fingerprint == small.fingerprint
    assert load_data(spec, (32, 32), seed=1, cache_dir=str(tmp_path)).fingerprint != small.fingerprint
    assert load_data({**spec, "views": 1}, (32, 32), cache_dir=str(tmp_path)).fingerprint != small.fingerprint
