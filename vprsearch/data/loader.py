"""Data for a trial: spec -> train / val / test tensors, normalisation and training batches.

``load_data(spec, image_size)`` reads the embedded synthetic set (``{"dataset":
"synthetic", ...}``) or a folder (``{"path": ..., "format": "sequence" | "vprbench" |
"utm" | "places", ...}``) into uint8 tensors [N, 3, H, W] held in memory. The three splits
have disjoint places; the HPO objective uses ``val``, ``test`` is for the best
configuration only. ``TrainBatches`` yields P places x K images per batch with light
tensor augmentation (:mod:`vprsearch.data.batches`); ``normalize`` maps uint8 to the
ImageNet statistics and ``InputNorm`` is a model's input normalisation
(:mod:`vprsearch.data.norm`). The splits' types live in :mod:`vprsearch.data.sets`, below
the loader, the batches and the normalisation alike.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import os

import numpy as np
import torch

from .formats.base import DataError, ReaderOutput
from .formats.readers import READERS
from .sets import EvalSet, TrainSet, VPRData
from .synthetic import SYNTHETIC_DEFAULTS, build_synthetic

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


def _to_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 [N, H, W, 3] numpy -> uint8 [N, 3, H, W] contiguous tensor."""
    return torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2)))


def _check_split(value, source: str) -> tuple[float, float, float] | str:
    """The ``split`` of a data spec: 3 positive fractions (train, val, test) summing to 1,
    as a list, tuple or ``{train, val, test}`` dict; for ``sequence`` data also a split mode
    name (``"contiguous"`` | ``"blocks"``, with the default fractions), returned as is."""
    if isinstance(value, str):
        from .formats.sequence import SPLIT_MODES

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
    from .formats.base import DEFAULT_SPLIT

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
