"""Export a trial's model from a run folder as a deployable file.

``export_trial(run_dir, trial, out)`` takes ``trials/<n>/model.vprs`` of a run (``trial
= "best"``: ``leaderboard["best"]["number"]``) and writes a deployable file in the same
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
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._version import __version__
from ..fileio import atomic_path
from ..vpr.size import FORMAT_VERSION, PackedFileError, load_packed, read_packed_header, save_packed
from .model import DeployError, _check_eval_metadata, _device, load_model


def _read_leaderboard(run_dir: Path) -> dict:
    if not run_dir.is_dir():
        raise DeployError(f"run folder not found: {run_dir}")
    f = run_dir / "leaderboard.json"
    if not f.is_file():
        raise DeployError(f"{run_dir} has no leaderboard.json (not a vprsearch run folder?)")
    try:
        lb = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        raise DeployError(f"{f}: cannot read the leaderboard ({e})") from None
    if not isinstance(lb, dict) or not isinstance(lb.get("trials", []), list):
        raise DeployError(f"{f}: not a vprsearch leaderboard (expected an object with 'trials')")
    # what _find_trial reads: trial objects with an integer "number" (and "best" alike)
    entries = [("best", lb["best"])] if lb.get("best") is not None else []
    entries += [(f"trials[{i}]", t) for i, t in enumerate(lb.get("trials", []))]
    for where, t in entries:
        if not isinstance(t, dict) or isinstance(t.get("number"), bool) or not isinstance(t.get("number"), int):
            raise DeployError(
                f"{f}: {where} is not a trial object with an integer 'number' (not a vprsearch leaderboard?)"
            )
    if lb.get("run") is not None and not isinstance(lb["run"], dict):
        raise DeployError(f"{f}: 'run' is not an object (not a vprsearch leaderboard?)")
    return lb


def _find_trial(lb: dict, trial: str | int, run_dir: Path) -> dict:
    """The leaderboard entry of ``trial`` ("best" or a trial number)."""
    if trial is None or str(trial).strip().lower() == "best":
        best = lb.get("best")
        if not best:
            raise DeployError(f"run {run_dir} has no successful trial yet (leaderboard 'best' is null)")
        number = int(best["number"])
    else:
        try:
            number = int(str(trial).strip())
        except ValueError:
            raise DeployError(f"trial must be 'best' or a trial number, got {trial!r}") from None
    for t in lb.get("trials", []):
        if int(t.get("number", -1)) == number:
            return t
    if lb.get("best") and int(lb["best"].get("number", -1)) == number:
        return lb["best"]
    known = sorted(int(t["number"]) for t in lb.get("trials", []) if "number" in t)
    span = f"{known[0]}..{known[-1]}" if known else "none"
    raise DeployError(f"trial {number} is not in run {run_dir} (trials: {span})")


def resolve_trial_model(run_dir: str | os.PathLike, trial: str | int = "best") -> tuple[Path, dict, dict]:
    """(path of ``trials/<n>/model.vprs``, the trial's leaderboard entry, the leaderboard)."""
    run_dir = Path(run_dir)
    lb = _read_leaderboard(run_dir)
    entry = _find_trial(lb, trial, run_dir)
    n = int(entry["number"])
    f = run_dir / "trials" / str(n) / "model.vprs"
    if not f.is_file():
        status = entry.get("status")
        why = f" (status {status}: {entry.get('reason')})" if status not in (None, "ok") else ""
        raise DeployError(
            f"run {run_dir} kept no model for trial {n}{why}: {f} is missing; "
            f"models are kept only for runs started with --keep-models"
        )
    return f, entry, lb


def _obj(x: Any) -> dict:
    """``x`` when it is a JSON object, else {} (optional leaderboard blocks of any shape)."""
    return x if isinstance(x, dict) else {}


def deploy_metadata(meta: dict, entry: dict, lb: dict, trial_file: Path) -> dict:
    """The exported file's metadata: the trial's (model, config, eval, image_size,
    normalisation, metrics) plus what a robot needs to trust and rebuild it."""
    cfg = meta.get("config") or {}
    ev = dict(meta.get("eval") or {})
    run = _obj(lb.get("run"))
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
                "trial": int(entry["number"]),
                "params": entry.get("params"),
                "seed": entry.get("seed"),
                "value": entry.get("value"),
                "tiebreak_value": entry.get("tiebreak_value"),
                "metrics": entry.get("metrics"),
                "is_best": bool(lb.get("best")) and int(lb["best"].get("number", -1)) == int(entry["number"]),
                "trial_file": str(trial_file),
            },
            "exported": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }
    )
    return out


