from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist

from vprsearch.intervals import wilson
from vprsearch.vpr.codes import encode
from vprsearch.vpr.evaluate import encode_images, evaluate_retrieval, pr_curve, pr_summary


def _query_ranking(order: list[int], dim: int = 8) -> np.ndarray:
    """A query whose cosine ranking over the one-hot database e_0..e_{dim-1} is ``order``."""
    w = np.zeros(dim, np.float32)
    w[order] = np.arange(dim, 0, -1)  # 8, 7, ..., 1: strictly decreasing similarity
    return w


def test_recall_at_n_worked_example():
    db = np.eye(8, dtype=np.float32)
    queries = np.stack(
        [
            _query_ranking([0, 1, 2, 3, 4, 5, 6, 7]),  # positive 0 at rank 1
            _query_ranking([3, 0, 1, 2, 4, 5, 6, 7]),  # positive 3 at rank 1
            _query_ranking([1, 2, 5, 0, 3, 4, 6, 7]),  # positive 5 at rank 3
            _query_ranking([7, 6, 5, 4, 3, 2, 1, 0]),  # positive 3 at rank 5
        ]
    )
    positives = [np.array([0]), np.array([3]), np.array([5]), np.array([3])]
    out = evaluate_retrieval(db, queries, positives, code="float", ns=(1, 2, 3, 5, 10))
    assert out["recall@1"] == 0.5
    assert out["recall@2"] == 0.5
    assert out["recall@3"] == 0.75
    assert out["recall@5"] == 1.0
    assert out["recall@10"] == 1.0  # clamped to the 8 database images
    assert out["topk_indices"].shape == (4, 8)
    np.testing.assert_array_equal(out["topk_indices"][2, :3], [1, 2, 5])
    np.testing.assert_array_equal(out["top1_correct"], [True, True, False, False])
    assert out["bytes_per_descriptor"] == 32 and out["num_queries_without_positives"] == 0
    # per-query hits and a Wilson interval for every N
    np.testing.assert_array_equal(out["hits@1"], [True, True, False, False])
    np.testing.assert_array_equal(out["hits@3"], [True, True, True, False])
    assert out["hits@1"].dtype == bool and out["hits@10"].all()
    assert out["recall@1_ci"] == list(wilson(2, 4))
    assert out["recall@5_ci"] == [pytest.approx(4 / (4 + 1.959963984540054**2)), 1.0]  # 4 / 4: [n / (n + z^2), 1]


def test_retrieval_output_is_json_able_without_the_arrays():
    db = np.eye(8, dtype=np.float32)
    out = evaluate_retrieval(db, db[:3], [np.array([0]), np.array([1]), np.array([2])], ns=(1, 5))
    arrays = {k for k, v in out.items() if isinstance(v, np.ndarray)}
    assert arrays == {"hits@1", "hits@5", "topk_indices", "topk_scores", "top1_correct"}
    rest = {k: v for k, v in out.items() if k not in arrays and k != "pr_curve"}
    json.dumps(rest)
    assert out["recall@1"] == 1.0 and out["recall@1_ci"][1] == 1.0 and out["recall@1_ci"][0] < 1.0


def test_pr_curve_worked_by_hand():
    conf = np.array([0.5, 0.9, 0.7, 0.8, 0.6])  # sorted: 0.9 T, 0.8 F, 0.7 T, 0.6 T, 0.5 F
    correct = np.array([False, True, True, False, True])
    curve = pr_curve(conf, correct)
    np.testing.assert_allclose(curve["precision"], [1, 1 / 2, 2 / 3, 3 / 4, 3 / 5])
    np.testing.assert_allclose(curve["recall"], [1 / 3, 1 / 3, 2 / 3, 1, 1])
    np.testing.assert_allclose(curve["thresholds"], [0.9, 0.8, 0.7, 0.6, 0.5])
    s = pr_summary(curve["precision"], curve["recall"])
    # step-wise: 1/3 * 1 + 1/3 * 2/3 + 1/3 * 3/4
    assert s["auc_pr"] == pytest.approx(1 / 3 + 2 / 9 + 1 / 4)
    # trapezoid from (0, 1): 1/3 * 1 + 1/3 * (1/2 + 2/3) / 2 + 1/3 * (2/3 + 3/4) / 2
    assert s["auc_pr_trapezoid"] == pytest.approx(1 / 3 + (7 / 6) / 6 + (17 / 12) / 6)
    assert s["precision_at_recall"] == pytest.approx({0: 1.0, 20: 1.0, 40: 0.75, 60: 0.75, 80: 0.75, 100: 0.75})
    assert s["p_r0"] == 1.0 and s["r_p100"] == pytest.approx(1 / 3)
    assert s["extended_precision"] == pytest.approx((1 + 1 / 3) / 2)


