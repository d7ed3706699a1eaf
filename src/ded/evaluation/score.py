"""Score a predictions file (the export format of PROTOCOL section 5) against a cache's ground truth.

Any tool's predictions can be scored with the same metrics, intervals and JSON as ``ded evaluate``
once they are written in the export format: one row per (recording, vehicle_id, frame_id, mode,
step) with the mode's probability and the position in the input's units (feet for NGSIM). The
scored targets are exactly those ``evaluate`` scores on the same partition and anchor stride: every
one must be in the file (a missing target is an error, never silently skipped); rows of other
agents or anchors are ignored and counted. The export has no Gaussians, so NLL and coverage are
n/a.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch

from ded.data.cache import TrajectoryCache
from ded.data.ranges import FRAME_BITS, ID_BITS, MAX_FRAME, MAX_ID
from ded.data.scenes import SceneDataset, scene_loader
from ded.errors import DedError
from ded.evaluation.evaluate import (
    anchor_frames_of,
    pooled_result,
    record_test_look,
    vehicle_keys_of,
)
from ded.evaluation.export import EXPORT_SCHEMA
from ded.evaluation.metrics import TrajectoryMetrics, horizon_squared_errors
from ded.evaluation.scene import SceneConsistency, front_bumper_recordings
from ded.units import FEET_TO_METRES, FUTURE_POINTS

KEY_COLUMNS = ("recording", "vehicle_id", "frame_id")
# a target's key packs (recording, vehicle, frame) with the widths ``prepare`` accepts (ded.data.ranges)


class ScoredFile:
    """A predictions file read into per-target arrays, sorted by (recording, vehicle, frame).

    Attributes:
        keys: (T,) int64 key of each target in the file (recording index, vehicle, frame).
        points_m: (T, K, 25, 2) float64 predicted positions in the recording frame, metres.
        probs: (T, K) float32 mode probabilities.
    """

    def __init__(self, path: str | Path, recording_names: list[str]) -> None:
        self.path = Path(path)
        table = _read_table(self.path)
        _check_columns(table, self.path)
        names = table.column("recording").cast(pa.string())
        unknown = sorted(set(pc.unique(names).to_pylist()) - set(recording_names))
        if unknown:
            raise DedError(
                f"{self.path}: recording(s) {', '.join(map(str, unknown[:5]))} are not in the cache "
                f"(expected names among {', '.join(recording_names)})."
            )
        recording = pc.index_in(names, value_set=pa.array(recording_names, pa.string())).to_numpy(
            zero_copy_only=False).astype(np.int64)
        column = {name: table.column(name).to_numpy(zero_copy_only=False) for name in
                  ("vehicle_id", "frame_id", "mode", "step", "prob", "x", "y")}
        for name in ("prob", "x", "y"):
            bad = ~np.isfinite(column[name].astype(np.float64))
            if bad.any():
                raise DedError(f"{self.path}: row {int(np.argmax(bad)) + 1}: column {name} is not a finite number.")
        vehicle, frame = column["vehicle_id"].astype(np.int64), column["frame_id"].astype(np.int64)
        for name, values, largest in (("vehicle_id", vehicle, MAX_ID), ("frame_id", frame, MAX_FRAME)):
            if len(values) and (values.min() < 0 or values.max() > largest):
                raise DedError(f"{self.path}: column {name} must hold integers in 0 .. {largest:,} (what `ded prepare` "
                               "accepts).")
        mode, step = column["mode"].astype(np.int64), column["step"].astype(np.int64)
        row_keys = target_key(recording, vehicle, frame)
        order = np.lexsort((step, mode, row_keys))
        row_keys, mode, step = row_keys[order], mode[order], step[order]
        self.keys, start, count = np.unique(row_keys, return_index=True, return_counts=True)
        if len(self.keys) == 0:
            raise DedError(f"{self.path}: holds no prediction rows.")
        per_target = int(count[0])
        k = per_target // FUTURE_POINTS
        if per_target % FUTURE_POINTS or (count != per_target).any():
            where = int(np.argmax(count != per_target)) if (count != per_target).any() else 0
            raise DedError(
                f"{self.path}: target {self._describe(self.keys[where], recording_names)} has {int(count[where])} "
                f"rows; expected every target to have K modes x {FUTURE_POINTS} steps with one K for the file."
            )
        expected_mode = np.tile(np.repeat(np.arange(k), FUTURE_POINTS), len(self.keys))
        expected_step = np.tile(np.arange(1, FUTURE_POINTS + 1), k * len(self.keys))
        wrong = (mode != expected_mode) | (step != expected_step)
        if wrong.any():
            target = self.keys[int(np.argmax(wrong)) // per_target]
            raise DedError(
                f"{self.path}: target {self._describe(target, recording_names)}: expected modes 0..{k - 1} "
                f"each with steps 1..{FUTURE_POINTS} exactly once."
            )
        xy = np.stack([column["x"], column["y"]], axis=-1).astype(np.float64)[order] * FEET_TO_METRES
        self.points_m = xy.reshape(len(self.keys), k, FUTURE_POINTS, 2)
        self.probs = column["prob"].astype(np.float32)[order].reshape(len(self.keys), k, FUTURE_POINTS)[..., 0]
        if (self.probs < 0).any():
            raise DedError(f"{self.path}: column prob has negative values; expected mode probabilities.")
        self.rows = table.num_rows
        self.num_modes = k

    @staticmethod
    def _describe(key: int, recording_names: list[str]) -> str:
        recording, vehicle, frame = split_key(int(key))
        return f"(recording {recording_names[recording]}, vehicle {vehicle}, frame {frame})"

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """Row index of each key in the file, -1 where the file has no such target."""
        index = np.searchsorted(self.keys, keys)
        index = np.minimum(index, len(self.keys) - 1)
        return np.where(self.keys[index] == keys, index, -1)


def target_key(recording, vehicle, frame) -> np.ndarray:
    """One int64 per (recording index, vehicle id, frame)."""
    recording, vehicle, frame = (np.asarray(a, dtype=np.int64) for a in (recording, vehicle, frame))
    return (recording << (ID_BITS + FRAME_BITS)) | (vehicle << FRAME_BITS) | frame


def split_key(key: int) -> tuple[int, int, int]:
    return key >> (ID_BITS + FRAME_BITS), (key >> FRAME_BITS) & MAX_ID, key & MAX_FRAME


def _read_table(path: Path) -> pa.Table:
    if not path.is_file():
        raise DedError(f"{path}: no such predictions file.")
    suffix = path.suffix.lower()
    try:
        if suffix == ".parquet":
            import pyarrow.parquet as pq

            return pq.read_table(path)
        if suffix == ".csv":
            import pyarrow.csv as pacsv

            types = {field.name: field.type for field in EXPORT_SCHEMA}
            return pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(column_types=types))
    except (pa.ArrowInvalid, OSError) as error:
        raise DedError(f"{path}: not a readable predictions file in the export format ({error}).") from None
    raise DedError(f"{path}: expected a .csv or .parquet predictions file.")


def _check_columns(table: pa.Table, path: Path) -> None:
    missing = [name for name in (*KEY_COLUMNS, "mode", "prob", "step", "x", "y") if name not in table.column_names]
    if missing:
        raise DedError(
            f"{path}: missing column(s) {', '.join(missing)}; the export format has "
            f"{', '.join(field.name for field in EXPORT_SCHEMA)}."
        )
    for name in ("vehicle_id", "frame_id", "mode", "step", "prob", "x", "y"):
        kind = table.schema.field(name).type
        if not (pa.types.is_integer(kind) or pa.types.is_floating(kind)):
            raise DedError(f"{path}: column {name} holds {kind}; expected numbers.")


def _scene_update(scene: SceneConsistency, predictions: ScoredFile, batch, mask: torch.Tensor, scene_every: int) -> None:
    """Add the scenes of ``batch`` whose frame is divisible by ``scene_every``, with every agent the file predicts."""
    chosen = (batch.frame % scene_every == 0)[:, None] & batch.agent_valid  # (B, N)
    if not (chosen & mask).any():
        return
    scene_index, agent = torch.nonzero(chosen, as_tuple=True)
    keys = target_key(batch.recording[scene_index].numpy(), batch.vehicle_id[scene_index, agent].numpy(),
                      batch.frame[scene_index].numpy())
    rows = predictions.lookup(keys)
    found = torch.from_numpy(rows >= 0)
    predicted = torch.zeros_like(chosen)
    predicted[scene_index[found], agent[found]] = True
    k = predictions.num_modes
    trajectories = torch.zeros(*chosen.shape, k, FUTURE_POINTS, 2, dtype=torch.float64)
    probs = torch.full((*chosen.shape, k), 1.0 / k)
    origin = (batch.scene_origin[scene_index[found]] + batch.position[scene_index[found], agent[found]].double())
    trajectories[scene_index[found], agent[found]] = (torch.from_numpy(predictions.points_m[rows[rows >= 0]])
                                                      - origin[:, None, None, :])
    probs[scene_index[found], agent[found]] = torch.from_numpy(predictions.probs[rows[rows >= 0]])
    scene.update(batch, trajectories, probs, predicted, mask & predicted)


def score_predictions(
    path: str | Path,
    cache: TrajectoryCache,
    partition: str = "test",
    stride: int = 1,
    n_boot: int = 1000,
    seed: int = 0,
    batch_size: int = 64,
    count_evaluation: bool = True,
    command: str = "score",
    scene_every: int = 1,
) -> dict[str, Any]:
    """Score the predictions in ``path`` on the ``partition`` targets of ``cache`` at anchor ``stride``.

    Scene consistency (``result["scene"]``, ``ded.evaluation.scene``) at the scored anchors whose frame is
    divisible by ``scene_every`` (default every one; 0: none), with every agent of the scene that the file
    predicts (a ``ded predict`` file holds every agent with a full history; an ``--export`` only the targets).

    ``count_evaluation=False`` leaves the cache's count of test evaluations as it is (re-reading the
    errors of a row already counted). Returns the result dict of ``evaluate`` (same keys; ``model`` is the file's name, NLL and coverage
    None) with ``predictions`` (the file, its rows and K, and the rows of targets not scored).
    """
    started = time.perf_counter()
    predictions = ScoredFile(path, cache.recording_names)
    dataset = SceneDataset(cache, partition=partition, stride=stride)
    if len(dataset) == 0:
        raise DedError(f"{cache.root}: the {partition} partition has no targets at anchor stride {stride}.")
    metrics = TrajectoryMetrics()
    consistency = SceneConsistency(front_bumper_recordings(cache.meta["recordings"]))
    squared_errors, vehicle_keys, frames = [], [], []
    used = np.zeros(len(predictions.keys), dtype=bool)
    missing, first_missing = 0, None
    for batch in scene_loader(dataset, batch_size=batch_size):
        mask = batch.target_mask(partition)  # (B, N)
        scene, agent = torch.nonzero(mask, as_tuple=True)
        keys = target_key(batch.recording[scene].numpy(), batch.vehicle_id[scene, agent].numpy(),
                          batch.frame[scene].numpy())
        rows = predictions.lookup(keys)
        absent = rows < 0
        if absent.any():
            missing += int(absent.sum())
            first_missing = first_missing if first_missing is not None else int(keys[np.argmax(absent)])
            continue
        used[rows] = True
        origin = (batch.scene_origin[scene] + batch.position[scene, agent].double()).numpy()  # (T, 2)
        relative = predictions.points_m[rows] - origin[:, None, None, :]  # (T, K, 25, 2)
        trajectories = torch.from_numpy(relative.astype(np.float32))
        probs = torch.from_numpy(predictions.probs[rows])
        future = batch.future[mask]
        metrics.update(trajectories, probs, future)
        squared_errors.append(horizon_squared_errors(trajectories, probs, future))
        vehicle_keys.append(vehicle_keys_of(batch, mask))
        frames.append(anchor_frames_of(batch, mask))
        if scene_every > 0:
            _scene_update(consistency, predictions, batch, mask, scene_every)
    if missing:
        raise DedError(
            f"{predictions.path}: has no prediction for {missing:,} of the {partition} targets at anchor stride "
            f"{stride}, e.g. {ScoredFile._describe(first_missing, cache.recording_names)}; every scored target "
            "needs its K modes (predict the same partition and stride, or score with the stride the file was made at)."
        )
    result: dict[str, Any] = {
        "model": predictions.path.name,
        "checkpoint": None,
        **pooled_result(metrics, squared_errors, vehicle_keys, cache, dataset, n_boot, seed, frames),
        "predictions": {
            "path": str(predictions.path),
            "rows": predictions.rows,
            "k": predictions.num_modes,
            "targets_in_file": len(predictions.keys),
            "targets_not_scored": int((~used).sum()),
        },
        "scene": {**consistency.compute(), "anchors_every": scene_every} if scene_every > 0 else None,
        "elapsed_s": round(time.perf_counter() - started, 3),
    }
    if partition == "test" and count_evaluation:  # scoring a test file is a look at the test partition like any other
        record_test_look(result, cache, predictions.path.name, str(predictions.path), command)
    return result
