"""`ded train`: fit DED (or a learned baseline) on the train partition of a cache, select on val, export the best checkpoint.

``train`` runs a ``RunPlan`` (``ded.training.plan``: ``plan_run`` makes one, and is imported from here too)."""

from __future__ import annotations

import datetime as dt
import json
import logging
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback, EarlyStopping, ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

from ded.config import to_dict
from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, default_workers, scene_loader
from ded.errors import DedError
from ded.evaluation.evaluate import score_loader
from ded.evaluation.untrained import build_untrained
from ded.io import atomic_path
from ded.models.base import TrajectoryModel
from ded.models.baselines.cv import ConstantVelocity
from ded.models.registry import architecture, build
from ded.training.callbacks import MONITOR, ExportBest, PeriodicCheckpoint
from ded.training.distributed import ShardedScenes
from ded.training.fit import fit_run
from ded.training.hardware import Hardware, global_rank
from ded.training.module import TrajectoryLightning
from ded.training.plan import RUN_FILE, RunPlan, plan_run, write_run_file

__all__ = ["RunPlan", "constant_velocity_rmse", "kalman_val_nll", "plan_run", "train"]  # plan_run: `ded train`'s path


def train(plan: RunPlan, progress: bool = True, hardware: Hardware | None = None) -> dict:
    """Train, validate each epoch on a strided val subset, early-stop, and export ``OUT/best.pt``.

    With ``plan.init_state``, training starts from those weights and endpoint statistics
    (fine-tuning, e.g. from a model trained on simulated data). ``hardware`` places the run
    (accelerator, processes, machines, precision; ``ded.training.distributed`` states the rules that
    keep an N-process run the same run as a one-process one); default: one process, 32-bit.

    Returns the training summary that is also written to ``OUT/train-summary.json`` (by rank 0).
    """
    hardware = hardware or Hardware()
    fitted = architecture(plan.architecture).model.fitted  # trees, fitted in one pass (not optimiser steps)
    _check_and_seed(plan, hardware, fitted)
    say = print if global_rank() == 0 else (lambda *args, **kwargs: None)  # the launcher's rank (env)
    data = _load_data(plan, fitted, say)
    model, statistics = _build_model(plan, data, say)
    extra = _provenance(plan, model, data, statistics)
    if fitted:  # trees: fitted in one pass, no optimiser steps, no Lightning
        return fit_run(plan, model, data.train_set, data.val_set, extra, say)
    module = TrajectoryLightning(model, plan.config.train)
    callbacks = _callbacks(plan, extra, data.nll_bar)
    trainer = _trainer(plan, hardware, callbacks, progress)
    _write_run_file(plan, trainer)
    with _quiet_lightning_warnings():
        fitting = _fit(plan, hardware, trainer, module, data)
        if not trainer.is_global_zero:  # rank 0 writes what the run leaves
            return {"out": str(plan.out), "global_rank": trainer.global_rank}
        _export_final_weights_unless_selected(plan, trainer, module, callbacks.export_best, data.nll_bar)
    return _write_summary(plan, hardware, trainer, module, callbacks, extra, fitting)


@dataclass(frozen=True)
class RunData:
    """What a run trains and selects on: the cache, its train and val scenes, and the bars on val."""

    cache: TrajectoryCache
    train_set: SceneDataset
    val_set: SceneDataset
    cv_val_rmse: list[float]  # constant velocity's val RMSE at 1..5 s (m): the bar to beat
    nll_bar: float | None  # CV-Kalman's val NLL (the selection rule's bar); None without the rule or a Kalman


@dataclass(frozen=True)
class RunCallbacks:
    """The Lightning run's callbacks, by name; ``as_list()`` is the order the Trainer gets them in."""

    lightning_checkpoint: ModelCheckpoint  # lightning/best.ckpt and last.ckpt at each validation
    early_stopping: EarlyStopping
    export_best: ExportBest  # best.pt, our format; holds the best val RMSE at 5 s so far
    periodic_checkpoint: PeriodicCheckpoint  # lightning/last.ckpt between validations too

    def as_list(self) -> list[Callback]:
        return [self.lightning_checkpoint, self.early_stopping, self.export_best, self.periodic_checkpoint]


@dataclass(frozen=True)
class Fitting:
    """What the fit step hands the summary."""

    started: float  # time.perf_counter() just before fitting (s)
    loader_workers: int  # per process


