"""The VPR trial: train one configuration, evaluate place recognition, score it.

A trial's configuration is the space's ``fixed`` settings overlaid with the
searched ``params``. Its keys fall into four groups:

* training (``vprsearch.vpr.train.loop``; VPR's metric-learning recipe by default):
  ``loss`` (multi_similarity | cross_entropy), ``lr`` (1e-3), ``batch_size`` (64, P x K
  with K = ``images_per_place`` 4), ``epochs`` (3), ``optimizer`` (adamw | adam),
  ``schedule`` (cosine | constant), ``warmup_epochs`` (1), ``weight_decay`` (1e-4),
  ``ema`` (0: weight average decay, 0 = off), ``augment`` (true), ``input_norm``
  (per_image | dataset | imagenet), ``positive_radius`` (0: on sequence data a frame's
  positives are the same frame under the other conditions; 1 adds its neighbours, which
  halved a Nordland CNN's Recall@1 after 4 epochs), ``ms_alpha`` / ``ms_beta`` / ``ms_base`` / ``ms_epsilon``
  (2, 50, 0.5, 0.1: multi-similarity), ``two_stage`` (0: fraction of epochs with real
  activations), ``distill_weight`` (0: weight of the similarity distillation from the
  trial's full-precision twin, which then also serves as the teacher);
* evaluation: ``code`` (float | uint8 | bits | thermometer | sign), ``code_range``
  (calibrated | per_descriptor, Eq. 6's min and max), ``minkowski_p`` (2, for uint8),
  ``eval_batch_size`` (64);
* data: ``image_size`` ([H, W], default [64, 64]);
* device (:mod:`vprsearch.device`): ``device`` (auto | cpu | cuda | cuda:N | mps;
  auto = CUDA when present), ``precision`` (32 | bf16 | 16-mixed), ``deterministic``
  (false: true asks torch for deterministic kernels on CUDA; the CPU always is);
* recording: ``val_curve`` (false: when true, the validation Recall@1 of float
  descriptors after every epoch, ``metrics.val_curve``, for multi-fidelity replay) and
  ``test_split`` (false: when true, every trial is also evaluated on the test split,
  ``metrics.test``, for lookup tables; the search itself still only sees validation);
* everything else goes to :func:`vprsearch.vpr.build.build_model`, which refuses
  keys it does not know.

Scores (all recorded, the space names the one optimised): Recall@1/5/10/20 on the
validation split, AUC-PR, extended precision, size MiB (Larq's rule), MAE
(ForestsNet Eq. 12), BCR (Eq. 13) and eta_m (Eq. 11).

BCR needs a full-precision reference. S_F is the 32-bit size of the trial's own
network (its exact twin), S_B the trial's deployed size, R_B its Recall@1, and R_F
the Recall@1 of the full-precision twin trained once per value of
``reference.keys`` (default: depth) with the ``reference`` hyperparameters; every
other setting of the twin is the space's ``fixed`` value or the model default.
References are cached in the run folder and in the user cache
(``$VPRSEARCH_CACHE`` or ``~/.cache/vprsearch``), keyed by everything that changes
them, the data fingerprint included.

Rungs (multi-fidelity): :func:`run_trial_rung` trains epochs [from_epoch, to_epoch) of
the trial's ``epochs``-long schedule, resuming from the checkpoint its previous rung
left in ``checkpoint_dir`` (:func:`rung_checkpoint_path`), and scores the model at
to_epoch exactly as :func:`run_trial` scores a finished one; rungs [0, a), [a, b), ...
end with the figures of one uninterrupted run_trial (timings aside).

The trial's parts live beside this module: ``vpr_config.py`` (the settings' defaults and
split), ``vpr_fit.py`` (data, device, training, evaluation), ``reference.py`` (the
twin and its cache), ``vpr_record.py`` (a trained trial's figures and files),
``vpr_scoring.py`` (MAE, eta_m, BCR); their public names are re-exported here.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from ...data.sets import VPRData
from ...errors import TrialFailed
from ...space.core import Space
from ...vpr.train.state import TrainCheckpoint, load_checkpoint, save_checkpoint
from . import reference as _reference
from .config import (
    RECORD_DEFAULTS,
    TRAIN_DEFAULTS,
    retrieval_figures,
    split_config,
)
from .fit import (
    _evaluate,
    _val_recall_hook,
    fit,
    get_data,
)
from .record import _figures, _packed_metadata, _write_trial_files
from .reference import (
    reference_teacher,
)
from .scoring import raw_pixel_recall, score_trial

__all__ = ["run_trial", "run_trial_rung", "rung_checkpoint_path", "vpr_objective", "twin_result"]


@dataclass(frozen=True)
class _Rung:
    """Train only up to ``stop``, from ``resume`` (None: from scratch, ``start`` 0); save to ``save_to``."""

    stop: int
    resume: TrainCheckpoint | None
    save_to: Path | None
    start: int = 0


def _train_and_measure(
    model_name: str,
    config: dict,
    data: VPRData,
    seed: int,
    trial_dir: Path | None,
    teacher: torch.nn.Module | None = None,
    keep_weights: bool = False,
    rung: _Rung | None = None,
) -> dict:
    """Build, train and evaluate one configuration on the validation split
    (and on the test split too when ``test_split`` is set).

    ``rung``: train one rung only; its checkpoint is saved before the evaluation.
    """
    train_cfg, ev, _, model_cfg = split_config(model_name, config)
    hook = (
        _val_recall_hook(data, ev, train_cfg["input_norm"])
        if config.get("val_curve", RECORD_DEFAULTS["val_curve"])
        else None
    )
    fitted = fit(
        model_name,
        config,
        data,
        seed,
        teacher=teacher,
        distill_weight=float(train_cfg["distill_weight"]),
        epoch_hook=hook,
        **({} if rung is None else {"stop_epoch": rung.stop, "resume": rung.resume}),
    )
    model, stats = fitted.model, fitted.stats
    if rung is not None:
        if rung.save_to is not None:
            save_checkpoint(rung.save_to, stats.checkpoint)
        stats.checkpoint = None  # its copies of the weights are not needed any more
    t0 = time.perf_counter()
    res = _evaluate(fitted, data.val, ev)
    out = _figures(fitted, res, data, config, eval_seconds=time.perf_counter() - t0)
    if keep_weights:  # a reference: its weights may teach the trials (distill_weight)
        out["_state_dict"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if hook is not None:
        out["val_curve"] = [float(v) for v in stats.epoch_scores]
    if config.get("test_split", RECORD_DEFAULTS["test_split"]):
        tres = _evaluate(fitted, data.test, ev)
        out["test"] = {
            **retrieval_figures(tres),
            "queries": int(len(data.test.queries)),
            "database": int(len(data.test.database)),
        }
    if trial_dir is not None:
        meta = _packed_metadata(model_name, config, model_cfg, ev, fitted, out)
        out["packed_file_bytes"] = _write_trial_files(trial_dir, model, res["pr_curve"], meta)
    return out


def twin_result(
    model_name: str,
    fixed: dict,
    reference: dict,
    params: dict,
    data: VPRData,
    run_dir: Path | None = None,
    need_weights: bool = False,
) -> dict:
    """The full-precision twin of a trial, for BCR (:func:`.reference.reference_result`),
    trained by :func:`_train_and_measure` exactly as a trial is."""
    return _reference.reference_result(
        model_name, fixed, reference, params, data, run_dir, need_weights, measure=_train_and_measure
    )


def run_trial(
    model_name: str,
    params: dict,
    fixed: dict,
    data_spec: dict,
    seed: int,
    *,
    reference: dict | None = None,
    bcr_eps: float = 1e-3,
    bcr_floor: str = "noise",
    data_seed: int = 0,
    trial_dir: str | Path | None = None,
    run_dir: str | Path | None = None,
) -> dict:
    """Train and score one configuration; returns every figure (JSON-able).

    Raises :class:`~vprsearch.study.TrialFailed` when the configuration cannot be
    built or its training diverges.
    """
    return _scored_trial(
        model_name,
        params,
        fixed,
        data_spec,
        seed,
        reference=reference,
        bcr_eps=bcr_eps,
        bcr_floor=bcr_floor,
        data_seed=data_seed,
        trial_dir=trial_dir,
        run_dir=run_dir,
    )


def rung_checkpoint_path(checkpoint_dir: str | Path, epoch: int) -> Path:
    """Where a trial's training state after ``epoch`` epochs lives: ``epoch_0004.pt``."""
    return Path(checkpoint_dir) / f"epoch_{int(epoch):04d}.pt"


