"""The callbacks of `ded train`'s Lightning run: the resumable checkpoint written on a clock, and the
export of the best validated weights as ``best.pt``."""

from __future__ import annotations

import time
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import Callback

from ded.config import to_dict
from ded.models.checkpoint import save_checkpoint
from ded.training.config import RunConfig
from ded.training.module import TrajectoryLightning

MONITOR = "val_rmse_5s"


class PeriodicCheckpoint(Callback):
    """Writes the resumable ``lightning/last.ckpt`` every ``minutes`` of training (between validations too),
    atomically, so that a run killed at any moment resumes with ``--resume`` losing at most that interval."""

    def __init__(self, path: Path, minutes: float) -> None:
        self.path = path
        self.seconds = minutes * 60.0
        self._last = time.monotonic()

    def on_train_start(self, trainer: L.Trainer, module: TrajectoryLightning) -> None:
        self._last = time.monotonic()

    def on_train_batch_end(self, trainer: L.Trainer, module, outputs, batch, batch_index: int) -> None:
        if self.seconds <= 0:
            return
        due = time.monotonic() - self._last >= self.seconds
        if trainer.world_size > 1:  # every process saves together (the save is collective), as rank 0 decides
            due = bool(trainer.strategy.broadcast(due, src=0))
        if due:
            self.save(trainer)

    def save(self, trainer: L.Trainer) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        temporary = self.path.with_name(f".{self.path.name}.tmp")
        trainer.save_checkpoint(temporary, weights_only=False)  # the whole state, for --resume
        if trainer.is_global_zero:
            temporary.replace(self.path)
        self._last = time.monotonic()




class ExportBest(Callback):
    """Writes ``best.pt`` (our self-describing format) whenever val RMSE at 5 s improves.

    Args:
        path: where the best checkpoint goes.
        run_config: the resolved config stored in the checkpoint.
        extra: provenance stored beside it (data, cache key, endpoint statistics).
        best: the val RMSE at 5 s to beat (a resumed run's best so far).
        nll_bar: CV-Kalman's NLL on the same val subset; a validation whose NLL is worse is not selected.
    """

    def __init__(self, path: Path, architecture: str, run_config: RunConfig, extra: dict,
                 best: float = float("inf"), nll_bar: float | None = None) -> None:
        self.path = path
        self.architecture = architecture
        self.run_config = run_config
        self.extra = extra
        self.best = best
        self.nll_bar = nll_bar
        self.started = time.perf_counter()

    def on_validation_end(self, trainer: L.Trainer, module: TrajectoryLightning) -> None:
        if trainer.sanity_checking or MONITOR not in trainer.callback_metrics:
            return
        if not module.model.final_regime():  # weights inside a warm-up are never selected
            return
        nll = trainer.callback_metrics.get("val_nll")
        if self.nll_bar is not None and nll is not None and not float(nll) <= self.nll_bar:
            return  # Gaussians less honest than CV-Kalman's on the same val subset are never selected
        value = float(trainer.callback_metrics[MONITOR])
        if not value < self.best or not trainer.is_global_zero:
            return
        self.best = value
        self.export(trainer, module)

    def export(self, trainer: L.Trainer, module: TrajectoryLightning, note: str | None = None) -> None:
        val_rmse = [float(trainer.callback_metrics[f"val_rmse_{h}s"]) for h in range(1, 6)]
        val = {key[4:]: float(value) for key, value in trainer.callback_metrics.items()
               if key.startswith("val_") and not key.startswith("val_rmse_")}
        train = {**self.extra, "epoch": trainer.current_epoch, "optimiser_steps": module.model.steps,
                 "val_rmse_m": val_rmse, "val": val,
                 "train_seconds_so_far": round(time.perf_counter() - self.started, 1)}
        if note:
            train["selection_note"] = note
        save_checkpoint(self.path, self.architecture, module.model, to_dict(self.run_config), {"train": train})
