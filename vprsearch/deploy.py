"""Deploy a trained descriptor model: export it from a run, load it, evaluate it on a new route.

``export_trial(run_dir, trial, out)`` takes ``trials/<n>/model.vprs`` of a run (``trial
= "best"``: ``leaderboard["best"]["number"]``) and writes a deployable file in the same
pickle-free, bit-packed format (``vprsearch.vpr.size``, format version 2: binarized
weights at their k bits, 1 bit for binary weights, everything else float32, a JSON
header validated against bounds before anything is allocated, a CRC32 of the data in
the header and a CRC32 trailer over header and data). It is re-saved through ``save_packed`` from the model
rebuilt by ``load_packed``, with the metadata extended (see ``deploy_metadata``); the
data section is checked to be byte-identical to the trial's (same length and CRC32), so
export changes no weight.

``load_model(path)`` returns a :class:`DeployedModel`: ``encode(images)`` gives float32
descriptors (images resized to the model's ``image_size`` with ``cv2.INTER_AREA`` when
needed, normalised as recorded: "imagenet" = ``(x / 255 - MEAN) / STD``), ``codes(images)``
the database codes (``vprsearch.vpr.codes.encode``: float, uint8 = ROADL Eq. 6, bits,
sign).

``evaluate_model(model, data, format)`` encodes the database and the queries of a whole
folder (every frame: split fractions (0, 0, 1), no gap; ``synthetic``: its test split)
and reports Recall@1/5/10/20, AUC-PR, precision at recall 0..100 %, timings and storage
(definitions in ``vprsearch.evaluate``).

Every bad input is a :class:`DeployError` (a ValueError) with a one-line message naming
the path / value and what is allowed; a model file is untrusted input (truncated, foreign,
edited or crafted headers are refused by ``vprsearch.vpr.size``, and the evaluation
settings in its metadata are checked here before they are used).
"""
from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from ._version import __version__
from .data.formats import READERS, DataError
from .data.loader import FORMAT_OPTIONS, INPUT_NORMS, EvalSet, InputNorm, load_data
from .errors import VprsearchError
from .evaluate import RECALL_LEVELS, encode_images, evaluate_retrieval
from .fileio import atomic_path, json_clean
from .vpr.codes import CODES, Calibration, encode as encode_codes
from .vpr.size import FORMAT_VERSION, PackedFileError, load_packed, read_packed_header, save_packed

__all__ = [
    "DeployError", "DeployedModel", "load_model", "export_trial", "resolve_trial_model",
    "load_eval_set", "evaluate_model", "export_main", "evaluate_main", "format_summary",
    "DATA_FORMATS", "RECALL_NS",
]

RECALL_NS = (1, 5, 10, 20)
DATA_FORMATS = ("synthetic", *READERS)  # synthetic, sequence, vprbench, utm, places
WHOLE = (0.0, 0.0, 1.0)  # split fractions: every frame in the "test" section


class DeployError(ValueError, VprsearchError):
    """Bad input to export / load / evaluate (the CLI turns it into exit code 2)."""