def _check_and_seed(plan: RunPlan, hardware: Hardware, fitted: bool) -> None:
    """Refuse a run that cannot go as asked before anything is read, then set the threads and seed everything.

    Takes the plan, where it runs and whether its model is fitted in one pass; returns nothing, raises
    ``DedError`` (a fitted model resumed, fine-tuned or spread over processes; a global batch that does
    not divide over the processes; nothing to resume; an ``OUT`` that holds a finished or interrupted run).
    """
    cfg, out, last = plan.config.train, plan.out, plan.last_checkpoint
    if fitted and (plan.resume or plan.init_from is not None or hardware.world_size > 1):
        raise DedError(f"{plan.architecture} is fitted in one pass on one process: --resume, --init-from, "
                       "--devices and --num-nodes do not apply to it; start a new run.")
    hardware.per_device_batch(cfg.batch_size)  # raises where the global batch does not divide
    if (base := getattr(plan.config.model, "base", "none")) in ("gbt", "gbt-scene") and cfg.mirror_lateral:
        raise DedError(f"model.base={base}: the trees read the road as it is (lane numbers, the side of the ramps), "
                       "which the lateral mirror reverses; train it with --set train.mirror_lateral=false.")
    if plan.resume and not last.is_file():
        raise DedError(f"{out}: nothing to resume (no lightning/last.ckpt); start without --resume.")
    if not plan.resume and (out / "best.pt").exists():
        raise DedError(f"{out}: already holds a trained run (best.pt); pass --resume or choose another --out.")
    if not plan.resume and (out / RUN_FILE).exists() and last.is_file():
        raise DedError(f"{out}: holds an interrupted run (run.json, lightning/last.ckpt); pass --resume to continue "
                       "it or choose another --out.")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    L.seed_everything(cfg.seed, workers=True, verbose=False)


def _load_data(plan: RunPlan, fitted: bool, say: Callable[..., None]) -> RunData:
    """Open the cache, take its strided train and val scenes, score the bars on val (constant velocity's
    RMSE, CV-Kalman's NLL) and say so. Takes the plan, whether the model is fitted (the message differs)
    and the rank-0 printer; returns the ``RunData``; raises ``DedError`` where either partition is empty."""
    cfg = plan.config.train
    cache = TrajectoryCache.open(plan.data)
    train_set = SceneDataset(cache, "train", stride=cfg.train_stride, max_scenes=cfg.max_train_scenes or None)
    val_set = SceneDataset(cache, "val", stride=cfg.val_stride, max_scenes=cfg.val_max_scenes or None)
    if len(train_set) == 0 or len(val_set) == 0:
        raise DedError(
            f"{plan.data}: training needs train and val targets; found {len(train_set)} train and "
            f"{len(val_set)} val scenes at strides {cfg.train_stride} / {cfg.val_stride}."
        )
    cv_val_rmse = constant_velocity_rmse(val_set, cfg.batch_size)
    nll_bar = kalman_val_nll(cache, val_set, cfg.batch_size) if cfg.nll_rule else None
    say(
        f"train: {len(train_set):,} scenes (stride {cfg.train_stride}); val: {len(val_set):,} scenes (stride "
        f"{cfg.val_stride}), where constant velocity scores RMSE {' / '.join(f'{v:.2f}' for v in cv_val_rmse)} m"
        + (f" and CV-Kalman NLL {nll_bar:.2f}" + ("" if fitted else " (a checkpoint with a worse val NLL is never selected)")
           if nll_bar is not None else ""),
        flush=True,
    )
    return RunData(cache, train_set, val_set, cv_val_rmse, nll_bar)


def _build_model(plan: RunPlan, data: RunData, say: Callable[..., None] = print
                 ) -> tuple[TrajectoryModel, dict | None]:
    """Build the plan's model and give it its starting point: a fine-tune's weights and statistics
    (``plan.init_state``), else endpoint statistics fitted on the cache's train partition (stride 5),
    after the base the model builds on (DED's ``base``: ``TrajectoryModel.fit_base``), which is fitted on
    the run's own train and val scenes in both cases (a fine-tune refits it).

    Returns the model and its statistics for the provenance (None for a model without any; a base's fit
    report under ``"base"``); raises ``DedError`` where a fine-tune's weights do not fit the model config.
    """
    model = build(plan.architecture, plan.config.model)
    cfg = plan.config.train

    def fit_base() -> dict | None:
        return model.fit_base(scene_loader(data.train_set, batch_size=cfg.batch_size),
                              scene_loader(data.val_set, batch_size=cfg.batch_size),
                              threads=cfg.threads if cfg.threads > 0 else torch.get_num_threads(), seed=cfg.seed,
                              log=lambda line: say(line, flush=True))

    if plan.init_state is None:
        base = fit_base()
        statistics = model.fit_statistics(scene_loader(SceneDataset(data.cache, "train", stride=5), batch_size=32))
        return model, statistics if base is None else {**(statistics or {}), "base": base}
    try:
        model.load_state_dict(plan.init_state, strict=True)
    except RuntimeError as error:
        raise DedError(
            f"{plan.init_from}: its weights do not fit this run's model config ({str(error).splitlines()[0]}); "
            "only settings that keep the architecture (regime, calibration, sampler) may change."
        ) from None
    kept = model.statistics()
    kept = None if kept is None else {"from_checkpoint": str(plan.init_from), **kept}
    base = fit_base()  # a base is fitted on the data the run trains on: a fine-tune refits it (trees have no steps)
    return model, kept if base is None else {**(kept or {}), "base": base}