def test_pr_curve_ties_enter_together_and_no_correct_query():
    curve = pr_curve(np.array([0.9, 0.9, 0.5]), np.array([True, False, True]))
    np.testing.assert_allclose(curve["precision"], [0.5, 2 / 3])
    np.testing.assert_allclose(curve["recall"], [0.5, 1.0])
    none = pr_curve(np.array([0.3, 0.2]), np.array([False, False]))
    s = pr_summary(none["precision"], none["recall"])
    assert not np.isnan(none["precision"]).any()
    assert s["auc_pr"] == 0.0 and s["extended_precision"] == 0.0


def _ulps_from(x: float, k: int) -> float:
    """``x`` moved by ``k`` float32 ulps (k < 0: down), as a float64."""
    v = np.float32(x)
    step = np.float32(np.inf if k > 0 else -np.inf)
    for _ in range(abs(k)):
        v = np.nextafter(v, step)
    return float(v)


def test_pr_curve_tie_survives_float32_rounding():
    """Identical descriptors: cosine 1 up to a few ulps that depend on the BLAS kernel.
    Exact equality would split the tie (precision 4/7 at 100 % recall on some CPUs);
    the tolerant rule keeps one point at 4/8 whatever the rounding."""
    conf = np.array([_ulps_from(1.0, k) for k in (0, -1, 2, -3, 1, -2, 3, -4)])
    correct = np.array([True, False, True, False, True, False, True, False])
    assert np.unique(conf).size == 8  # an exact comparison would make 8 points
    for order in (np.arange(8), np.arange(8)[::-1], np.random.default_rng(0).permutation(8)):
        curve = pr_curve(conf[order], correct[order])
        np.testing.assert_allclose(curve["precision"], [4 / 8])
        np.testing.assert_allclose(curve["recall"], [1.0])
        assert pr_summary(curve["precision"], curve["recall"])["precision_at_recall"][100] == pytest.approx(0.5)


def test_pr_curve_tolerance_is_relative_and_keeps_real_differences():
    # cosines 1e-5 apart are different matches, not a tie
    curve = pr_curve(np.array([0.9, 0.9 - 1e-5]), np.array([True, False]))
    np.testing.assert_allclose(curve["precision"], [1.0, 0.5])
    # Hamming distances (minus): integers, never merged
    curve = pr_curve(-np.array([3.0, 4.0, 4.0, 5.0]), np.array([True, True, False, False]))
    np.testing.assert_allclose(curve["precision"], [1.0, 2 / 3, 0.5])
    # large Minkowski distances: the tolerance scales with |confidence|
    d = 1000.0
    near = [-d, -float(np.nextafter(np.float32(d), np.float32(np.inf)))]  # one float32 ulp apart
    curve = pr_curve(np.array(near + [-d - 1.0]), np.array([True, False, True]))
    np.testing.assert_allclose(curve["precision"], [0.5, 2 / 3])
    np.testing.assert_allclose(curve["thresholds"], [near[1], -d - 1.0])
    # rtol=0 is the exact rule
    assert pr_curve(np.array(near), np.array([True, False]), rtol=0.0)["precision"].size == 2


@pytest.mark.parametrize("code", ["float", "uint8", "bits", "sign"])
def test_known_positives_database(code):
    rng = np.random.default_rng(3)
    db = rng.normal(size=(20, 64)).astype(np.float32)
    perm = rng.permutation(20)
    queries = db[perm[:10]] + 0.01 * rng.normal(size=(10, 64)).astype(np.float32)
    positives = [np.array([perm[i], (perm[i] + 1) % 20]) for i in range(10)]
    positives[7] = np.array([perm[8]])  # wrong: query 7's own image is not listed
    positives[9] = np.array([], dtype=np.int64)  # no positive: always a miss
    out = evaluate_retrieval(db, queries, positives, code=code, minkowski_p=2.0)
    assert out["recall@1"] == pytest.approx(0.8)
    expected = np.ones(10, bool)
    expected[[7, 9]] = False
    np.testing.assert_array_equal(out["top1_correct"], expected)
    np.testing.assert_array_equal(out["hits@1"], expected)
    assert out["recall@1_ci"] == list(wilson(8, 10))
    np.testing.assert_array_equal(out["topk_indices"][:, 0], perm[:10])
    assert out["num_queries_without_positives"] == 1
    # recall reaches 1 on the PR curve, where precision = Recall@1
    assert out["pr_curve"]["recall"][-1] == 1.0
    assert out["precision_at_recall"][100] == pytest.approx(0.8)
    assert out["matching_ms_per_query"] >= 0.0


