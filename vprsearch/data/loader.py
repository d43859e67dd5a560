"""Data for a trial: spec -> train / val / test tensors, normalisation and training batches.

``load_data(spec, image_size)`` reads the embedded synthetic set (``{"dataset":
"synthetic", ...}``) or a folder (``{"path": ..., "format": "sequence" | "vprbench" |
"utm" | "places", ...}``) into uint8 tensors [N, 3, H, W] held in memory. The three splits
have disjoint places; the HPO objective uses ``val``, ``test`` is for the best
configuration only. ``TrainBatches`` yields P places x K images per batch with light
tensor augmentation; ``normalise`` maps uint8 to the ImageNet statistics.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from .formats import READERS, DataError, ReaderOutput
from .synthetic import SYNTHETIC_DEFAULTS, build_synthetic

# ImageNet channel statistics (RGB, images in [0, 1]): the usual choice for ResNets.
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)

SPLIT_KEY = "split"
# Allowed spec keys per source (besides "dataset" / "path" + "format").
FORMAT_OPTIONS = {
    "synthetic": set(SYNTHETIC_DEFAULTS),
    "sequence": {
        "split",
        "database",
        "queries",
        "tolerance",
        "drop_dark",
        "place_frames",
        "gap",
        "split_mode",
        "block_frames",
    },
    "vprbench": {"split", "query_dir", "ref_dir", "ground_truth"},
    "utm": {"split", "radius", "database_dir", "queries_dir"},
    "places": {"split", "database"},
}


@dataclass
class EvalSet:
    """One retrieval problem: database / query images uint8 [N, 3, H, W], positives per query.

    ``query_conditions`` (extra, may be None) names each query's condition so recall can
    be reported per condition.
    """

    database: torch.Tensor
    queries: torch.Tensor
    positives: list[np.ndarray]
    database_names: list[str]
    query_names: list[str]
    query_conditions: list[str] | None = None


@dataclass
class TrainSet:
    """Training images uint8 [N, 3, H, W] and place labels int64 [N] in 0..num_places-1.

    ``positions`` (int64 [N] or None): route position of each image (sequence data), so
    that metric-learning batches can take neighbouring frames as positives and never use
    frames within ``tolerance`` of each other as negatives (``vpr.losses.pair_masks``).
    """

    images: torch.Tensor
    labels: torch.Tensor
    num_places: int
    positions: torch.Tensor | None = None
    tolerance: int = 0


@dataclass
class VPRData:
    train: TrainSet
    val: EvalSet
    test: EvalSet
    fingerprint: str
    info: dict = field(default_factory=dict)


def _to_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 [N, H, W, 3] numpy -> uint8 [N, 3, H, W] contiguous tensor."""
    return torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2)))


def _check_split(value, source: str) -> tuple[float, float, float] | str:
    """The ``split`` of a data spec: 3 positive fractions (train, val, test) summing to 1,
    as a list, tuple or ``{train, val, test}`` dict; for ``sequence`` data also a split mode
    name (``"contiguous"`` | ``"blocks"``, with the default fractions), returned as is."""
    if isinstance(value, str):
        from .formats import SPLIT_MODES

        if source != "sequence":
            raise ValueError(
                f"data spec: split {value!r} names a split mode, which only sequence data "
                f"has; {source!r} takes 3 fractions (train, val, test)"
            )
        if value not in SPLIT_MODES:
            raise ValueError(
                f"data spec: split must be 3 fractions (train, val, test) or one of {list(SPLIT_MODES)}, got {value!r}"
            )
        return value
    if isinstance(value, dict):
        if set(value) != {"train", "val", "test"}:
            raise ValueError(f"data spec: split dict must have keys train, val, test; got {sorted(value)}")
        value = (value["train"], value["val"], value["test"])
    try:
        fr = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"data spec: split must be 3 fractions (train, val, test), got {value!r}") from None
    if len(fr) != 3 or min(fr) <= 0 or not math.isclose(sum(fr), 1.0, abs_tol=1e-6):
        raise ValueError(f"data spec: split must be 3 positive fractions summing to 1, got {value!r}")
    return fr


def _canonical_split(merged: dict) -> dict:
    """A resolved sequence spec with ``split: <mode>`` spelled as the default fractions plus
    ``split_mode``, and an absent mode as ``contiguous``, so that equal cuts share a fingerprint."""
    from .formats import DEFAULT_SPLIT

    if "split_mode" not in merged and not isinstance(merged.get("split"), str):
        return merged  # not a sequence spec
    out = dict(merged)
    if isinstance(out.get("split"), str):
        out["split_mode"], out["split"] = out["split"], list(DEFAULT_SPLIT)
    if out.get("split_mode") is None:
        out["split_mode"] = "contiguous"
    return out