def _provenance(plan: RunPlan, model: TrajectoryModel, data: RunData, statistics: dict | None) -> dict:
    """What every run records beside its weights (in ``best.pt`` and the summary): the data, the cache
    key, the split rule, scene counts, endpoint statistics, parameter count, the bars on val, the fine-tune's source."""
    meta = data.cache.meta
    return {
        "architecture": plan.architecture,
        "data_files": meta["files"], "cache_key": meta["key"], "split_rule": meta["split_rule"],
        "train_scenes": len(data.train_set), "val_scenes": len(data.val_set), "endpoint_statistics": statistics,
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "cv_val_rmse_m": data.cv_val_rmse,
        "cv_kalman_val_nll": data.nll_bar,
        "init_from": str(plan.init_from) if plan.init_from is not None else None,
    }


def _callbacks(plan: RunPlan, extra: dict, nll_bar: float | None) -> RunCallbacks:
    """Create ``OUT`` and the run's callbacks: Lightning's checkpoints, early stopping on val RMSE at 5 s,
    the ``best.pt`` export (under the NLL rule, ``nll_bar``, with ``extra`` as provenance; a resumed
    run's best so far to beat) and the periodic ``lightning/last.ckpt``. Returns them by name."""
    cfg, out = plan.config.train, plan.out
    out.mkdir(parents=True, exist_ok=True)
    return RunCallbacks(
        lightning_checkpoint=ModelCheckpoint(dirpath=out / "lightning", filename="best", monitor=MONITOR, mode="min",
                                             save_last=True),
        early_stopping=EarlyStopping(monitor=MONITOR, mode="min", patience=cfg.patience,
                                     check_on_train_epoch_end=False),
        export_best=ExportBest(out / "best.pt", plan.architecture, plan.config, extra, best=plan.best_val_rmse_5s,
                               nll_bar=nll_bar),
        periodic_checkpoint=PeriodicCheckpoint(plan.last_checkpoint, cfg.checkpoint_minutes),
    )


def _trainer(plan: RunPlan, hardware: Hardware, callbacks: RunCallbacks, progress: bool) -> L.Trainer:
    """The Lightning Trainer for the plan's budgets and validation schedule, on ``hardware``, with
    ``callbacks``, the CSV logs (``OUT/logs``; a resumed run's beside the earlier ones) and TensorBoard's."""
    cfg, out = plan.config.train, plan.out
    # Lightning's start-up chatter (accelerator lines, tips) is not ours to print
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
    logging.getLogger("lightning.fabric").setLevel(logging.WARNING)
    # a resumed run logs beside the earlier logs (logs/resume-1/metrics.csv, ...), never over them
    log_version = f"resume-{len(list((out / 'logs').glob('resume-*'))) + 1}" if plan.resume else ""
    return L.Trainer(
        max_epochs=cfg.max_epochs,  # with max_steps too, whichever comes first ends the run
        max_steps=cfg.max_steps if cfg.max_steps > 0 else -1,
        max_time=dt.timedelta(minutes=cfg.max_minutes) if cfg.max_minutes > 0 else None,
        gradient_clip_val=cfg.gradient_clip,
        **hardware.trainer_arguments(),
        use_distributed_sampler=False,  # ShardedScenes shards (validation without DistributedSampler's repeats)
        logger=[CSVLogger(out, name="logs", version=log_version), TensorBoardLogger(out, name="tensorboard", version="")],
        callbacks=callbacks.as_list(),
        enable_progress_bar=progress,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        val_check_interval=cfg.val_every_steps if cfg.val_every_steps > 0 else None,
        check_val_every_n_epoch=None if cfg.val_every_steps > 0 else 1,
        log_every_n_steps=10,
        deterministic=False,
    )


def _write_run_file(plan: RunPlan, trainer: L.Trainer) -> None:
    """Write ``OUT/run.json`` (architecture and config: a run killed before its first ``best.pt`` resumes
    from it), on rank 0; the launcher's ranks are known once ``trainer`` exists."""
    if trainer.is_global_zero:
        write_run_file(plan)