@pytest.mark.parametrize("p", [1.0, 2.0, 3.0])
def test_minkowski_ranking_matches_scipy(p):
    rng = np.random.default_rng(4)
    db = rng.normal(size=(30, 16)).astype(np.float32)
    queries = rng.normal(size=(5, 16)).astype(np.float32)
    out = evaluate_retrieval(db, queries, [np.array([0])] * 5, code="uint8", minkowski_p=p, ns=(30,))
    d = cdist(encode(queries, "uint8").astype(float), encode(db, "uint8").astype(float), "minkowski", p=p)
    idx = out["topk_indices"]
    # distances at the returned indices are Eq. 18's, in ascending order (tie-robust)
    got = -out["topk_scores"]
    np.testing.assert_allclose(got, np.take_along_axis(d, idx, axis=1), rtol=1e-5)
    np.testing.assert_allclose(got, np.sort(d, axis=1), rtol=1e-5)


def test_minkowski_order_changes_the_ranking():
    # Already in 0..255 with min 0 and max 255, so Eq. 6 leaves the rows unchanged;
    # the constant query maps to all zeros (documented rule).
    db = np.array([[0, 255, 120, 120], [0, 255, 230, 0]], np.float32)
    q = np.full((1, 4), 7.0, np.float32)
    # row 0: L1 495, L2 306.3; row 1: L1 485, L2 343.4
    r1 = evaluate_retrieval(db, q, [np.array([0])], code="uint8", minkowski_p=1.0)
    r2 = evaluate_retrieval(db, q, [np.array([0])], code="uint8", minkowski_p=2.0)
    np.testing.assert_array_equal(r1["topk_indices"][0], [1, 0])
    np.testing.assert_allclose(-r1["topk_scores"][0], [485, 495])
    np.testing.assert_array_equal(r2["topk_indices"][0], [0, 1])
    np.testing.assert_allclose(
        -r2["topk_scores"][0], [np.sqrt(255**2 + 2 * 120**2), np.sqrt(255**2 + 230**2)], rtol=1e-6
    )


@pytest.mark.parametrize("code", ["sign", "bits"])
def test_hamming_ranking_matches_numpy(code):
    rng = np.random.default_rng(5)
    db = rng.normal(size=(25, 21)).astype(np.float32)
    queries = rng.normal(size=(4, 21)).astype(np.float32)
    out = evaluate_retrieval(db, queries, [np.array([1])] * 4, code=code, ns=(25,))
    bq = np.unpackbits(encode(queries, code), axis=1)
    bd = np.unpackbits(encode(db, code), axis=1)
    ham = (bq[:, None, :] != bd[None, :, :]).sum(-1)  # [4, 25]
    idx = out["topk_indices"]
    np.testing.assert_array_equal(-out["topk_scores"], np.take_along_axis(ham, idx, axis=1))
    np.testing.assert_array_equal(-out["topk_scores"], np.sort(ham, axis=1))
    assert out["bytes_per_descriptor"] == (3 if code == "sign" else 21)


def test_bad_input_errors():
    db = np.eye(4, dtype=np.float32)
    with pytest.raises(ValueError, match="one per query"):
        evaluate_retrieval(db, db, [np.array([0])])
    with pytest.raises(ValueError, match="outside"):
        evaluate_retrieval(db, db[:1], [np.array([4])])
    with pytest.raises(ValueError, match="minkowski_p"):
        evaluate_retrieval(db, db[:1], [np.array([0])], code="uint8", minkowski_p=0.5)
    with pytest.raises(ValueError, match="allowed"):
        evaluate_retrieval(db, db[:1], [np.array([0])], code="hash")


class _ModeProbe(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lin = torch.nn.Linear(3 * 4 * 4, 5)
        self.drop = torch.nn.Dropout(0.9)  # would change outputs in train mode
        self.modes: list[bool] = []

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.modes.append(self.training)
        return self.drop(self.lin(x.flatten(1)))


def test_encode_images_batches_in_eval_mode():
    torch.manual_seed(0)
    model = _ModeProbe()
    images = torch.randint(0, 256, (7, 3, 4, 4), dtype=torch.uint8)
    desc, ms = encode_images(model, images, batch_size=3, normalise_fn=lambda x: x.float() / 255 - 0.5)
    assert desc.dtype == np.float32 and desc.shape == (7, 5)
    assert model.modes == [False, False, False]  # 3 batches: 3 + 3 + 1
    assert model.training  # mode restored
    with torch.no_grad():
        expected = model.lin(images.float().flatten(1) / 255 - 0.5).numpy()
    np.testing.assert_allclose(desc, expected, rtol=1e-5, atol=1e-6)
    assert ms >= 0.0
    with pytest.raises(ValueError, match="uint8"):
        encode_images(model, images.float(), batch_size=2, normalise_fn=None)