# --------------------------------------------------------------------------- the model
@dataclass
class DeployedModel:
    """A descriptor model rebuilt from a packed file, ready for inference.

    ``model`` is in eval mode; ``metadata`` is the file's JSON metadata.
    """

    model: torch.nn.Module
    metadata: dict[str, Any]
    path: Path | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) the model was trained at."""
        return _image_size(self.metadata, self.path)

    @property
    def code(self) -> str:
        """The descriptor code the trial was scored with (float, uint8, bits, sign)."""
        return str(self.metadata.get("eval", {}).get("code", "float"))

    @property
    def minkowski_p(self) -> float:
        return float(self.metadata.get("eval", {}).get("minkowski_p", 2.0))

    @property
    def eval_batch_size(self) -> int:
        return int(self.metadata.get("eval", {}).get("eval_batch_size", 64))

    @property
    def normalisation(self) -> str:
        return str(self.metadata.get("normalisation", "imagenet"))

    @property
    def input_norm(self) -> InputNorm:
        """The training input normalisation (``input_norm`` metadata; ImageNet constants before it existed)."""
        rec = self.metadata.get("input_norm")
        try:
            return InputNorm.from_dict(rec if rec is not None else self.normalisation)
        except ValueError as e:
            raise DeployError(f"{self.path}: metadata input_norm: {e}") from None

    @property
    def calibration(self) -> Calibration | None:
        """Eq. 6's calibrated min / max (``code_range: calibrated``), or None (per descriptor)."""
        rec = self.metadata.get("calibration")
        if rec is None:
            return None
        try:
            return Calibration.from_dict(rec)
        except (KeyError, TypeError, ValueError) as e:
            raise DeployError(f"{self.path}: metadata calibration is invalid: {e}") from None

    def prepare(self, images: Any) -> torch.Tensor:
        """Images -> uint8 [N, 3, H, W] at ``image_size``.

        Accepts a uint8 tensor / array [N, 3, h, w], a list of h x w x 3 RGB uint8 arrays
        (sizes may differ) or one h x w x 3 array. Other sizes are resized with
        ``cv2.INTER_AREA``, as the data readers do.
        """
        H, W = self.image_size
        if isinstance(images, (torch.Tensor, np.ndarray)) and images.ndim == 4:
            arr = images.detach().cpu().numpy() if isinstance(images, torch.Tensor) else images
            if arr.dtype != np.uint8 or arr.shape[1] != 3:
                raise DeployError(f"images must be uint8 [N, 3, H, W] or a list of HxWx3 uint8 RGB arrays, "
                                  f"got {arr.dtype} {tuple(arr.shape)}")
            if arr.shape[2:] == (H, W):
                return torch.from_numpy(np.ascontiguousarray(arr))
            hwc = list(arr.transpose(0, 2, 3, 1))  # N x [h, w, 3]
        else:
            if isinstance(images, (torch.Tensor, np.ndarray)) and images.ndim == 3:
                images = [images]
            hwc = [im.detach().cpu().numpy() if isinstance(im, torch.Tensor) else np.asarray(im) for im in images]
        out = np.empty((len(hwc), H, W, 3), np.uint8)
        for i, im in enumerate(hwc):
            if im.dtype != np.uint8 or im.ndim != 3 or im.shape[2] != 3:
                raise DeployError(f"image {i} must be an HxWx3 uint8 RGB array, got {im.dtype} {tuple(im.shape)}")
            out[i] = im if im.shape[:2] == (H, W) else cv2.resize(np.ascontiguousarray(im), (W, H),
                                                                  interpolation=cv2.INTER_AREA)
        return torch.from_numpy(np.ascontiguousarray(out.transpose(0, 3, 1, 2)))  # [N, 3, H, W]

    def encode_timed(self, images: Any, batch_size: int | None = None,
                     device: torch.device | str | None = None) -> tuple[np.ndarray, float]:
        """(float32 descriptors [N, D], encoding ms per image) of ``images`` (see ``prepare``).

        ``device``: encode there (the model moves to it); the descriptors come back to the host.
        """
        x = self.prepare(images)
        if len(x) == 0:
            raise DeployError("no images to encode")
        return encode_images(self.model, x, batch_size or self.eval_batch_size, self._normalise_fn(),
                             device=device)

    def encode(self, images: Any, batch_size: int | None = None,
               device: torch.device | str | None = None) -> np.ndarray:
        """float32 descriptors [N, D] of ``images`` (see ``prepare``)."""
        return self.encode_timed(images, batch_size, device)[0]

    def codes(self, images: Any, code: str | None = None) -> np.ndarray:
        """Database codes of ``images`` with ``code`` (default: the trial's): float32 [N, D],
        uint8 [N, D] (uint8, bits) or uint8 [N, ceil(D/8)] (sign)."""
        return encode_codes(self.encode(images), _check_code(code or self.code), self.calibration)

    def _normalise_fn(self) -> InputNorm:
        return self.input_norm


def _check_code(code: str) -> str:
    if code not in CODES:
        raise DeployError(f"unknown descriptor code {code!r}; allowed: {', '.join(CODES)}")
    return code


def _image_size(meta: dict, path: Path | None) -> tuple[int, int]:
    size = meta.get("image_size", (meta.get("config") or {}).get("image_size"))
    try:
        H, W = (int(s) for s in size)
    except (TypeError, ValueError):
        raise DeployError(f"{path}: metadata has no valid image_size [H, W] (got {size!r}); "
                          "not a model written by a vprsearch trial or export") from None
    return H, W


