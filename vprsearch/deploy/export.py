"""Export a trial's model as a deployable file, from its trial record.

``export_record(record, out)`` takes a trial record (``vprsearch.deploy.records``: the
trial's leaderboard entry with ``model_file``, ``run_dir``, ``run`` and ``is_best``; this
package never reads a run folder) and writes a deployable file in the same
pickle-free, bit-packed format (``vprsearch.vpr.size``, format version 2: binarized
weights at their k bits, 1 bit for binary weights, everything else float32, a JSON
header validated against bounds before anything is allocated, a CRC32 of the data in
the header and a CRC32 trailer over header and data). It is re-saved through ``save_packed`` from the model
rebuilt by ``load_packed``, with the metadata extended (see ``deploy_metadata``); the
data section is checked to be byte-identical to the trial's (same length and CRC32), so
export changes no weight.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._version import __version__
from ..fileio import NotAFileError, atomic_path, check_regular_target
from ..vpr.packed import FORMAT_VERSION, PackedFileError, load_packed, read_packed_header, save_packed
from .model import DeployError, _check_eval_metadata, check_device, load_model


def _obj(x: Any) -> dict:
    """``x`` when it is a JSON object, else {} (optional leaderboard blocks of any shape)."""
    return x if isinstance(x, dict) else {}


def deploy_metadata(meta: dict, record: dict) -> dict:
    """The exported file's metadata: the trial's (model, config, eval, image_size,
    normalisation, metrics) plus what a robot needs to trust and rebuild it."""
    cfg = meta.get("config") or {}
    ev = dict(meta.get("eval") or {})
    run = _obj(record.get("run"))
    space = _obj(run.get("space"))
    out = dict(meta)
    out.update(
        {
            "vprsearch_version": __version__,
            "packed_format_version": FORMAT_VERSION,
            "architecture": {"model": meta.get("model"), "config": cfg},
            "binarizers": {
                k: cfg.get(k)
                for k in ("activation_binarizer", "weight_binarizer", "activation_bits", "weight_bits", "binary")
                if k in cfg
            },
            "code": ev.get("code", "float"),
            "minkowski_p": ev.get("minkowski_p"),
            "source": {
                "run": run.get("name"),
                "run_dir": run.get("dir"),
                "space": {"name": space.get("name"), "fingerprint": space.get("fingerprint")},
                "optimizer": _obj(run.get("optimizer")).get("name"),
                "score": run.get("score"),
                "direction": run.get("direction"),
                "tiebreak": run.get("tiebreak"),
                "trial": int(record["number"]),
                "params": record.get("params"),
                "seed": record.get("seed"),
                "value": record.get("value"),
                "tiebreak_value": record.get("tiebreak_value"),
                "metrics": record.get("metrics"),
                "is_best": bool(record.get("is_best")),
                "trial_file": str(record["model_file"]),
            },
            "exported": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }
    )
    return out


def export_record(record: dict, out: str | os.PathLike = "model.vprs", device: str | None = None) -> dict:
    """Write the deployable model of a trial record to ``out`` (a file, or a folder:
    ``<out>/<run>-trial<n>.vprs``). Returns {"path", "bytes", "trial", "value", "score",
    "metadata"}; with ``device``, also ``"checked_on"``: the written file was loaded back
    and encoded two images there (the export itself is CPU work, its bytes are the same
    whatever the device)."""
    dev = check_device(device)  # checked before anything is written
    trial_file = Path(record["model_file"])
    n = int(record["number"])
    out = _output_path(Path(out), record, n, trial_file)  # checked before the model is read
    try:
        model, meta = load_packed(trial_file)
        src = read_packed_header(trial_file)
    except PackedFileError as e:
        raise DeployError(str(e)) from None
    _check_eval_metadata(meta, trial_file)  # never export a file load_model would refuse
    out.parent.mkdir(parents=True, exist_ok=True)
    new_meta = deploy_metadata(meta, record)
    nbytes = _save_same_weights(model, out, new_meta, src, trial_file)
    result = {
        "path": str(out),
        "bytes": nbytes,
        "trial": n,
        "value": record.get("value"),
        "score": _obj(record.get("run")).get("score"),
        "metadata": new_meta,
    }
    if dev is not None:
        result["checked_on"] = _check_on_device(out, dev)
    return result


def _output_path(out: Path, record: dict, n: int, trial_file: Path) -> Path:
    """Where the export goes: ``out``, or ``<out>/<run>-trial<n>.vprs`` for a folder; never the
    trial's own file, nor a device, FIFO or socket (a rename would replace it)."""
    if out.is_dir():
        out = out / f"{_obj(record.get('run')).get('name') or Path(record['run_dir']).name}-trial{n}.vprs"
    if out.resolve() == trial_file.resolve():
        raise DeployError(f"output {out} is the trial's own model file; choose another path")
    try:
        check_regular_target(out)
    except NotAFileError as e:
        raise DeployError(str(e)) from None
    return out


def _save_same_weights(model: torch.nn.Module, out: Path, meta: dict, src: dict, trial_file: Path) -> int:
    """Save ``model`` with ``meta`` to ``out`` (atomically), only if its data section is
    the trial file's (header ``src``): the bytes written."""
    try:
        with atomic_path(out, fsync=False) as tmp:
            nbytes = save_packed(model, tmp, meta)
            dst = read_packed_header(tmp)
            # the weights must be exactly the trial's: same data section length and CRC32
            if (dst["data_nbytes"], dst["crc32"]) != (src["data_nbytes"], src["crc32"]):
                raise DeployError(f"export of {trial_file} changed the weights (data section differs); not written")
    except (OSError, ValueError) as e:
        if isinstance(e, DeployError):
            raise
        raise DeployError(f"cannot write {out}: {e}") from None
    return nbytes


def _check_on_device(path: Path, dev: torch.device) -> dict:
    """Load an exported file back and encode two seeded random images on ``dev``."""
    from ..device import device_name

    dm = load_model(path)
    H, W = dm.image_size
    images = np.random.default_rng(0).integers(0, 256, (2, 3, H, W), dtype=np.uint8)
    desc = dm.encode(images, device=dev)
    if not np.isfinite(desc).all():
        raise DeployError(f"{path}: the exported model gives non-finite descriptors on {dev}")
    return {"device": device_name(dev), "descriptor_dim": int(desc.shape[1])}


def print_export(r: dict) -> None:
    """What ``vprsearch export`` prints about an :func:`export_record` result."""
    src = r["metadata"]["source"]
    value = "n/a" if r["value"] is None else f"{r['value']:.6g}"
    m = src.get("metrics") or {}
    size = f", deployed size {m['size_mib']:.4f} MiB" if isinstance(m.get("size_mib"), (int, float)) else ""
    print(f"exported trial {r['trial']} of run {src.get('run')} ({r['score'] or 'score'} = {value}{size})")
    print(f"wrote {r['path']} ({r['bytes']:,} bytes, packed format v{FORMAT_VERSION}, code {r['metadata']['code']})")
    if "checked_on" in r:
        c = r["checked_on"]
        print(f"checked: the exported file encodes on {c['device']} ({c['descriptor_dim']}-D descriptors)")