def load_rung_checkpoint(checkpoint_dir: str | Path, from_epoch: int, to_epoch: int) -> TrainCheckpoint:
    """The training state a rung [from_epoch, to_epoch) resumes from, checked to be there,
    readable and at from_epoch (TrialFailed, one line, when it is not)."""
    path = rung_checkpoint_path(checkpoint_dir, from_epoch)
    if not path.is_file():
        raise TrialFailed(
            f"rung [{from_epoch}, {to_epoch}): no training checkpoint at {path} to resume from_epoch={from_epoch} from"
        )
    try:
        resume = load_checkpoint(path)
    except ValueError as e:
        raise TrialFailed(str(e)) from None
    if resume.epoch != from_epoch:
        raise TrialFailed(
            f"rung [{from_epoch}, {to_epoch}): the checkpoint {path} is at "
            f"epoch {resume.epoch}, not from_epoch={from_epoch}"
        )
    return resume


def run_trial_rung(
    model_name: str,
    params: dict,
    fixed: dict,
    data_spec: dict,
    seed: int,
    *,
    from_epoch: int,
    to_epoch: int,
    checkpoint_dir: str | Path,
    reference: dict | None = None,
    bcr_eps: float = 1e-3,
    bcr_floor: str = "noise",
    data_seed: int = 0,
    trial_dir: str | Path | None = None,
    run_dir: str | Path | None = None,
) -> dict:
    """Train epochs [from_epoch, to_epoch) of a trial's schedule and score it at to_epoch.

    The schedule is the configuration's ``epochs`` (the max fidelity: warm-up, cosine,
    ``two_stage`` all refer to it); a rung from 0 starts from scratch, a later one
    resumes from ``rung_checkpoint_path(checkpoint_dir, from_epoch)``, which the rung
    that ended there wrote. When to_epoch < epochs, the state after to_epoch is written
    (atomically) to ``rung_checkpoint_path(checkpoint_dir, to_epoch)`` before the
    evaluation; nothing is deleted, so a rung killed part-way can be run again from the
    same file (removing older checkpoints once a rung is recorded is the caller's job).
    At max fidelity no checkpoint is written.

    Returns :func:`run_trial`'s figures for the model at to_epoch (the EMA weights when
    ``ema`` > 0), with ``epochs_run`` = to_epoch, ``epoch_losses`` / ``val_curve`` /
    ``train_seconds`` cumulative over the rungs, and ``rung_epoch`` (to_epoch),
    ``rung_from_epoch``, ``rung_train_seconds`` (this rung's training time) and
    ``checkpoint`` (the file written, or None). BCR's R_F is the twin's full-fidelity
    Recall@1 at every rung. ``trial_dir`` receives this rung's model and PR curve.

    ValueError (one line) for a range outside 0 <= from_epoch < to_epoch <= epochs;
    :class:`~vprsearch.errors.TrialFailed` (one line) when the checkpoint to resume from
    is missing, unreadable, at another epoch or made with other training settings, and
    for everything :func:`run_trial` fails on.
    """
    rung = _plan_rung({**fixed, **params}, checkpoint_dir, int(from_epoch), int(to_epoch))
    out = _scored_trial(
        model_name,
        params,
        fixed,
        data_spec,
        seed,
        reference=reference,
        bcr_eps=bcr_eps,
        bcr_floor=bcr_floor,
        data_seed=data_seed,
        trial_dir=trial_dir,
        run_dir=run_dir,
        rung=rung,
    )
    return _with_rung_figures(out, rung)