def export_trial(
    run_dir: str | os.PathLike,
    trial: str | int = "best",
    out: str | os.PathLike = "model.vprs",
    device: str | None = None,
) -> dict:
    """Write the deployable model of ``trial`` of a run to ``out`` (a file, or a folder:
    ``<out>/<run>-trial<n>.vprs``). Returns {"path", "bytes", "trial", "value", "score",
    "metadata"}; with ``device``, also ``"checked_on"``: the written file was loaded back
    and encoded two images there (the export itself is CPU work, its bytes are the same
    whatever the device)."""
    dev = _device(device)  # checked before anything is written
    trial_file, entry, lb = resolve_trial_model(run_dir, trial)
    try:
        model, meta = load_packed(trial_file)
        src = read_packed_header(trial_file)
    except PackedFileError as e:
        raise DeployError(str(e)) from None
    _check_eval_metadata(meta, trial_file)  # never export a file load_model would refuse
    n = int(entry["number"])
    out = Path(out)
    if out.is_dir():
        out = out / f"{(lb.get('run') or {}).get('name') or Path(run_dir).name}-trial{n}.vprs"
    if out.resolve() == trial_file.resolve():
        raise DeployError(f"output {out} is the trial's own model file; choose another path")
    out.parent.mkdir(parents=True, exist_ok=True)
    new_meta = deploy_metadata(meta, entry, lb, trial_file)
    try:
        with atomic_path(out, fsync=False) as tmp:
            nbytes = save_packed(model, tmp, new_meta)
            dst = read_packed_header(tmp)
            # the weights must be exactly the trial's: same data section length and CRC32
            if (dst["data_nbytes"], dst["crc32"]) != (src["data_nbytes"], src["crc32"]):
                raise DeployError(f"export of {trial_file} changed the weights (data section differs); not written")
    except (OSError, ValueError) as e:
        if isinstance(e, DeployError):
            raise
        raise DeployError(f"cannot write {out}: {e}") from None
    result = {
        "path": str(out),
        "bytes": nbytes,
        "trial": n,
        "value": entry.get("value"),
        "score": (lb.get("run") or {}).get("score"),
        "metadata": new_meta,
    }
    if dev is not None:
        result["checked_on"] = _check_on_device(out, dev)
    return result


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


def export_main(run_dir: str, trial: str, out: str, device: str | None = None) -> int:
    """``vprsearch export RUN_DIR [--trial best|N] --out FILE [--device D]``: print what was
    written, return 0."""
    r = export_trial(run_dir, trial, out, device=device)
    src = r["metadata"]["source"]
    value = "n/a" if r["value"] is None else f"{r['value']:.6g}"
    m = src.get("metrics") or {}
    size = f", deployed size {m['size_mib']:.4f} MiB" if isinstance(m.get("size_mib"), (int, float)) else ""
    print(f"exported trial {r['trial']} of run {src.get('run')} ({r['score'] or 'score'} = {value}{size})")
    print(f"wrote {r['path']} ({r['bytes']:,} bytes, packed format v{FORMAT_VERSION}, code {r['metadata']['code']})")
    if "checked_on" in r:
        c = r["checked_on"]
        print(f"checked: the exported file encodes on {c['device']} ({c['descriptor_dim']}-D descriptors)")
    return 0