def _check_spec(spec: dict) -> tuple[str, dict]:
    """(source, options) with every key checked; a clear ValueError otherwise."""
    if not isinstance(spec, dict):
        raise ValueError(f"data spec must be a dict, got {type(spec).__name__}")
    if "dataset" in spec and "path" in spec:
        raise ValueError("data spec: give either 'dataset' (embedded) or 'path' + 'format', not both")
    if "dataset" in spec:
        if spec["dataset"] != "synthetic":
            raise ValueError(
                f"data spec: unknown dataset {spec['dataset']!r}; allowed: ['synthetic'] "
                f"(or 'path' + 'format' for a folder)"
            )
        source, opts = "synthetic", {k: v for k, v in spec.items() if k != "dataset"}
    elif "path" in spec:
        source = spec.get("format")
        if source not in READERS:
            raise ValueError(f"data spec: format {source!r} is not one of {sorted(READERS)}")
        opts = {k: v for k, v in spec.items() if k not in ("path", "format")}
    else:
        raise ValueError(f"data spec needs 'dataset' or 'path' + 'format', got keys {sorted(spec)}")
    unknown = sorted(set(opts) - FORMAT_OPTIONS[source])
    if unknown:
        base = ["dataset"] if source == "synthetic" else ["path", "format"]
        raise ValueError(
            f"data spec: unknown key(s) {unknown} for {source!r}; allowed: {base + sorted(FORMAT_OPTIONS[source])}"
        )
    if SPLIT_KEY in opts:
        opts[SPLIT_KEY] = _check_split(opts[SPLIT_KEY], source)
    return source, opts


def _resolved_spec(source: str, spec: dict, opts: dict) -> dict:
    """The spec with every default filled in, so that spelling a default out keeps the fingerprint."""
    fn = build_synthetic if source == "synthetic" else READERS[source]
    defaults = {
        k: v.default
        for k, v in inspect.signature(fn).parameters.items()
        if k in FORMAT_OPTIONS[source] and v.default is not inspect.Parameter.empty
    }
    base = (
        {"dataset": "synthetic"} if source == "synthetic" else {"path": os.path.abspath(spec["path"]), "format": source}
    )
    merged = _canonical_split({**defaults, **opts})
    if "split" in merged:
        merged["split"] = [float(f) for f in merged["split"]]
    return {**base, **merged}