def _with_rung_figures(out: dict, rung: _Rung) -> dict:
    """A rung's figures: ``out`` with the rung's range, its own training time and its checkpoint."""
    before = 0.0 if rung.resume is None else float(rung.resume.stats["seconds"])
    out.update(
        rung_epoch=rung.stop,
        rung_from_epoch=rung.start,
        rung_train_seconds=out["train_seconds"] - before,
        checkpoint=None if rung.save_to is None else str(rung.save_to),
    )
    return out


def _plan_rung(config: dict, checkpoint_dir: str | Path, from_epoch: int, to_epoch: int) -> _Rung:
    """Rung [from_epoch, to_epoch) of ``config``'s schedule: the range checked (ValueError),
    the checkpoint it resumes from loaded, where its own goes (None at max fidelity)."""
    epochs = int(config.get("epochs", TRAIN_DEFAULTS["epochs"]))
    if not 0 <= from_epoch < to_epoch <= epochs:
        raise ValueError(
            f"rung: need 0 <= from_epoch < to_epoch <= epochs; got from_epoch={from_epoch}, "
            f"to_epoch={to_epoch}, epochs={epochs}"
        )
    resume = load_rung_checkpoint(checkpoint_dir, from_epoch, to_epoch) if from_epoch > 0 else None
    save_to = rung_checkpoint_path(checkpoint_dir, to_epoch) if to_epoch < epochs else None
    return _Rung(to_epoch, resume, save_to, start=from_epoch)


