"""`ded train`: fit DED (or a learned baseline) on the train partition of a cache, select on val, export the best checkpoint."""

from __future__ import annotations

import datetime as dt
import json
import logging
import time
import warnings
from dataclasses import replace
from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback, EarlyStopping, ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

from ded.config import to_dict
from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, scene_loader
from ded.errors import DedError
from ded.io import atomic_path
from ded.models.base import TrajectoryModel
from ded.models.registry import architecture
from ded.training.checkpoint import load_checkpoint, save_checkpoint
from ded.training.config import RunConfig
from ded.training.module import TrajectoryLightning

MONITOR = "val_rmse_5s"


class ExportBest(Callback):
    """Writes ``best.pt`` (our self-describing format) whenever val RMSE at 5 s improves.

    Args:
        path: where the best checkpoint goes.
        run_config: the resolved config stored in the checkpoint.
        extra: provenance stored beside it (data, cache key, endpoint statistics).
    """

    def __init__(self, path: Path, run_config: RunConfig, extra: dict) -> None:
        self.path = path
        self.run_config = run_config
        self.extra = extra
        self.best = float("inf")
        self.started = time.perf_counter()
        if path.is_file():  # resuming: the best so far stays the best until beaten
            try:
                self.best = float(load_checkpoint(path)["train"]["val_rmse_m"][4])
            except (DedError, KeyError, IndexError, TypeError):
                pass

    def on_validation_end(self, trainer: L.Trainer, module: TrajectoryLightning) -> None:
        if trainer.sanity_checking or MONITOR not in trainer.callback_metrics:
            return
        value = float(trainer.callback_metrics[MONITOR])
        if not value < self.best or not trainer.is_global_zero:
            return
        self.best = value
        val_rmse = [float(trainer.callback_metrics[f"val_rmse_{h}s"]) for h in range(1, 6)]
        train = {**self.extra, "epoch": trainer.current_epoch, "val_rmse_m": val_rmse,
                 "train_seconds_so_far": round(time.perf_counter() - self.started, 1)}
        save_checkpoint(self.path, module.model.name, module.model, to_dict(self.run_config), {"train": train})