@contextmanager
def _quiet_lightning_warnings() -> Iterator[None]:
    """Lightning's warnings that say nothing about this run (few loader workers, torch's LeafSpec), silenced."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*LeafSpec.*")
        yield


def _fit(plan: RunPlan, hardware: Hardware, trainer: L.Trainer, module: TrajectoryLightning,
         data: RunData) -> Fitting:
    """Fit ``module`` on this process's share of the scenes (from ``lightning/last.ckpt`` on ``--resume``),
    and validate the final weights where no validation saw them. Returns when fitting started and the
    loader workers."""
    cfg = plan.config.train
    on_gpu = hardware.uses_cuda
    workers = cfg.num_workers if cfg.num_workers >= 0 else default_workers(on_gpu)
    scenes = ShardedScenes(data.train_set, data.val_set, hardware.per_device_batch(cfg.batch_size), workers,
                           cfg.seed, pin_memory=on_gpu)
    started = time.perf_counter()
    trainer.fit(module, datamodule=scenes, ckpt_path=str(plan.last_checkpoint) if plan.resume else None)
    # the time budget ran out before the first validation, or a step budget ended inside an epoch
    # (its last steps are validated too, so that the final weights can be selected)
    inside_an_epoch = cfg.max_steps > 0 and trainer.global_step % max(int(trainer.num_training_batches), 1) != 0
    if MONITOR not in trainer.callback_metrics or inside_an_epoch:
        trainer.validate(module, datamodule=scenes, verbose=False)
    return Fitting(started, workers)


def _export_final_weights_unless_selected(plan: RunPlan, trainer: L.Trainer, module: TrajectoryLightning,
                                          export_best: ExportBest, nll_bar: float | None) -> None:
    """Where no validation met the selection rules (no ``best.pt``), export the final weights as ``best.pt``,
    with a warning and a note in the checkpoint saying why they are not a selection. Returns nothing."""
    if (plan.out / "best.pt").is_file():
        return
    model = module.model
    export_best.best = float(trainer.callback_metrics[MONITOR])
    reason = (f"the budget ended inside the warm-up (step {model.steps})" if not model.final_regime() else
              f"no validation had an NLL at most CV-Kalman's ({nll_bar:.2f})")
    print(f"warning: {reason}; best.pt holds the final weights, not a selection", flush=True)
    export_best.export(trainer, module, note=f"{reason}: these are the final weights, not a selection")


def _write_summary(plan: RunPlan, hardware: Hardware, trainer: L.Trainer, module: TrajectoryLightning,
                   callbacks: RunCallbacks, extra: dict, fitting: Fitting) -> dict:
    """Write ``OUT/train-summary.json``: epochs and steps run, the best val RMSE at 5 s, times, whether a
    budget or early stopping ended the run, the hardware, the provenance ``extra`` and the config. Returns it."""
    cfg, out = plan.config.train, plan.out
    summary = {
        "out": str(out),
        "best_checkpoint": str(out / "best.pt"),
        "epochs_run": trainer.current_epoch,
        "optimiser_steps": trainer.global_step,
        "trained_steps": module.model.steps,  # the weights' own count (a fine-tune continues it)
        "best_val_rmse_5s_m": callbacks.export_best.best,
        "train_seconds": round(time.perf_counter() - fitting.started, 1),
        "val_seconds": round(module.validation_seconds, 1),
        "hit_time_cap": bool(cfg.max_minutes > 0 and time.perf_counter() - fitting.started >= 60.0 * cfg.max_minutes),
        "stopped_early": bool(callbacks.early_stopping.stopped_epoch),
        "hardware": {**hardware.summary(cfg.batch_size), "loader_workers": fitting.loader_workers},
        **extra,
        "config": to_dict(plan.config),
    }
    with atomic_path(out / "train-summary.json") as temporary:
        temporary.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def kalman_val_nll(cache: TrajectoryCache, dataset: SceneDataset, batch_size: int) -> float | None:
    """CV-Kalman's NLL (fitted on train) on the targets of ``dataset``: the bar a checkpoint's val NLL must meet."""
    try:
        kalman = build_untrained("cv-kalman", cache)
    except DedError:
        return None
    nll = score_loader(kalman, scene_loader(dataset, batch_size=batch_size), dataset.partition)["nll"]
    return None if nll is None else round(float(nll), 4)


def constant_velocity_rmse(dataset: SceneDataset, batch_size: int) -> list[float]:
    """RMSE at 1..5 s of constant velocity on the targets of ``dataset``'s partition (the bar to beat)."""
    scores = score_loader(ConstantVelocity(), scene_loader(dataset, batch_size=batch_size), dataset.partition)
    return [round(v, 4) for v in scores["rmse_m"]]