def _fingerprint(spec: dict, image_size: tuple[int, int], seed: int | None, out: ReaderOutput) -> str:
    """SHA-256 over the resolved spec, image size, seed where it matters, each file's (path, size, mtime)."""
    files = []
    for p in out.files:
        st = os.stat(p)
        files.append([os.path.abspath(p), st.st_size, st.st_mtime_ns])
    payload = {
        "spec": spec,
        "image_size": list(image_size),
        "seed": seed,
        "files": files,
        "generator": out.info.get("cache_key"),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def load_data(spec: dict, image_size: tuple[int, int], seed: int = 0, cache_dir: str | None = None) -> VPRData:
    """Load the data a spec names, resized to ``image_size = (H, W)``.

    ``seed`` drives the synthetic generator and the place shuffle of ``places``; it does
    not change ``sequence``, ``vprbench`` or ``utm`` data. ``cache_dir`` is where the
    synthetic bank is cached (default env ``VPRSEARCH_CACHE`` or ``~/.cache/vprsearch``).
    """
    source, opts = _check_spec(spec)
    if len(image_size) != 2 or min(int(s) for s in image_size) < 8:
        raise ValueError(f"image_size must be (H, W) with both >= 8, got {image_size!r}")
    size = (int(image_size[0]), int(image_size[1]))
    if source == "synthetic":
        out = build_synthetic(size, seed=seed, cache_dir=cache_dir, **opts)
        fp_seed = seed
    else:
        kwargs = dict(opts)
        if source == "places":
            kwargs["seed"] = seed
        out = READERS[source](spec["path"], size, **kwargs)
        fp_seed = seed if source == "places" else None
    ev = lambda e: EvalSet(
        _to_tensor(e.database), _to_tensor(e.queries), e.positives, e.database_names, e.query_names, e.query_conditions
    )
    positions = getattr(out.train, "positions", None)
    train = TrainSet(
        _to_tensor(out.train.images),
        torch.from_numpy(out.train.labels.astype(np.int64)),
        out.train.num_places,
        None if positions is None else torch.from_numpy(np.asarray(positions, np.int64)),
        int(out.info.get("tolerance", 0)),
    )
    val, test = ev(out.val), ev(out.test)
    for name, e in (("val", val), ("test", test)):
        if len(e.database) == 0 or len(e.queries) == 0:
            raise DataError(
                f"{spec.get('path', source)}: the {name} split has no database images or no queries "
                f"(database {len(e.database)}, queries {len(e.queries)}); adjust 'split'"
            )
    info = {
        **out.info,
        "source": str(spec.get("path", "synthetic")),
        "image_size": list(size),
        "train_images": len(train.images),
        "train_places": train.num_places,
        "val_database": len(val.database),
        "val_queries": len(val.queries),
        "test_database": len(test.database),
        "test_queries": len(test.queries),
    }
    return VPRData(train, val, test, _fingerprint(_resolved_spec(source, spec, opts), size, fp_seed, out), info)


def normalise(images_uint8: torch.Tensor) -> torch.Tensor:
    """uint8 [B, 3, H, W] -> float32 [B, 3, H, W]: (x / 255 - MEAN) / STD, ImageNet MEAN / STD per channel."""
    x = images_uint8.float() / 255.0
    return _standardise(x)


def _standardise(x: torch.Tensor) -> torch.Tensor:
    mean = torch.tensor(MEAN, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


INPUT_NORMS = ("per_image", "dataset", "imagenet")


def per_image_zscore(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """float [B, 3, H, W] -> (x - mean(x)) / (std(x) + eps) per image, over C, H and W.

    What makes raw pixels work at all under seasonal change (SeqSLAM's patch
    normalisation, the raw-pixel baseline): it cancels global brightness and contrast.
    """
    m = x.mean(dim=(1, 2, 3), keepdim=True)  # [B, 1, 1, 1]
    s = x.std(dim=(1, 2, 3), keepdim=True)  # [B, 1, 1, 1]
    return (x - m) / (s + eps)


def dataset_stats(images_uint8: torch.Tensor) -> tuple[list[float], list[float]]:
    """Per-channel mean and std of uint8 images [N, 3, H, W] in [0, 1] units (for ``dataset``)."""
    x = images_uint8.double() / 255.0
    mean = x.mean(dim=(0, 2, 3))
    std = x.std(dim=(0, 2, 3)).clamp_min(1e-6)
    return [float(v) for v in mean], [float(v) for v in std]


class InputNorm:
    """The input normalisation of a model: uint8 or [0, 1] float images -> network input.

    ``mode``: ``per_image`` (:func:`per_image_zscore`), ``dataset`` (per-channel mean / std
    measured on the training images, stored as ``mean`` / ``std``) or ``imagenet`` (the
    ImageNet constants, the reading of models exported before input_norm existed).
    ``to_dict()`` is what a trial and an exported model record, ``from_dict`` reads it back,
    so evaluation applies exactly the training transform.
    """

    def __init__(
        self, mode: str = "per_image", mean: list[float] | None = None, std: list[float] | None = None
    ) -> None:
        if mode not in INPUT_NORMS:
            raise ValueError(f"input_norm: unknown value {mode!r}; allowed: {', '.join(INPUT_NORMS)}")
        if mode == "dataset" and (mean is None or std is None or len(mean) != 3 or len(std) != 3):
            raise ValueError("input_norm 'dataset' needs three channel means and stds")
        self.mode = mode
        self.mean = list(MEAN) if mode == "imagenet" else mean
        self.std = list(STD) if mode == "imagenet" else std

    @classmethod
    def for_training(cls, mode: str, train: TrainSet) -> InputNorm:
        """The normalisation of ``mode``, with statistics from ``train`` where it needs them."""
        if mode == "dataset":
            return cls(mode, *dataset_stats(train.images))
        return cls(mode)

    @classmethod
    def from_dict(cls, d: dict | str | None) -> InputNorm:
        if d is None:
            return cls("imagenet")
        if isinstance(d, str):
            return cls(d)
        return cls(d.get("mode", "imagenet"), d.get("mean"), d.get("std"))

    def to_dict(self) -> dict:
        out: dict = {"mode": self.mode}
        if self.mode != "per_image":
            out.update(mean=self.mean, std=self.std)
        return out

    def from_unit(self, x: torch.Tensor) -> torch.Tensor:
        """float images in [0, 1] [B, 3, H, W] -> network input [B, 3, H, W]."""
        if self.mode == "per_image":
            return per_image_zscore(x)
        mean = torch.tensor(self.mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(self.std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
        return (x - mean) / std

    def __call__(self, images_uint8: torch.Tensor) -> torch.Tensor:
        """uint8 [B, 3, H, W] -> network input float32 [B, 3, H, W]."""
        return self.from_unit(images_uint8.float() / 255.0)


def augment(
    x: torch.Tensor,
    generator: torch.Generator,
    shift: float = 0.08,
    brightness: float = 0.15,
    contrast: float = 0.2,
    gamma: float = 0.0,
    gradient: float = 0.0,
    noise: float = 0.0,
) -> torch.Tensor:
    """Seeded augmentation of float images in [0, 1], [B, 3, H, W] -> [B, 3, H, W].

    Random crop/shift: reflection-pad by m = round(shift * size) pixels and crop the
    original size at a random offset (integer indexing, much faster on CPU than
    ``grid_sample``); then per image x' = (x - mean(x)) * c + mean(x) + b with
    c ~ U(1 - contrast, 1 + contrast), b ~ U(-brightness, brightness), clipped to [0, 1].
    Per-image z-scoring cancels b and c, so for seasons and illumination three more
    (each off at 0, drawn after the others so the old stream is unchanged):
    gamma x' = x^g, log g ~ U(-gamma, gamma); an illumination gradient
    x' = x * (1 + a * r), r a linear ramp in [-1, 1] across the image in a random
    direction, a ~ U(-gradient, gradient); Gaussian noise of standard deviation
    ~ U(0, noise).
    """
    B, C, H, W = x.shape
    dev = x.device  # random numbers come from the host generator, then move (same stream on any device)
    my, mx = round(shift * H), round(shift * W)
    if my or mx:
        xp = F.pad(x, (mx, mx, my, my), mode="reflect")  # [B, C, H + 2my, W + 2mx]
        oy = torch.randint(0, 2 * my + 1, (B,), generator=generator).to(dev)
        ox = torch.randint(0, 2 * mx + 1, (B,), generator=generator).to(dev)
        rows = (oy[:, None] + torch.arange(H, device=dev))[:, :, None]  # [B, H, 1]
        cols = (ox[:, None] + torch.arange(W, device=dev))[:, None, :]  # [B, 1, W]
        x = xp.permute(0, 2, 3, 1)[torch.arange(B, device=dev)[:, None, None], rows, cols].permute(
            0, 3, 1, 2
        )  # [B, C, H, W]
    u = torch.rand(B, 2, generator=generator).to(dev)  # [B, 2]
    c = (1 + contrast * (2 * u[:, 0] - 1)).view(B, 1, 1, 1)
    b = (brightness * (2 * u[:, 1] - 1)).view(B, 1, 1, 1)
    m = x.mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - m) * c + m + b).clamp(0, 1)
    if gamma > 0:
        g = torch.exp(gamma * (2 * torch.rand(B, generator=generator).to(dev) - 1)).view(B, 1, 1, 1)
        x = x.clamp_min(1e-6) ** g
    if gradient > 0:
        angle = 2 * math.pi * torch.rand(B, generator=generator).to(dev)  # [B]
        a = gradient * (2 * torch.rand(B, generator=generator).to(dev) - 1)  # [B]
        ys = torch.linspace(-1, 1, H, device=dev).view(1, H, 1)
        xs = torch.linspace(-1, 1, W, device=dev).view(1, 1, W)
        ramp = torch.cos(angle).view(B, 1, 1) * xs + torch.sin(angle).view(B, 1, 1) * ys  # [B, H, W]
        x = (x * (1 + a.view(B, 1, 1) * ramp)[:, None]).clamp(0, 1)
    if noise > 0:
        sd = noise * torch.rand(B, 1, 1, 1, generator=generator).to(dev)
        x = (x + sd * torch.randn(x.shape, generator=generator).to(dev)).clamp(0, 1)
    return x.contiguous()


# The photometric strengths of the VPR recipe (``augment: true`` with per-image input norm).
VPR_AUGMENT = {"shift": 0.08, "brightness": 0.15, "contrast": 0.2, "gamma": 0.4, "gradient": 0.3, "noise": 0.03}


class TrainBatches:
    """One epoch of (images float [B, 3, H, W] normalised, labels int64 [B]) in P x K batches.

    Groups of K = ``images_per_place`` images of one place are shuffled and packed
    P = batch_size // K groups per batch. A place's group:

    * by label (``positive_radius`` None or no ``train.positions``): each place's images
      are shuffled and cut into groups of K (the last group of a place may be smaller),
      so every training image is used exactly once per epoch;
    * by route position (sequence data, ``positive_radius`` r >= 0): one group per
      frame, K images drawn without replacement from the images within r frames of it
      (the frame under every condition, and its neighbours), so each epoch visits every
      frame once as an anchor. The labels of a batch are then the anchor frames, and
      ``with_positions=True`` also yields each image's route position [B] for
      :func:`vprsearch.vpr.losses.pair_masks`.

    A last batch of a single image holds it twice (BatchNorm needs two). All randomness
    comes from ``generator`` (default: seeded with 0, on the host); successive epochs
    continue its stream, so they differ and are reproducible. ``device``: where the
    images (moved there once), the batches and the augmentation live. ``input_norm`` (default ImageNet
    constants) maps [0, 1] images to the network input; ``augment_options`` are the
    keyword arguments of :func:`augment`.
    """

    def __init__(
        self,
        train: TrainSet,
        batch_size: int,
        images_per_place: int = 4,
        augment: bool = True,
        generator: torch.Generator | None = None,
        *,
        input_norm: InputNorm | None = None,
        augment_options: dict | None = None,
        positive_radius: int | None = None,
        with_positions: bool = False,
        device: torch.device | str = "cpu",
    ) -> None:
        if int(batch_size) < 1 or int(images_per_place) < 1:
            raise ValueError(
                f"TrainBatches: batch_size and images_per_place must be >= 1, got {batch_size}, {images_per_place}"
            )
        if len(train.images) == 0:
            raise ValueError("TrainBatches: the training set is empty")
        self.train = train
        self.device = torch.device(device)
        self.images = train.images.to(self.device)  # uint8, moved once (not per batch)
        self.k = min(int(images_per_place), int(batch_size))
        self.p = max(1, int(batch_size) // self.k)
        self.augment = augment
        self.augment_options = dict(augment_options or {})
        self.input_norm = input_norm or InputNorm("imagenet")
        self.with_positions = with_positions
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.by_position = positive_radius is not None and train.positions is not None
        if self.by_position:
            pos = train.positions.numpy()
            order = np.argsort(pos, kind="stable")
            sorted_pos = pos[order]
            self.anchors = np.unique(sorted_pos)
            lo = np.searchsorted(sorted_pos, self.anchors - int(positive_radius), side="left")
            hi = np.searchsorted(sorted_pos, self.anchors + int(positive_radius), side="right")
            self.places = [torch.from_numpy(order[a:b].copy()) for a, b in zip(lo, hi)]  # images within r
            self.num_groups = len(self.places)
        else:
            labels = train.labels.numpy()
            order = np.argsort(labels, kind="stable")
            cuts = np.flatnonzero(np.diff(labels[order])) + 1
            self.places = [torch.from_numpy(g) for g in np.split(order, cuts)]  # image indices per place
            self.num_groups = sum(math.ceil(len(g) / self.k) for g in self.places)

    def __len__(self) -> int:
        return math.ceil(self.num_groups / self.p)

    def _epoch_batches(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(image indices [B], labels [B]) per batch of one epoch."""
        g = self.generator
        groups: list[tuple[torch.Tensor, int]] = []
        for place, idx in enumerate(self.places):
            idx = idx[torch.randperm(len(idx), generator=g)]
            if self.by_position:
                groups.append((idx[: self.k], place))
            else:
                groups += [(part, -1) for part in torch.split(idx, self.k)]
        perm = torch.randperm(len(groups), generator=g).tolist()
        groups = [groups[i] for i in perm]
        batches = []
        for i in range(0, len(groups), self.p):
            chunk = groups[i : i + self.p]
            idx = torch.cat([c[0] for c in chunk])
            if self.by_position:
                labels = torch.cat([torch.full((len(c[0]),), c[1], dtype=torch.int64) for c in chunk])
            else:
                labels = self.train.labels[idx]
            batches.append((idx, labels))
        if len(batches[-1][0]) == 1:  # BatchNorm needs two: repeat it (augmentation makes them differ)
            batches[-1] = (batches[-1][0].repeat(2), batches[-1][1].repeat(2))
        return batches

    def __iter__(self) -> Iterator[tuple[torch.Tensor, ...]]:
        for idx, labels in self._epoch_batches():
            on_device = idx.to(self.device)
            x = self.images[on_device].float() / 255.0  # [B, 3, H, W]
            if self.augment:
                x = augment(x, self.generator, **self.augment_options)
            x = self.input_norm.from_unit(x)
            if self.with_positions:
                pos = None if self.train.positions is None else self.train.positions[idx].to(self.device)
                yield x, labels.to(self.device), pos
            else:
                yield x, labels.to(self.device)