def train(
    data: str | Path,
    out: str | Path,
    run_config,
    resume: bool = False,
    init_from: str | Path | None = None,
    model_name: str = "ded",
    max_epochs: int | None = None,
    max_minutes: float | None = None,
    progress: bool = True,
) -> dict:
    """Train, validate each epoch on a strided val subset, early-stop, and export ``OUT/best.pt``.

    With ``init_from``, training starts from the weights (and endpoint statistics) of that checkpoint
    (fine-tuning, e.g. from a model trained on simulated data); ``run_config.model`` must describe
    the same architecture (the command line takes it from the checkpoint).

    Returns the training summary that is also written to ``OUT/train-summary.json``.
    """
    out = Path(out)
    cfg = run_config.train
    if max_epochs is not None:
        cfg = replace(cfg, max_epochs=max_epochs)
    if max_minutes is not None:
        cfg = replace(cfg, max_minutes=max_minutes)
    run_config = replace(run_config, train=cfg)
    last = out / "lightning" / "last.ckpt"
    if resume and not last.is_file():
        raise DedError(f"{out}: nothing to resume (no lightning/last.ckpt); start without --resume.")
    if not resume and (out / "best.pt").exists():
        raise DedError(f"{out}: already holds a trained run (best.pt); pass --resume or choose another --out.")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    L.seed_everything(cfg.seed, workers=True, verbose=False)

    cache = TrajectoryCache.open(data)
    train_set = SceneDataset(cache, "train", stride=cfg.train_stride, max_scenes=cfg.max_train_scenes or None)
    val_set = SceneDataset(cache, "val", stride=cfg.val_stride, max_scenes=cfg.val_max_scenes or None)
    if len(train_set) == 0 or len(val_set) == 0:
        raise DedError(
            f"{data}: training needs train and val targets; found {len(train_set)} train and "
            f"{len(val_set)} val scenes at strides {cfg.train_stride} / {cfg.val_stride}."
        )
    cv_val_rmse = constant_velocity_rmse(val_set, cfg.batch_size)
    print(
        f"train: {len(train_set):,} scenes (stride {cfg.train_stride}); val: {len(val_set):,} scenes (stride "
        f"{cfg.val_stride}), where constant velocity scores RMSE {' / '.join(f'{v:.2f}' for v in cv_val_rmse)} m",
        flush=True,
    )
    arch = architecture(model_name)
    model = arch.build(run_config.model)
    if init_from is not None:
        try:
            model.load_state_dict(load_checkpoint(init_from)["state_dict"], strict=True)
        except RuntimeError as error:
            raise DedError(
                f"{init_from}: its weights do not fit this run's model config ({str(error).splitlines()[0]}); "
                "only settings that keep the architecture (regime, calibration, sampler) may change."
            ) from None
        statistics = {"from_checkpoint": str(init_from)}
        if hasattr(model, "endpoint_mean"):
            statistics.update(mean=model.endpoint_mean.tolist(), std=model.endpoint_std.tolist())
    elif arch.fits_statistics:
        statistics = model.fit_endpoint_statistics(
            scene_loader(SceneDataset(cache, "train", stride=5), batch_size=32)
        )
    else:
        statistics = None
    module = TrajectoryLightning(model, cfg)
    extra = {
        "architecture": model_name,
        "data_files": cache.meta["files"], "cache_key": cache.meta["key"], "split_rule": cache.meta["split_rule"],
        "train_scenes": len(train_set), "val_scenes": len(val_set), "endpoint_statistics": statistics,
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "cv_val_rmse_m": cv_val_rmse,
        "init_from": str(init_from) if init_from is not None else None,
    }
    out.mkdir(parents=True, exist_ok=True)
    callbacks = [
        ModelCheckpoint(dirpath=out / "lightning", filename="best", monitor=MONITOR, mode="min", save_last=True),
        EarlyStopping(monitor=MONITOR, mode="min", patience=cfg.patience),
        ExportBest(out / "best.pt", run_config, extra),
    ]
    # Lightning's start-up chatter (accelerator lines, tips) is not ours to print
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
    logging.getLogger("lightning.fabric").setLevel(logging.WARNING)
    # a resumed run logs beside the earlier logs (logs/resume-1/metrics.csv, ...), never over them
    log_version = f"resume-{len(list((out / 'logs').glob('resume-*'))) + 1}" if resume else ""
    trainer = L.Trainer(
        max_epochs=cfg.max_epochs,
        max_time=dt.timedelta(minutes=cfg.max_minutes) if cfg.max_minutes > 0 else None,
        gradient_clip_val=cfg.gradient_clip,
        accelerator="auto",
        devices=1 if not torch.cuda.is_available() else "auto",
        logger=[CSVLogger(out, name="logs", version=log_version), TensorBoardLogger(out, name="tensorboard", version="")],
        callbacks=callbacks,
        enable_progress_bar=progress,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        log_every_n_steps=10,
        deterministic=False,
    )
    val_loader = scene_loader(val_set, batch_size=cfg.batch_size, num_workers=cfg.num_workers)
    started = time.perf_counter()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*LeafSpec.*")
        trainer.fit(
            module,
            scene_loader(train_set, batch_size=cfg.batch_size, shuffle=True, num_workers=cfg.num_workers, seed=cfg.seed),
            val_loader,
            ckpt_path=str(last) if resume else None,
        )
        if not (out / "best.pt").is_file():  # the time budget ran out before the first validation
            trainer.validate(module, val_loader, verbose=False)
    summary = {
        "out": str(out),
        "best_checkpoint": str(out / "best.pt"),
        "epochs_run": trainer.current_epoch,
        "best_val_rmse_5s_m": callbacks[2].best,
        "train_seconds": round(time.perf_counter() - started, 1),
        "stopped_early": bool(callbacks[1].stopped_epoch),
        **extra,
        "config": to_dict(run_config),
    }
    with atomic_path(out / "train-summary.json") as temporary:
        temporary.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def constant_velocity_rmse(dataset: SceneDataset, batch_size: int) -> list[float]:
    """RMSE at 1..5 s of constant velocity on the targets of ``dataset``'s partition (the bar to beat)."""
    from ded.evaluation.evaluate import score_loader
    from ded.models.baselines.cv import ConstantVelocity

    scores = score_loader(ConstantVelocity(), scene_loader(dataset, batch_size=batch_size), dataset.partition)
    return [round(v, 4) for v in scores["rmse_m"]]


def load_model(path: str | Path) -> tuple[TrajectoryModel, dict]:
    """Rebuild a trained model from a checkpoint written by `ded train`; returns it and the payload."""
    from ded.config import load_config

    payload = load_checkpoint(path)
    arch = architecture(payload.get("train", {}).get("architecture", "ded"))
    run_config = load_config(arch.run_config, payload["config"])
    model = arch.build(run_config.model)
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as error:
        raise DedError(f"{path}: its weights do not fit its config ({str(error).splitlines()[0]}).") from None
    model.eval()
    return model, payload
