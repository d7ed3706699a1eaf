"""`ded plot curves`: a training run's losses and validation RMSE against optimiser steps, from its logs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ded.errors import DedError
from ded.viz.common import STYLE, new_figure, save_figure


def read_run_logs(run: str | Path) -> tuple[pd.DataFrame, dict]:
    """Every metrics.csv of a run (``RUN/logs/metrics.csv`` and those of its resumed sittings), in step
    order, and its train-summary.json (empty when the run has none yet)."""
    run = Path(run)
    if run.is_file() and run.name == "metrics.csv":
        files, summary_path = [run], run.parent.parent / "train-summary.json"
    else:
        files = sorted((run / "logs").rglob("metrics.csv"))
        summary_path = run / "train-summary.json"
    if not files:
        raise DedError(f"{run}: no training logs (expected {run / 'logs' / 'metrics.csv'}, written by `ded train`).")
    frames = []
    for path in files:
        try:
            frames.append(pd.read_csv(path))
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
            raise DedError(f"{path}: not a readable metrics.csv ({error}).") from None
    logs = pd.concat(frames, ignore_index=True)
    if "step" not in logs.columns:
        raise DedError(f"{files[0]}: has no 'step' column; expected the metrics.csv of `ded train`.")
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    return logs.sort_values("step", kind="stable"), summary


def plot_curves(runs: list[str | Path], out: str | Path, labels: list[str] | None = None) -> Path:
    """Three panels against optimiser steps: training loss, validation NLL, validation RMSE at 5 s (with
    constant velocity's and CV-Kalman's levels on the same val subset, and each run's kept checkpoint)."""
    if labels is not None and len(labels) != len(runs):
        raise DedError(f"--label was given {len(labels)} times for {len(runs)} runs; give one per run or none.")
    figure = new_figure(12.0, 3.6)
    loss_ax, nll_ax, rmse_ax = figure.subplots(1, 3)
    colours = [f"C{i}" for i in range(10)]
    for i, run in enumerate(runs):
        logs, summary = read_run_logs(run)
        label = labels[i] if labels else (summary.get("architecture") or Path(run).name)
        colour = colours[i % len(colours)]
        if "train_loss" in logs:
            train = logs.dropna(subset=["train_loss"])
            loss_ax.plot(train["step"], train["train_loss"], color=colour, alpha=0.25, lw=0.6)
            smooth = train["train_loss"].rolling(max(1, len(train) // 30), min_periods=1, center=True).median()
            loss_ax.plot(train["step"], smooth, color=colour, lw=1.4, label=label)
        val = logs.dropna(subset=["val_rmse_5s"]) if "val_rmse_5s" in logs else logs.iloc[:0]
        if "val_nll" in val:
            nll_ax.plot(val["step"], val["val_nll"], color=colour, marker="o", ms=3, lw=1.2, label=label)
        if len(val):
            rmse_ax.plot(val["step"], val["val_rmse_5s"], color=colour, marker="o", ms=3, lw=1.2, label=label)
            best = summary.get("best_val_rmse_5s_m")
            if best is not None:
                at = val.iloc[int(np.argmin(np.abs(val["val_rmse_5s"].to_numpy() - best)))]
                rmse_ax.scatter([at["step"]], [at["val_rmse_5s"]], s=90, facecolor="none", edgecolor=colour, lw=1.5,
                                zorder=5)
        if summary.get("cv_kalman_val_nll") is not None and i == 0:
            nll_ax.axhline(summary["cv_kalman_val_nll"], color=STYLE["history"], ls="--", lw=1.0,
                           label="CV-Kalman (same val scenes)")
        if summary.get("cv_val_rmse_m") and i == 0:
            rmse_ax.axhline(summary["cv_val_rmse_m"][-1], color=STYLE["history"], ls="--", lw=1.0,
                            label="constant velocity (same val scenes)")
    loss_ax.set_title("training loss (light: logged, dark: running median)", fontsize=8)
    nll_ax.set_title("validation NLL (lower is better)", fontsize=8)
    rmse_ax.set_title("validation RMSE at 5 s, m (circle: the kept checkpoint)", fontsize=8)
    for ax in (loss_ax, nll_ax, rmse_ax):
        ax.set_xlabel("optimiser steps", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, frameon=False)
    return save_figure(figure, out)
