"""`ded train` for a fitted model (``TrajectoryModel.fitted``: the trees of ``gbt``, the IDM of ``idm``): one pass, no optimiser steps.

The run leaves what a Lightning run leaves for everything downstream (`ded evaluate`, `ded bench`):
``OUT/best.pt`` in our checkpoint format, ``OUT/run.json`` and ``OUT/train-summary.json`` with the
same keys (epochs and optimiser steps 0, the val RMSE of the fitted model as the "best"). The train
block's seed, strides, scene caps, batch size and threads are used; its optimiser settings, step and
time budgets do not apply (a fit has no steps) and the NLL rule has nothing to select among, so the
val NLL is reported beside CV-Kalman's instead.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import torch

from ded.config import to_dict
from ded.data.scenes import SceneDataset, scene_loader
from ded.evaluation.evaluate import score_loader
from ded.io import atomic_path
from ded.models.base import TrajectoryModel
from ded.models.checkpoint import save_checkpoint
from ded.training.plan import RunPlan, write_run_file


def fit_run(plan: RunPlan, model: TrajectoryModel, train_set: SceneDataset, val_set: SceneDataset, extra: dict,
            say: Callable[..., None] = print) -> dict:
    """Fit ``model`` on ``train_set``'s train targets (val for early stopping and the spread), score it
    on val, and write ``best.pt``, ``run.json`` and ``train-summary.json`` under ``plan.out``.

    ``extra`` is the provenance `ded train` records for
    every run. Returns the summary.
    """
    cfg, out = plan.config.train, plan.out
    threads = cfg.threads if cfg.threads > 0 else torch.get_num_threads()
    torch.set_num_threads(threads)
    write_run_file(plan)
    started = time.perf_counter()
    report = model.fit(scene_loader(train_set, batch_size=cfg.batch_size),
                       scene_loader(val_set, batch_size=cfg.batch_size),
                       threads=threads, seed=cfg.seed, log=lambda line: say(line, flush=True))
    fit_seconds = time.perf_counter() - started
    scores = score_loader(model, scene_loader(val_set, batch_size=cfg.batch_size), "val")
    val_seconds = time.perf_counter() - started - fit_seconds
    val_rmse = [float(v) for v in scores["rmse_m"]]
    val = {key: value for key, value in scores.items() if key != "rmse_m"}
    say(f"{model.name}: val RMSE {' / '.join(f'{v:.2f}' for v in val_rmse)} m, NLL {scores['nll']:.2f} "
        f"(CV: {' / '.join(f'{v:.2f}' for v in extra['cv_val_rmse_m'])} m)", flush=True)
    train = {**extra, "epoch": 0, "optimiser_steps": 0, "val_rmse_m": val_rmse, "val": val, "fit": report,
             "train_seconds_so_far": round(fit_seconds, 1)}
    save_checkpoint(out / "best.pt", plan.architecture, model, to_dict(plan.config), {"train": train})
    summary = {
        "out": str(out),
        "best_checkpoint": str(out / "best.pt"),
        "epochs_run": 0,
        "optimiser_steps": 0,
        "trained_steps": model.steps,
        "best_val_rmse_5s_m": val_rmse[-1],
        "train_seconds": round(fit_seconds + val_seconds, 1),
        "val_seconds": round(val_seconds, 1),
        "hit_time_cap": False,
        "stopped_early": False,
        "fitted": True,
        "fit": report,
        "val_rmse_m": val_rmse,
        "val": val,
        "hardware": {"accelerator": "cpu", "threads": threads, "processes": 1},
        **extra,
        "config": to_dict(plan.config),
    }
    with atomic_path(out / "train-summary.json") as temporary:
        temporary.write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


__all__ = ["fit_run"]