def load_model(path: str | os.PathLike) -> DeployedModel:
    """Load a packed model file (a trial's ``model.vprs`` or an exported file).

    A missing, truncated, corrupt (header / payload mismatch), foreign or newer-format
    file raises :class:`DeployError` naming the path.
    """
    path = Path(path)
    if path.is_dir():
        raise DeployError(f"{path} is a folder; give a model file (.vprs), or a run folder with a trial")
    if not path.is_file():
        raise DeployError(f"model file not found: {path}")
    try:
        model, meta = load_packed(path)
    except PackedFileError as e:
        raise DeployError(str(e)) from None
    _check_eval_metadata(meta, path)
    dm = DeployedModel(model.eval(), meta, path)
    dm.image_size  # noqa: B018 - validate now, not at the first encode
    dm._normalise_fn()
    return dm


def _check_eval_metadata(meta: dict, path: Path) -> None:
    """The metadata the :class:`DeployedModel` properties read, checked at load time so a
    bad file fails with one line naming it, not with a traceback at the first encode."""
    ev = meta.get("eval", {})
    if not isinstance(ev, dict):
        raise DeployError(f"{path}: metadata 'eval' must be an object, got {type(ev).__name__}")
    code = ev.get("code", "float")
    if code not in CODES:
        raise DeployError(f"{path}: metadata eval.code {code!r} is not one of {', '.join(CODES)}")
    p = ev.get("minkowski_p", 2.0)
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not p >= 1.0:
        raise DeployError(f"{path}: metadata eval.minkowski_p must be a number >= 1 (or inf), got {p!r}")
    bs = ev.get("eval_batch_size", 64)
    if isinstance(bs, bool) or not isinstance(bs, int) or not 1 <= bs <= 65536:
        raise DeployError(f"{path}: metadata eval.eval_batch_size must be an integer in [1, 65536], got {bs!r}")
    norm = meta.get("normalisation", "imagenet")
    if not isinstance(norm, str) or norm not in INPUT_NORMS:
        raise DeployError(f"{path}: metadata normalisation must be one of {list(INPUT_NORMS)}, got {norm!r}")


# --------------------------------------------------------------------------- runs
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
            raise DeployError(f"{f}: {where} is not a trial object with an integer 'number' "
                              "(not a vprsearch leaderboard?)")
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
        raise DeployError(f"run {run_dir} kept no model for trial {n}{why}: {f} is missing; "
                          f"models are kept only for runs started with --keep-models")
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
    out.update({
        "vprsearch_version": __version__,
        "packed_format_version": FORMAT_VERSION,
        "architecture": {"model": meta.get("model"), "config": cfg},
        "binarizers": {k: cfg.get(k) for k in ("activation_binarizer", "weight_binarizer",
                                               "activation_bits", "weight_bits", "binary") if k in cfg},
        "code": ev.get("code", "float"),
        "minkowski_p": ev.get("minkowski_p"),
        "source": {
            "run": run.get("name"), "run_dir": run.get("dir"),
            "space": {"name": space.get("name"), "fingerprint": space.get("fingerprint")},
            "optimizer": _obj(run.get("optimizer")).get("name"),
            "score": run.get("score"), "direction": run.get("direction"), "tiebreak": run.get("tiebreak"),
            "trial": int(entry["number"]), "params": entry.get("params"), "seed": entry.get("seed"),
            "value": entry.get("value"), "tiebreak_value": entry.get("tiebreak_value"),
            "metrics": entry.get("metrics"),
            "is_best": bool(lb.get("best")) and int(lb["best"].get("number", -1)) == int(entry["number"]),
            "trial_file": str(trial_file),
        },
        "exported": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    })
    return out


def export_trial(run_dir: str | os.PathLike, trial: str | int = "best",
                 out: str | os.PathLike = "model.vprs", device: str | None = None) -> dict:
    """Write the deployable model of ``trial`` of a run to ``out`` (a file, or a folder:
    ``<out>/<run>-trial<n>.vprs``). Returns {"path", "bytes", "trial", "value", "score",
    "metadata"}; with ``device``, also ``"checked_on"``: the written file was loaded back
    and encoded two images there (the export itself is CPU work, its bytes are the same
    whatever the device)."""
    dev = _device(device)   # checked before anything is written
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
                raise DeployError(f"export of {trial_file} changed the weights (data section "
                                  f"differs); not written")
    except (OSError, ValueError) as e:
        if isinstance(e, DeployError):
            raise
        raise DeployError(f"cannot write {out}: {e}") from None
    result = {"path": str(out), "bytes": nbytes, "trial": n, "value": entry.get("value"),
              "score": (lb.get("run") or {}).get("score"), "metadata": new_meta}
    if dev is not None:
        result["checked_on"] = _check_on_device(out, dev)
    return result