def _scored_trial(
    model_name: str,
    params: dict,
    fixed: dict,
    data_spec: dict,
    seed: int,
    *,
    reference: dict | None,
    bcr_eps: float,
    bcr_floor: str,
    data_seed: int,
    trial_dir: str | Path | None,
    run_dir: str | Path | None,
    rung: _Rung | None = None,
) -> dict:
    """The body of :func:`run_trial` (and of one rung, :func:`run_trial_rung`)."""
    config = {**fixed, **params}
    threads = config.get("threads")  # else the task's threads, set by study.execute_trial
    if threads:
        torch.set_num_threads(int(threads))
    t_start = time.perf_counter()
    _, _, data_cfg, _ = split_config(model_name, config)
    t0 = time.perf_counter()
    data = get_data(data_spec, data_cfg["image_size"], data_seed)
    data_seconds = time.perf_counter() - t0
    distil = float(config.get("distill_weight", TRAIN_DEFAULTS["distill_weight"])) > 0
    ref = twin_result(
        model_name,
        fixed,
        reference or {},
        params,
        data,
        None if run_dir is None else Path(run_dir),
        need_weights=distil,
    )
    teacher = reference_teacher(model_name, ref, data) if distil else None
    out = _train_and_measure(
        model_name,
        config,
        data,
        seed,
        None if trial_dir is None else Path(trial_dir),
        teacher=teacher,
        **({} if rung is None else {"rung": rung}),
    )
    score_trial(out, ref, bcr_eps=bcr_eps, bcr_floor=bcr_floor, seed=seed)
    out.update(
        val_database=int(data.info.get("val_database", len(data.val.database))),
        raw_pixels_recall_at_1=raw_pixel_recall(data),
        train_images=int(len(data.train.images)),
        data_seconds=data_seconds,
        data_fingerprint=data.fingerprint,
        peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        seconds=time.perf_counter() - t_start,
    )
    return out


class vpr_objective:  # noqa: N801 - used like a function: vpr_objective(space)
    """The objective of a model space: ``params, seed[, trial_dir] -> metrics dict``."""

    def __init__(self, space: Space, run_dir: str | Path | None = None):
        self.model = space.objective["model"]
        self.fixed = dict(space.fixed)
        self.data = dict(space.data)
        self.reference = dict(space.reference)
        self.eps = float(space.objective.get("bcr_eps", 1e-3))
        self.floor = str(space.objective.get("bcr_floor", "noise"))
        self.run_dir = run_dir

    def __call__(self, params: dict, seed: int = 0, trial_dir: str | Path | None = None) -> dict:
        return run_trial(
            self.model,
            params,
            self.fixed,
            self.data,
            seed,
            reference=self.reference,
            bcr_eps=self.eps,
            bcr_floor=self.floor,
            trial_dir=trial_dir,
            run_dir=self.run_dir,
        )

    def rung(
        self,
        params: dict,
        *,
        from_epoch: int,
        to_epoch: int,
        max_epochs: int,
        checkpoint_dir: str | Path,
        seed: int = 0,
        trial_dir: str | Path | None = None,
    ) -> dict:
        """One rung of a multi-fidelity trial (:func:`run_trial_rung`): epochs
        [from_epoch, to_epoch) of a ``max_epochs``-long schedule (the fidelity's max_epochs
        replaces the space's fixed ``epochs``, for the trial and for its twin)."""
        fixed = {**self.fixed, "epochs": int(max_epochs)}
        # a promotion whose checkpoint is gone (a finished run resumed with a higher
        # budget, its paused trials' checkpoints deleted at its end): train from epoch 0
        restart = from_epoch > 0 and not rung_checkpoint_path(checkpoint_dir, from_epoch).is_file()
        out = run_trial_rung(
            self.model,
            params,
            fixed,
            self.data,
            seed,
            from_epoch=0 if restart else from_epoch,
            to_epoch=to_epoch,
            checkpoint_dir=checkpoint_dir,
            reference=self.reference,
            bcr_eps=self.eps,
            bcr_floor=self.floor,
            trial_dir=trial_dir,
            run_dir=self.run_dir,
        )
        if restart:
            out["rung_restarted"] = True
        return out
