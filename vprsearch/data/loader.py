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
from dataclasses import dataclass, field
from typing import Iterator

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
    "sequence": {"split", "database", "queries", "tolerance", "drop_dark", "place_frames", "gap"},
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
    """Training images uint8 [N, 3, H, W] and place labels int64 [N] in 0..num_places-1."""
    images: torch.Tensor
    labels: torch.Tensor
    num_places: int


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


def _check_split(value) -> tuple[float, float, float]:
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


def _check_spec(spec: dict) -> tuple[str, dict]:
    """(source, options) with every key checked; a clear ValueError otherwise."""
    if not isinstance(spec, dict):
        raise ValueError(f"data spec must be a dict, got {type(spec).__name__}")
    if "dataset" in spec and "path" in spec:
        raise ValueError("data spec: give either 'dataset' (embedded) or 'path' + 'format', not both")
    if "dataset" in spec:
        if spec["dataset"] != "synthetic":
            raise ValueError(f"data spec: unknown dataset {spec['dataset']!r}; allowed: ['synthetic'] "
                             f"(or 'path' + 'format' for a folder)")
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
        raise ValueError(f"data spec: unknown key(s) {unknown} for {source!r}; allowed: "
                         f"{base + sorted(FORMAT_OPTIONS[source])}")
    if SPLIT_KEY in opts:
        opts[SPLIT_KEY] = _check_split(opts[SPLIT_KEY])
    return source, opts


def _resolved_spec(source: str, spec: dict, opts: dict) -> dict:
    """The spec with every default filled in, so that spelling a default out keeps the fingerprint."""
    fn = build_synthetic if source == "synthetic" else READERS[source]
    defaults = {k: v.default for k, v in inspect.signature(fn).parameters.items()
                if k in FORMAT_OPTIONS[source] and v.default is not inspect.Parameter.empty}
    base = {"dataset": "synthetic"} if source == "synthetic" else \
        {"path": os.path.abspath(spec["path"]), "format": source}
    merged = {**defaults, **opts}
    if "split" in merged:
        merged["split"] = [float(f) for f in merged["split"]]
    return {**base, **merged}


def _fingerprint(spec: dict, image_size: tuple[int, int], seed: int | None, out: ReaderOutput) -> str:
    """SHA-256 over the resolved spec, image size, seed where it matters, each file's (path, size, mtime)."""
    files = []
    for p in out.files:
        st = os.stat(p)
        files.append([os.path.abspath(p), st.st_size, st.st_mtime_ns])
    payload = {"spec": spec, "image_size": list(image_size), "seed": seed, "files": files,
               "generator": out.info.get("cache_key")}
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
    ev = lambda e: EvalSet(_to_tensor(e.database), _to_tensor(e.queries), e.positives, e.database_names,
                           e.query_names, e.query_conditions)
    train = TrainSet(_to_tensor(out.train.images), torch.from_numpy(out.train.labels.astype(np.int64)),
                     out.train.num_places)
    val, test = ev(out.val), ev(out.test)
    for name, e in (("val", val), ("test", test)):
        if len(e.database) == 0 or len(e.queries) == 0:
            raise DataError(f"{spec.get('path', source)}: the {name} split has no database images or no queries "
                            f"(database {len(e.database)}, queries {len(e.queries)}); adjust 'split'")
    info = {**out.info, "source": str(spec.get("path", "synthetic")), "image_size": list(size),
            "train_images": len(train.images), "train_places": train.num_places,
            "val_database": len(val.database), "val_queries": len(val.queries),
            "test_database": len(test.database), "test_queries": len(test.queries)}
    return VPRData(train, val, test, _fingerprint(_resolved_spec(source, spec, opts), size, fp_seed, out), info)


def normalise(images_uint8: torch.Tensor) -> torch.Tensor:
    """uint8 [B, 3, H, W] -> float32 [B, 3, H, W]: (x / 255 - MEAN) / STD, ImageNet MEAN / STD per channel."""
    x = images_uint8.float() / 255.0
    return _standardise(x)


def _standardise(x: torch.Tensor) -> torch.Tensor:
    mean = torch.tensor(MEAN, dtype=x.dtype).view(1, 3, 1, 1)
    std = torch.tensor(STD, dtype=x.dtype).view(1, 3, 1, 1)
    return (x - mean) / std