def _device(device: str | None) -> torch.device | None:
    """``--device`` of export / evaluate, checked on this machine (a one-line DeployError)."""
    if device is None:
        return None
    from .device import DeviceError, resolve_device

    try:
        return resolve_device(device)
    except DeviceError as e:
        raise DeployError(str(e)) from None


def _check_on_device(path: Path, dev: torch.device) -> dict:
    """Load an exported file back and encode two seeded random images on ``dev``."""
    from .device import device_name

    dm = load_model(path)
    H, W = dm.image_size
    images = np.random.default_rng(0).integers(0, 256, (2, 3, H, W), dtype=np.uint8)
    desc = dm.encode(images, device=dev)
    if not np.isfinite(desc).all():
        raise DeployError(f"{path}: the exported model gives non-finite descriptors on {dev}")
    return {"device": device_name(dev), "descriptor_dim": int(desc.shape[1])}


# --------------------------------------------------------------------------- data
def _queries_list(queries: str | Sequence[str] | None) -> list[str] | None:
    if queries is None:
        return None
    if isinstance(queries, str):
        items = [q.strip() for q in queries.split(",") if q.strip()]
    else:
        items = [str(q) for q in queries]
    if not items:
        raise DeployError(f"queries names no condition / folder: {queries!r}")
    return items


def _sequence_conditions(root: Path, database: str | None, queries: list[str] | None) -> tuple[str, list[str]]:
    """Defaults: database "summer" if present, else the first condition folder in name
    order; queries "winter" if present (and database is the default), else every other folder."""
    if not root.is_dir():
        raise DeployError(f"data folder not found: {root}")
    folders = sorted(p.name for p in root.iterdir() if p.is_dir())
    if database is None:
        if "summer" in folders:
            database = "summer"
        elif folders:
            database = folders[0]
        else:
            raise DeployError(f"{root} has no condition folders (sequence format: <path>/<condition>/<frames>)")
    if queries is None:
        if "winter" in folders and database != "winter":
            queries = ["winter"]
        else:
            queries = [f for f in folders if f != database]
        if not queries:
            raise DeployError(f"{root}: no query condition folder besides the database {database!r} "
                              f"(found {folders})")
    return database, queries


