"""Evaluate a model on one partition of a cache: the PROTOCOL section 4 metrics, interval and provenance."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, scene_loader
from ded.errors import DedError
from ded.evaluation.bootstrap import rmse_interval
from ded.evaluation.export import PredictionWriter
from ded.evaluation.looks import count_test_look, format_looks
from ded.evaluation.metrics import TrajectoryMetrics, horizon_squared_errors
from ded.evaluation.paired import VehicleErrors
from ded.evaluation.scene import SceneConsistency, format_scene, front_bumper_recordings
from ded.io import release_memory
from ded.models.base import TrajectoryModel
from ded.provenance import provenance

SCENE_EVERY = 10  # scene metrics at the anchors whose frame is divisible by this (10 frames: every second)
VEHICLE_KEY_SHIFT = 1 << 40  # vehicle key = recording * 2^40 + Vehicle_ID (ids are per recording)


def evaluate(
    model: TrajectoryModel,
    cache: TrajectoryCache,
    partition: str = "test",
    stride: int = 1,
    batch_size: int = 16,
    export: str | Path | None = None,
    n_boot: int = 1000,
    seed: int = 0,
    checkpoint: str | None = None,
    progress: bool = False,
    command: str = "evaluate",
    scene_every: int = SCENE_EVERY,
) -> dict[str, Any]:
    """Score ``model`` on the targets of ``partition`` at every ``stride``-th anchor; returns the result dict.

    The model's heads run for the scored targets only (GE still sees every agent of the scene). A
    sampling model's noise is keyed per (recording, vehicle, anchor frame, ``seed``), so that no
    score depends on the batch size or stride (``ded.models.noise``).

    The result holds the keys PROTOCOL section 4 lists (``rmse_m``, ``rmse_ci95_m``, ``ade_m``, ...),
    the model's own sampler (``sampler_description()``: None for a model that does not sample) and
    the provenance fields. With ``export``, the targets' predictions are written as PROTOCOL
    section 5 rows. A test partition's scoring is one look at it, counted for the data set
    (``test_looks``, ``ded.evaluation.looks``) under ``command``.

    Scene consistency (``result["scene"]``, ``ded.evaluation.scene``): at the anchors whose frame is
    divisible by ``scene_every`` (every second by default; 0: none), every agent with a full history is
    predicted too (the targets' predictions are unchanged: noise is keyed per prediction), and the
    targets' futures are checked against theirs.
    """
    dataset = SceneDataset(cache, partition=partition, stride=stride)
    if len(dataset) == 0:
        raise DedError(
            f"{cache.root}: the {partition} partition has no targets at anchor stride {stride}."
        )
    torch.manual_seed(seed)
    metrics = TrajectoryMetrics()
    scene = SceneConsistency(front_bumper_recordings(cache.meta["recordings"]))
    squared_errors, vehicle_keys, frames = [], [], []
    writer = PredictionWriter(export, cache.recording_names) if export is not None else None
    started = time.perf_counter()
    loader = scene_loader(dataset, batch_size=batch_size)
    if progress:
        from tqdm import tqdm

        loader = tqdm(loader, desc=f"evaluate {model.name} on {partition}", unit="batch", leave=False)
    try:
        for index, batch in enumerate(loader):
            if index % 10 == 9:
                release_memory()  # resident memory stays bounded however long the partition
            mask = batch.target_mask(partition)  # (B, N)
            in_scene = scene_anchors(batch, scene_every)[:, None] & batch.agent_valid & batch.history_valid.all(dim=-1)
            predicted = mask | in_scene  # (B, N)
            prediction = model.predict(batch, predicted, noise_seed=seed)
            if in_scene.any():
                scene.update(batch, prediction.trajectories, prediction.probs, in_scene, mask & in_scene)
            scored = prediction.select(mask)
            future = batch.future[mask]  # (T, 25, 2)
            metrics.update(scored.trajectories, scored.probs, future, scored.sigma, scored.rho)
            squared_errors.append(horizon_squared_errors(scored.trajectories, scored.probs, future))
            vehicle_keys.append(vehicle_keys_of(batch, mask))
            frames.append(anchor_frames_of(batch, mask))
            if writer is not None:
                writer.write(batch, prediction, mask)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    if writer is not None:
        writer.close()
    elapsed = time.perf_counter() - started

    result: dict[str, Any] = {
        "model": model.name,
        "checkpoint": checkpoint,
        "parameters": int(sum(p.numel() for p in model.parameters())),
        **pooled_result(metrics, squared_errors, vehicle_keys, cache, dataset, n_boot, seed, frames),
        "sampler": model.sampler_description(),
        "model_details": model.describe(),
        "scene": {**scene.compute(), "anchors_every": scene_every} if scene_every > 0 else None,
        "elapsed_s": round(elapsed, 3),
    }
    if partition == "test":
        record_test_look(result, cache, model.name, checkpoint, command)
    if export is not None:
        result["export"] = {"path": str(export), "rows": writer.rows}
    return result


def scene_anchors(batch, scene_every: int) -> torch.Tensor:
    """(B,) bool: the scenes of ``batch`` whose scene consistency is measured (frame divisible by ``scene_every``; none for 0)."""
    if scene_every <= 0:
        return torch.zeros(batch.num_scenes, dtype=torch.bool)
    return batch.frame % scene_every == 0


def pooled_result(metrics: TrajectoryMetrics, squared_errors: list[torch.Tensor], vehicle_keys: list[torch.Tensor],
                  cache: TrajectoryCache, dataset: SceneDataset, n_boot: int, seed: int,
                  frames: list[torch.Tensor]) -> dict[str, Any]:
    """The result fields every scored partition has (the metrics, the interval over vehicles, the
    per-vehicle errors a paired comparison needs, the data and the provenance), from the accumulated
    metrics and each target's squared errors (T, 5), vehicle key and anchor frame."""
    scores = metrics.compute()
    errors = torch.cat(squared_errors).double().numpy()  # (T, 5)
    keys = torch.cat(vehicle_keys).numpy()  # (T,)
    anchors = torch.cat(frames).numpy()  # (T,) frame numbers at each recording's own rate
    seconds = anchors / np.asarray(cache.frame_rates_hz, dtype=np.float64)[keys // VEHICLE_KEY_SHIFT]  # (T,)
    per_vehicle = VehicleErrors.from_targets(errors, keys, anchors, seconds)
    interval = rmse_interval(per_vehicle.sums, per_vehicle.counts, n_boot=n_boot, seed=seed)
    meta = cache.meta
    result: dict[str, Any] = {
        "data_files": meta["files"],
        "recordings": cache.recording_names,
        "cache": str(cache.root),
        "cache_key": meta["key"],
        "split_rule": meta["split_rule"],
        "partition": dataset.partition,
        "anchor_stride": dataset.stride,
        "n_scenes": len(dataset),
        "n_targets": int(len(keys)),
        "n_vehicles": int(len(np.unique(keys))),
        **{k: v for k, v in scores.items() if k != "n_targets"},
        "rmse_ci95_m": interval.tolist(),
        "bootstrap": {"unit": "vehicle", "n_boot": n_boot, "seed": seed, "level": 0.95},
        "per_vehicle": per_vehicle.to_json(),
        "seed": seed,
        **provenance(),
    }
    if int(scores["n_targets"]) != result["n_targets"]:  # pragma: no cover - internal consistency
        raise RuntimeError("metric and bootstrap target counts disagree")
    return result


def anchor_frames_of(batch, mask: torch.Tensor) -> torch.Tensor:
    """The anchor frame of each scored target (T,)."""
    return batch.frame[:, None].expand_as(mask)[mask]


def vehicle_keys_of(batch, mask: torch.Tensor) -> torch.Tensor:
    """One key per scored target (T,): its recording and Vehicle_ID (ids are per recording)."""
    recording = batch.recording[:, None].expand_as(mask)[mask]
    return recording * VEHICLE_KEY_SHIFT + batch.vehicle_id[mask]


def score_loader(model: TrajectoryModel, loader, partition: str, noise_seed: int = 0) -> dict[str, Any]:
    """The PROTOCOL section 4 metrics of ``model`` over the ``partition`` targets of ``loader``'s
    scenes (no interval, no export, no provenance: the quick form, for validation and benchmarks)."""
    metrics = TrajectoryMetrics()
    for batch in loader:
        mask = batch.target_mask(partition)
        scored = model.predict(batch, mask, noise_seed=noise_seed).select(mask)
        metrics.update(scored.trajectories, scored.probs, batch.future[mask], scored.sigma, scored.rho)
    return metrics.compute()


def record_test_look(result: dict[str, Any], cache: TrajectoryCache, model_name: str, path: str | None,
                     command: str) -> None:
    """Count one look at ``cache``'s test partition (by the checkpoint or predictions file at ``path``, else
    the model's name) and put ``test_looks`` and this model's count, ``test_evaluations``, into ``result``."""
    looks = count_test_look(cache, str(Path(path).resolve()) if path else model_name, command)
    result["test_looks"] = looks
    result["test_evaluations"] = None if looks is None else looks["model"]


def _coverage_line(coverage: list | None) -> str:
    """The printed line of the 95 % ellipse coverage at 1..5 s (0.95 is calibrated), n/a without Gaussians."""
    label = "coverage of the 95% ellipse (1..5 s)"
    if coverage is None:
        return f"{label}  n/a (no Gaussians)"
    shares = ["n/a" if v is None or not math.isfinite(v) else f"{v:.2f}" for v in coverage]
    return f"{label}  " + " / ".join(shares) + "  (0.95 is calibrated)"


def format_result(result: dict) -> str:
    """The human-readable table of a result: RMSE row with its interval, then the other metrics."""
    lines = [
        f"{result['model']} on {', '.join(result['recordings'])} | split rule {result['split_rule']}, "
        f"partition {result['partition']}, anchor stride {result['anchor_stride']}",
        f"targets {result['n_targets']:,} from {result['n_vehicles']} vehicles in "
        f"{result['n_scenes']:,} scenes | seed {result['seed']} | commit {result['git_commit'][:12]}",
        "",
        f"{'horizon':<10}" + "".join(f"{h:>14}" for h in ("1 s", "2 s", "3 s", "4 s", "5 s")),
        f"{'RMSE (m)':<10}" + "".join(f"{v:>14.2f}" for v in result["rmse_m"]),
        f"{'95% CI':<10}" + "".join(f"[{lo:.2f}, {hi:.2f}]".rjust(14) for lo, hi in result["rmse_ci95_m"]),
        "",
        f"ADE {result['ade_m']:.2f} m | FDE {result['fde_m']:.2f} m | minADE@{result['k']} "
        f"{result['min_ade_m']:.2f} m | minFDE@{result['k']} {result['min_fde_m']:.2f} m | "
        f"MR@2m {result['mr_2m']:.3f} | NLL "
        + ("n/a (no Gaussians)" if result["nll"] is None else f"{result['nll']:.3f}"),
        _coverage_line(result.get("coverage95")),
        *format_scene(result.get("scene")),
    ]
    if result.get("partition") == "test" and "test_looks" in result:
        lines.append(format_looks(result["test_looks"]))
    return "\n".join(lines)