def augment(x: torch.Tensor, generator: torch.Generator, shift: float = 0.08, brightness: float = 0.15,
            contrast: float = 0.2) -> torch.Tensor:
    """Light augmentation of float images in [0, 1], [B, 3, H, W] -> [B, 3, H, W].

    Random crop/shift: reflection-pad by m = round(shift * size) pixels and crop the
    original size at a random offset (integer indexing, much faster on CPU than
    ``grid_sample``); then per image x' = (x - mean(x)) * c + mean(x) + b with
    c ~ U(1 - contrast, 1 + contrast), b ~ U(-brightness, brightness), clipped to [0, 1].
    """
    B, C, H, W = x.shape
    my, mx = round(shift * H), round(shift * W)
    if my or mx:
        xp = F.pad(x, (mx, mx, my, my), mode="reflect")  # [B, C, H + 2my, W + 2mx]
        oy = torch.randint(0, 2 * my + 1, (B,), generator=generator)
        ox = torch.randint(0, 2 * mx + 1, (B,), generator=generator)
        rows = (oy[:, None] + torch.arange(H))[:, :, None]  # [B, H, 1]
        cols = (ox[:, None] + torch.arange(W))[:, None, :]  # [B, 1, W]
        x = xp.permute(0, 2, 3, 1)[torch.arange(B)[:, None, None], rows, cols].permute(0, 3, 1, 2)  # [B, C, H, W]
    u = torch.rand(B, 2, generator=generator)  # [B, 2]
    c = (1 + contrast * (2 * u[:, 0] - 1)).view(B, 1, 1, 1)
    b = (brightness * (2 * u[:, 1] - 1)).view(B, 1, 1, 1)
    m = x.mean(dim=(1, 2, 3), keepdim=True)
    return ((x - m) * c + m + b).clamp(0, 1).contiguous()


class TrainBatches:
    """One epoch of (images float [B, 3, H, W] normalised, labels int64 [B]) in P x K batches.

    Each epoch every training image is used exactly once: each place's images are shuffled
    and cut into groups of K = ``images_per_place`` (the last group of a place may be
    smaller), the groups are shuffled and packed P = batch_size // K groups per batch. A
    last batch of a single image holds it twice (BatchNorm needs two).
    All randomness comes from ``generator`` (default: seeded with 0); successive epochs
    (iterations) continue its stream, so they differ and are reproducible.
    """

    def __init__(self, train: TrainSet, batch_size: int, images_per_place: int = 4, augment: bool = True,
                 generator: torch.Generator | None = None) -> None:
        if int(batch_size) < 1 or int(images_per_place) < 1:
            raise ValueError(f"TrainBatches: batch_size and images_per_place must be >= 1, "
                             f"got {batch_size}, {images_per_place}")
        if len(train.images) == 0:
            raise ValueError("TrainBatches: the training set is empty")
        self.train = train
        self.k = min(int(images_per_place), int(batch_size))
        self.p = max(1, int(batch_size) // self.k)
        self.augment = augment
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        labels = train.labels.numpy()
        order = np.argsort(labels, kind="stable")
        cuts = np.flatnonzero(np.diff(labels[order])) + 1
        self.places = [torch.from_numpy(g) for g in np.split(order, cuts)]  # image indices per place
        self.num_groups = sum(math.ceil(len(g) / self.k) for g in self.places)

    def __len__(self) -> int:
        return math.ceil(self.num_groups / self.p)

    def _epoch_batches(self) -> list[torch.Tensor]:
        g = self.generator
        groups = []
        for idx in self.places:
            idx = idx[torch.randperm(len(idx), generator=g)]
            groups += list(torch.split(idx, self.k))
        perm = torch.randperm(len(groups), generator=g).tolist()
        groups = [groups[i] for i in perm]
        batches = [torch.cat(groups[i:i + self.p]) for i in range(0, len(groups), self.p)]
        if len(batches[-1]) == 1:  # BatchNorm needs two: repeat it (augmentation makes them differ)
            batches[-1] = batches[-1].repeat(2)
        return batches

    def __iter__(self) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        for idx in self._epoch_batches():
            x = self.train.images[idx].float() / 255.0  # [B, 3, H, W]
            if self.augment:
                x = augment(x, self.generator)
            yield _standardise(x), self.train.labels[idx]