def load_eval_set(data_path: str | os.PathLike | None, data_format: str, image_size: Sequence[int],
                  queries: str | Sequence[str] | None = None, database: str | None = None,
                  tolerance: float | None = None, seed: int = 0,
                  data_options: dict | None = None) -> tuple[EvalSet, dict]:
    """The WHOLE folder as one retrieval problem (database, queries, positives) and info.

    The folder readers are called with split fractions (0, 0, 1) so every frame lands in
    the test section (``sequence``: ``gap = 0``, no frame is left out at a section edge).
    ``synthetic`` is the embedded set's test split (``load_data``), ``data_path`` unused.
    ``queries`` / ``database`` mean: sequence and synthetic: condition names (queries
    comma-separated); vprbench: the query / ref folder names; utm: the queries / database
    folder names; places: ``database`` is the name part marking database images.
    ``tolerance``: sequence: +-frames (default 2); utm: radius in metres (default 25).
    ``data_options``: further reader options (``loader.FORMAT_OPTIONS``; not ``split``).
    """
    if data_format not in DATA_FORMATS:
        raise DeployError(f"data format {data_format!r} is not one of {list(DATA_FORMATS)}")
    opts = dict(data_options or {})
    bad = sorted(set(opts) - (FORMAT_OPTIONS[data_format] - {"split"}))
    if bad:
        raise DeployError(f"data option(s) {bad} do not apply to {data_format!r}; allowed: "
                          f"{sorted(FORMAT_OPTIONS[data_format] - {'split'})}")
    qlist = _queries_list(queries)
    size = (int(image_size[0]), int(image_size[1]))

    def refuse(name: str, value: Any) -> None:
        if value is not None:
            raise DeployError(f"{name} does not apply to the {data_format!r} format (got {value!r})")

    try:
        if data_format == "synthetic":
            refuse("tolerance", tolerance)
            if database is not None:
                opts["database"] = database
            if qlist is not None:
                opts["queries"] = qlist
            data = load_data({"dataset": "synthetic", **opts}, size, seed=seed)
            return data.test, {**data.info, "split": "test", "fingerprint": data.fingerprint}
        if data_path is None or str(data_path) == "":
            raise DeployError(f"the {data_format!r} format needs a data folder")
        root = Path(data_path)
        if not root.is_dir():
            raise DeployError(f"data folder not found: {root}")
        kwargs: dict[str, Any] = {"split": WHOLE, **opts}
        if data_format == "sequence":
            db, qs = _sequence_conditions(root, database, qlist)
            kwargs.update(database=db, queries=qs, gap=0)
            if tolerance is not None:
                if float(tolerance) != int(tolerance) or int(tolerance) < 0:
                    raise DeployError(f"sequence tolerance must be an integer >= 0 (frames), got {tolerance!r}")
                kwargs["tolerance"] = int(tolerance)
        elif data_format == "vprbench":
            refuse("tolerance", tolerance)
            if qlist is not None:
                if len(qlist) != 1:
                    raise DeployError(f"vprbench takes one query folder, got {qlist}")
                kwargs["query_dir"] = qlist[0]
            if database is not None:
                kwargs["ref_dir"] = database
        elif data_format == "utm":
            if qlist is not None:
                if len(qlist) != 1:
                    raise DeployError(f"utm takes one queries folder, got {qlist}")
                kwargs["queries_dir"] = qlist[0]
            if database is not None:
                kwargs["database_dir"] = database
            if tolerance is not None:
                if not (float(tolerance) > 0):
                    raise DeployError(f"utm tolerance is a radius in metres > 0, got {tolerance!r}")
                kwargs["radius"] = float(tolerance)
        else:  # places
            refuse("tolerance", tolerance)
            refuse("queries", queries)
            if database is not None:
                kwargs["database"] = database
            kwargs["seed"] = seed
        out = READERS[data_format](root, size, **kwargs)
    except DataError as e:
        raise DeployError(str(e)) from None
    e = out.test
    to_t = lambda a: torch.from_numpy(np.ascontiguousarray(a.transpose(0, 3, 1, 2)))  # [N,H,W,3] -> [N,3,H,W]
    ev = EvalSet(to_t(e.database), to_t(e.queries), e.positives, e.database_names, e.query_names,
                 e.query_conditions)
    if len(ev.database) == 0 or len(ev.queries) == 0:
        raise DeployError(f"{root}: no database images or no queries with a positive "
                          f"(database {len(ev.database)}, queries {len(ev.queries)})")
    return ev, {**out.info, "split": "whole folder", "source": str(root)}


# --------------------------------------------------------------------------- evaluate
def _as_model(model_or_path: DeployedModel | str | os.PathLike, trial: str | int) -> tuple[DeployedModel, dict]:
    if isinstance(model_or_path, DeployedModel):
        return model_or_path, {"model": str(model_or_path.path) if model_or_path.path else None}
    p = Path(model_or_path)
    if p.is_dir():
        f, entry, _ = resolve_trial_model(p, trial)
        return load_model(f), {"model": str(f), "run_dir": str(p), "trial": int(entry["number"]),
                               "run_value": entry.get("value")}
    return load_model(p), {"model": str(p)}


