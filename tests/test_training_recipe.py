"""The metric-learning recipe: pair masks, the multi-similarity miner and loss, P x K
batches by route position, input normalisation, two-stage binarisation, the weight
average, and the errors of bad recipe values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from vprsearch.data.batches import TrainBatches
from vprsearch.data.norm import InputNorm, per_image_zscore
from vprsearch.data.sets import TrainSet
from vprsearch.vpr.binarizers import ActivationBinarizer
from vprsearch.vpr.build import build_model
from vprsearch.vpr.losses import multi_similarity_loss, pair_masks, similarity_distillation_loss
from vprsearch.vpr.train.loop import train_model
from vprsearch.vpr.train.recipe import Ema as _Ema, lr_factor as _lr_factor, real_activations


def test_pair_masks_on_a_hand_built_sequence():
    # frames 0, 0 (two conditions), 1, 3, 6, 6: tolerance 2, neighbours within 1 are positives
    pos = torch.tensor([0, 0, 1, 3, 6, 6])
    labels = torch.arange(6)
    p, n = pair_masks(labels, pos, tolerance=2, positive_radius=1)
    assert p.int().tolist() == [
        [0, 1, 1, 0, 0, 0],
        [1, 0, 1, 0, 0, 0],
        [1, 1, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 1],
        [0, 0, 0, 0, 1, 0],
    ]
    # 0-3 and 1-3 are 3 apart (> tolerance): negatives; 1-3 (frame 1 vs 3) is 2 apart: neither
    assert n.int().tolist() == [
        [0, 0, 0, 1, 1, 1],
        [0, 0, 0, 1, 1, 1],
        [0, 0, 0, 0, 1, 1],
        [1, 1, 0, 0, 1, 1],
        [1, 1, 1, 1, 0, 0],
        [1, 1, 1, 1, 0, 0],
    ]
    # without positions: by label
    p2, n2 = pair_masks(torch.tensor([4, 4, 7]))
    assert p2.int().tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    assert n2.int().tolist() == [[0, 0, 1], [0, 0, 1], [1, 1, 0]]


def _unit(*angles: float) -> torch.Tensor:
    return torch.tensor([[math.cos(a), math.sin(a)] for a in angles])


def test_multi_similarity_loss_worked_by_hand():
    # anchor 0 at angle 0; its positive 1 at 60 deg (S = 0.5), negatives 2 at 90 deg
    # (S = 0) and 3 at 180 deg (S = -1)
    d = _unit(0.0, math.pi / 3, math.pi / 2, math.pi)
    pos = torch.zeros(4, 4, dtype=torch.bool)
    pos[0, 1] = pos[1, 0] = True
    neg = ~pos & ~torch.eye(4, dtype=torch.bool)
    neg[2, 3] = neg[3, 2] = False  # only pairs with 0 or 1 count
    alpha, beta, base, eps = 2.0, 50.0, 0.5, 0.1
    loss, used = multi_similarity_loss(d, pos, neg, alpha=alpha, beta=beta, base=base, epsilon=eps)
    # anchor 0: min positive S = 0.5; negative k mined if S_0k + 0.1 > 0.5: S = 0 and -1 are not
    # -> anchor 0 has no hard negative and is dropped. Anchor 1 (60 deg): S_12 = cos 30 = 0.866,
    # S_13 = cos 120 = -0.5; min positive S_10 = 0.5: 0.966 > 0.5 keeps 2, -0.4 drops 3; the
    # positive is kept since 0.5 - 0.1 < max negative 0.866.
    s12 = math.cos(math.pi / 6)
    expected = (
        math.log(1 + math.exp(-alpha * (0.5 - base))) / alpha + math.log(1 + math.exp(beta * (s12 - base))) / beta
    )
    assert used == 1
    assert loss.item() == pytest.approx(expected, rel=1e-5)


def test_multi_similarity_loss_is_zero_with_a_graph_when_nothing_is_mined():
    d = _unit(0.0, 0.01, math.pi).requires_grad_(True)
    pos = torch.tensor([[0, 1, 0], [1, 0, 0], [0, 0, 0]], dtype=torch.bool)
    neg = torch.tensor([[0, 0, 1], [0, 0, 1], [1, 1, 0]], dtype=torch.bool)
    loss, used = multi_similarity_loss(d, pos, neg)
    assert used == 0 and loss.item() == 0.0
    loss.backward()  # no error: a graph exists


def test_similarity_distillation_matches_geometry_not_coordinates():
    d = F.normalize(torch.randn(5, 8, generator=torch.Generator().manual_seed(0)), dim=1)
    rot = torch.linalg.qr(torch.randn(8, 8, generator=torch.Generator().manual_seed(1)))[0]
    assert similarity_distillation_loss(d @ rot, d).item() == pytest.approx(0.0, abs=1e-10)
    assert similarity_distillation_loss(d, torch.roll(d, 1, 0)).item() > 0.01


def _sequence_train(frames: int = 10, conditions: int = 2) -> TrainSet:
    images = torch.arange(frames * conditions, dtype=torch.uint8).view(-1, 1, 1, 1).expand(-1, 3, 4, 4)
    pos = torch.arange(frames).repeat(conditions)
    return TrainSet(images.contiguous(), pos // 5, 2, pos, tolerance=2)


def test_batches_by_position_visit_every_frame_once_with_its_neighbours():
    train = _sequence_train()
    tb = TrainBatches(
        train,
        batch_size=8,
        images_per_place=4,
        augment=False,
        input_norm=InputNorm("imagenet"),
        positive_radius=1,
        with_positions=True,
    )
    seen_anchors = []
    for _, labels, positions in tb:
        for a in labels.unique().tolist():
            group = positions[labels == a]
            assert len(group) == 4 and (group - a).abs().max() <= 1  # within the radius
            seen_anchors.append(a)
    assert sorted(seen_anchors) == list(range(10)) and len(tb) == 5


def test_input_norm_per_image_and_its_record():
    x = torch.rand(3, 3, 5, 7, generator=torch.Generator().manual_seed(0))
    z = per_image_zscore(x * 0.5 + 0.2)  # brightness and contrast cancel
    torch.testing.assert_close(z, per_image_zscore(x), atol=1e-4, rtol=1e-4)
    assert z.mean(dim=(1, 2, 3)).abs().max() < 1e-5
    norm = InputNorm.for_training("dataset", _sequence_train())
    back = InputNorm.from_dict(norm.to_dict())
    u8 = torch.randint(0, 255, (2, 3, 4, 4), dtype=torch.uint8)
    torch.testing.assert_close(back(u8), norm(u8))
    assert InputNorm.from_dict(None).mode == "imagenet"  # models exported before input_norm
    with pytest.raises(ValueError, match="input_norm: unknown value 'zca'; allowed: per_image, dataset, imagenet"):
        InputNorm("zca")


def test_real_activations_swaps_and_restores_binarizers():
    m = build_model(
        "forestsnet",
        {
            "width": 4,
            "stem": "small",
            "image_size": [16, 16],
            "descriptor_dim": 16,
            "mixer_layers": 1,
            "out_rows": 2,
            "block": "bireal",
        },
    )
    before = [id(x) for x in m.modules() if isinstance(x, ActivationBinarizer)]
    x = torch.randn(2, 3, 16, 16)
    with real_activations(m) as n:
        assert n == len(before) > 0
        assert not any(isinstance(x, ActivationBinarizer) for x in m.modules())
        m(x)  # runs with clipped identities in place
    assert [id(x) for x in m.modules() if isinstance(x, ActivationBinarizer)] == before


def test_ema_update_formula():
    lin = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        lin.weight.fill_(1.0)
    ema = _Ema(lin, decay=0.9)
    with torch.no_grad():
        lin.weight.fill_(3.0)
    ema.update(lin)  # d = min(0.9, 2 / 11): 1 * d + 3 * (1 - d)
    d = 2 / 11
    assert ema.state["weight"].item() == pytest.approx(d * 1 + (1 - d) * 3)


def test_lr_schedule_warm_up_then_cosine():
    assert _lr_factor(0, 100, 10, "cosine") == pytest.approx(0.1)
    assert _lr_factor(9, 100, 10, "cosine") == pytest.approx(1.0)
    assert _lr_factor(55, 100, 10, "cosine") == pytest.approx(0.5)
    assert _lr_factor(100, 100, 10, "cosine") == pytest.approx(0.0)
    assert _lr_factor(50, 100, 10, "constant") == 1.0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"loss": "triplet"}, "loss: unknown value 'triplet'; allowed: multi_similarity, cross_entropy"),
        ({"optimizer": "sgd"}, "optimizer: unknown value 'sgd'; allowed: adamw, adam"),
        ({"schedule": "step"}, "schedule: unknown value 'step'; allowed: cosine, constant"),
        ({"images_per_place": 1}, "multi_similarity needs images_per_place >= 2"),
    ],
)
def test_bad_recipe_values_are_one_line_errors(kwargs, message):
    m = build_model(
        "forestsnet",
        {"width": 4, "stem": "small", "image_size": [16, 16], "descriptor_dim": 16, "mixer_layers": 1, "out_rows": 2},
    )
    args = {"lr": 1e-3, "batch_size": 8, "epochs": 1, "seed": 0, "loss": "multi_similarity", **kwargs}
    with pytest.raises(ValueError, match=message):
        train_model(m, _sequence_train(), **args)


def test_trial_refuses_unknown_code_range_naming_the_key(tmp_path):
    from vprsearch.objectives.vpr import trial as vpr
    from vprsearch.study import TrialFailed

    with pytest.raises(TrialFailed, match="code_range: unknown value 'global'; allowed: calibrated, per_descriptor"):
        vpr.run_trial(
            "forestsnet",
            {"code_range": "global"},
            {"image_size": [32, 32], "epochs": 1, "width": 4, "stem": "small"},
            {"dataset": "synthetic", "places": 24},
            seed=0,
            run_dir=tmp_path,
        )


def test_metric_training_moves_the_loss_down():
    """A few epochs of the recipe lower the multi-similarity loss of a tiny binary net."""
    g = torch.Generator().manual_seed(0)
    protos = torch.rand(6, 3, 16, 16, generator=g)  # 6 places
    imgs = (protos.repeat(4, 1, 1, 1) + 0.1 * torch.rand(24, 3, 16, 16, generator=g)).clamp(0, 1)
    train = TrainSet((imgs * 255).to(torch.uint8), torch.arange(6).repeat(4), 6)
    m = build_model(
        "forestsnet",
        {
            "width": 8,
            "stem": "small",
            "image_size": [16, 16],
            "descriptor_dim": 32,
            "mixer_layers": 1,
            "out_rows": 2,
            "block": "bireal",
            "branch_gamma": 0.1,
            "weight_binarizer": "magnitude_aware_sign",
        },
    )
    stats = train_model(
        m,
        train,
        lr=3e-3,
        batch_size=12,
        epochs=12,
        seed=0,
        loss="multi_similarity",
        optimizer="adamw",
        schedule="cosine",
        warmup_epochs=1,
        input_norm=InputNorm("per_image"),
    )
    first, last = np.mean(stats.epoch_losses[:2]), np.mean(stats.epoch_losses[-2:])
    assert last < 0.7 * first


def _shifted_places(gen: torch.Generator, places: int, views: int, size: int = 32, shift: int = 4) -> torch.Tensor:
    """[places, views, 3, size, size] in [0, 1]: view 0 a random pattern of 2x4-pixel cells,
    the others the same pattern shifted by up to ``shift`` pixels and gamma-changed."""
    base = F.interpolate(
        torch.rand(places, 1, 8, 16, generator=gen), size=(size, size), mode="bilinear", align_corners=False
    )  # [P, 1, size, size]
    big = F.pad(base, (shift, shift, shift, shift), mode="reflect")
    out = []
    for v in range(views):
        oy, ox = torch.randint(0, 2 * shift + 1, (2,), generator=gen).tolist() if v else (shift, shift)
        x = big[:, :, oy : oy + size, ox : ox + size]
        if v:
            x = x.clamp_min(1e-4) ** torch.exp(0.5 * (2 * torch.rand(places, 1, 1, 1, generator=gen) - 1))
        out.append(x.expand(-1, 3, -1, -1))
    return torch.stack(out, 1)


def test_tiny_binary_forestsnet_learns_places_raw_pixels_miss():
    """Held-out places seen shifted by a few pixels: raw pixels fail, a binary net trained
    on other places with the recipe finds them (a test that it learns, not memorises)."""
    from vprsearch.vpr.baselines import raw_pixel_descriptors
    from vprsearch.vpr.evaluate import encode_images, evaluate_retrieval

    gen = torch.Generator().manual_seed(0)
    u8 = lambda x: (x * 255).round().to(torch.uint8).contiguous()  # noqa: E731
    tr, te = _shifted_places(gen, 48, 4), _shifted_places(gen, 24, 4)
    train = TrainSet(u8(tr.flatten(0, 1)), torch.arange(48).repeat_interleave(4), 48)
    db, q = u8(te[:, 0]), u8(te[:, 1:].flatten(0, 1))  # query i shows place i // 3
    positives = [np.array([i // 3]) for i in range(len(q))]
    raw = evaluate_retrieval(raw_pixel_descriptors(db.numpy()), raw_pixel_descriptors(q.numpy()), positives)["recall@1"]
    torch.manual_seed(0)
    m = build_model(
        "forestsnet",
        {
            "width": 8,
            "stem": "small",
            "stage1_stride": 2,
            "out_stage": 3,
            "image_size": [32, 32],
            "descriptor_dim": 64,
            "mixer_layers": 1,
            "out_rows": 2,
            "block": "bireal",
            "branch_gamma": 0.1,
            "weight_binarizer": "magnitude_aware_sign",
        },
    )
    norm = InputNorm("per_image")
    train_model(
        m,
        train,
        lr=1e-2,
        batch_size=32,
        epochs=15,
        seed=0,
        loss="multi_similarity",
        optimizer="adamw",
        schedule="cosine",
        warmup_epochs=1,
        input_norm=norm,
        augment=False,
    )
    learnt = evaluate_retrieval(encode_images(m, db, 64, norm)[0], encode_images(m, q, 64, norm)[0], positives)[
        "recall@1"
    ]
    assert raw < 0.15  # chance is 1/24
    assert learnt > raw + 0.3


def test_channels_last_trains_the_same_model_up_to_rounding_and_hands_it_back_as_usual():
    """channels_last (NHWC convolutions, faster on CPUs) starts on the default layout's loss
    curve up to float rounding and learns as it does, gives back the usual layout, and a
    checkpoint records it only when on (a checkpoint of before still matches)."""
    g = torch.Generator().manual_seed(1)
    protos = torch.rand(6, 3, 16, 16, generator=g)
    imgs = (protos.repeat(4, 1, 1, 1) + 0.1 * torch.rand(24, 3, 16, 16, generator=g)).clamp(0, 1)
    train = TrainSet((imgs * 255).to(torch.uint8), torch.arange(6).repeat(4), 6)
    cfg = {"width": 8, "stem": "small", "image_size": [16, 16], "descriptor_dim": 32, "mixer_layers": 1, "out_rows": 2}
    curves, models = [], []
    for layout in (False, True):
        torch.manual_seed(0)
        m = build_model("forestsnet", cfg, num_places=6)
        stats = train_model(
            m,
            train,
            lr=3e-3,
            batch_size=12,
            epochs=3,
            seed=0,
            stop_epoch=3,
            channels_last=layout,
            input_norm=InputNorm("per_image"),
        )
        curves.append(stats.epoch_losses)
        models.append(m)
        assert ("channels_last" in stats.checkpoint.recipe) is layout
    # the first epoch agrees to float rounding; after it a binary net's signs near zero
    # flip apart, so the curves are two trainings of the same model, not one
    np.testing.assert_allclose(curves[1][0], curves[0][0], rtol=1e-4)
    assert curves[1][-1] < 0.2 * curves[1][0] and abs(curves[1][-1] - curves[0][-1]) < 0.1 * curves[0][0]
    for p in models[1].parameters():
        assert p.dim() != 4 or p.is_contiguous()  # the usual (NCHW) layout again