def evaluate_model(model_or_path: DeployedModel | str | os.PathLike, data_path: str | os.PathLike | None,
                   data_format: str, queries: str | Sequence[str] | None = None, database: str | None = None,
                   tolerance: float | None = None, *, trial: str | int = "best", code: str | None = None,
                   seed: int = 0, data_options: dict | None = None,
                   device: str | None = None) -> dict:
    """Recall@1/5/10/20, AUC-PR, P@R, timings and counts of a model on a whole folder.

    ``model_or_path``: a :class:`DeployedModel`, a model file, or a run folder (with
    ``trial``). ``code`` overrides the trial's descriptor code. ``device``
    (``auto``, ``cpu``, ``cuda``, ``cuda:N``, ``mps``): the images are encoded there,
    the search runs with faiss on the host; recorded as ``"device"``. Returns a
    JSON-strict dict.
    """
    dev = _device(device)
    dm, where = _as_model(model_or_path, trial)
    code = _check_code(code or dm.code)
    ev, info = load_eval_set(data_path, data_format, dm.image_size, queries, database, tolerance, seed,
                             data_options)
    db, ms_db = dm.encode_timed(ev.database, device=dev)
    q, ms_q = dm.encode_timed(ev.queries, device=dev)
    res = evaluate_retrieval(db, q, ev.positives, code=code, minkowski_p=dm.minkowski_p, ns=RECALL_NS,
                             calibration=dm.calibration)
    n_db, n_q = len(db), len(q)
    out: dict[str, Any] = {
        **{f"recall@{n}": res[f"recall@{n}"] for n in RECALL_NS},
        "auc_pr": res["auc_pr"], "auc_pr_trapezoid": res["auc_pr_trapezoid"],
        "precision_at_recall": {str(k): res["precision_at_recall"][k] for k in RECALL_LEVELS},
        "extended_precision": res["extended_precision"],
        "encoding_ms_per_image": (ms_db * n_db + ms_q * n_q) / (n_db + n_q),
        "matching_ms_per_query": res["matching_ms_per_query"],
        "bytes_per_descriptor": res["bytes_per_descriptor"],
        "descriptor_dim": int(db.shape[1]),
        "num_database": n_db, "num_queries": n_q,
        "num_queries_without_positives": res["num_queries_without_positives"],
        "dropped_queries": int(info.get("dropped_queries", 0)),
        "code": code, "minkowski_p": res["minkowski_p"],
        "image_size": list(dm.image_size),
        "data": {"path": None if data_path is None else str(data_path), "format": data_format,
                 **{k: v for k, v in info.items() if k not in ("format", "cache_key")}},
        **where,
        "model_name": dm.metadata.get("model"),
    }
    if dev is not None:
        from .device import device_name

        out["device"] = device_name(dev)
    if ev.query_conditions:  # Recall@1 per query condition (seasons, illumination, ...)
        top1 = res["top1_correct"]
        conds = np.asarray(ev.query_conditions)
        out["recall@1_by_condition"] = {c: float(top1[conds == c].mean()) for c in dict.fromkeys(ev.query_conditions)}
    return json_clean(out, unknown="keep")


def format_summary(res: dict) -> str:
    """A readable multi-line summary of an ``evaluate_model`` result."""
    d = res.get("data", {})
    p = "" if res.get("minkowski_p") is None else f", p={res['minkowski_p']}"
    H, W = res["image_size"]
    dropped = f", {res['dropped_queries']} dropped (no positive)" if res.get("dropped_queries") else ""
    lines = [f"model     {res.get('model')} ({res.get('model_name')}, image {H}x{W}, code {res['code']}{p})",
             f"data      {d.get('path') or d.get('source')} [{d.get('format')}, {d.get('split')}]: "
             f"{res['num_database']} database, {res['num_queries']} queries{dropped}"]
    lines.append("recall    " + "  ".join(f"R@{n} {100 * res[f'recall@{n}']:.1f}%" for n in RECALL_NS))
    lines.append(f"AUC-PR    {res['auc_pr']:.4f}   extended precision {res['extended_precision']:.4f}")
    lines.append("P@R       " + "  ".join(f"{k}%: {v:.3f}" for k, v in res["precision_at_recall"].items()))
    if res.get("recall@1_by_condition"):
        lines.append("R@1 by condition  " + "  ".join(f"{c} {100 * v:.1f}%"
                                                     for c, v in res["recall@1_by_condition"].items()))
    on = f" on {res['device']}" if res.get("device") else ""
    lines.append(f"timing    encoding {res['encoding_ms_per_image']:.3f} ms/image{on}, "
                 f"matching {res['matching_ms_per_query']:.4f} ms/query; "
                 f"{res['bytes_per_descriptor']} bytes per database descriptor ({res['descriptor_dim']}-D)")
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI entry points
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


def evaluate_main(target: str, trial: str, data: str, data_format: str, queries: str | None,
                  database: str | None, tolerance: int | None, as_json: bool, json_out: str | None,
                  device: str | None = None) -> int:
    """``vprsearch evaluate MODEL|RUN_DIR --data PATH --data-format F ...``: print, return 0.

    ``as_json`` without ``json_out``: print the JSON only; with ``json_out``: write it
    there and print the summary.
    """
    res = evaluate_model(target, data, data_format, queries, database, tolerance, trial=trial or "best",
                         device=device)
    text = json.dumps(res, indent=2, allow_nan=False)
    if json_out:
        try:
            Path(json_out).write_text(text + "\n")
        except OSError as e:
            raise DeployError(f"cannot write {json_out}: {e.strerror}") from None
    if as_json and not json_out:
        print(text)
    else:
        print(format_summary(res))
        if json_out:
            print(f"wrote {json_out}")
    return 0
