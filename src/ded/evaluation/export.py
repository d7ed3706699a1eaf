"""The predictions export of PROTOCOL section 5: one row per (agent, anchor, mode, step), csv or parquet."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import torch

from ded.data.batch import Batch
from ded.errors import DedError
from ded.io import make_readable, remove_stale
from ded.models.base import Prediction
from ded.units import FEET_TO_METRES, FUTURE_POINTS, STEP_DT_S

ROWS_PER_WRITE = 1_000_000
EXPORT_SCHEMA = pa.schema(
    [
        ("recording", pa.string()),
        ("vehicle_id", pa.int64()),
        ("frame_id", pa.int64()),
        ("mode", pa.int16()),
        ("prob", pa.float32()),
        ("step", pa.int16()),
        ("t", pa.float32()),
        ("x", pa.float64()),  # Local_X in the input's units (feet for NGSIM)
        ("y", pa.float64()),  # Local_Y in the input's units
    ]
)


class PredictionWriter:
    """Streams prediction rows into a csv or parquet file, renamed into place only when complete.

    Args:
        path: the output file; its suffix (.csv or .parquet) picks the format.
        recording_names: names indexed by ``Batch.recording``.
    """

    def __init__(self, path: str | Path, recording_names: list[str]) -> None:
        self.path = Path(path)
        self.format = self.path.suffix.lower()
        if self.format not in (".csv", ".parquet"):
            raise DedError(f"{self.path}: the export's suffix must be .csv or .parquet.")
        self.recording_names = recording_names
        self.path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(self.path)  # what a killed writer of this file left
        handle, temporary = tempfile.mkstemp(prefix=f".{self.path.name}.{os.getpid()}.", suffix=".tmp",
                                             dir=self.path.parent)
        os.close(handle)
        self._temporary = Path(temporary)
        make_readable(self._temporary)
        if self.format == ".csv":
            self._writer = pacsv.CSVWriter(str(self._temporary), EXPORT_SCHEMA)
        else:
            self._writer = pq.ParquetWriter(str(self._temporary), EXPORT_SCHEMA)
        self.rows = 0
        self._pending: list[pa.Table] = []
        self._pending_rows = 0

    def write(self, batch: Batch, prediction: Prediction, mask: torch.Tensor) -> None:
        """Write the agents of ``batch`` where ``mask`` (B, N) is True: K modes x 25 steps each."""
        scene, agent = torch.nonzero(mask, as_tuple=True)  # (T,), (T,)
        if len(scene) == 0:
            return
        k = prediction.num_modes
        origin = batch.scene_origin[scene] + batch.position[scene, agent].double()  # (T, 2) m
        points = origin[:, None, None, :] + prediction.trajectories[scene, agent].double()  # (T, K, 25, 2)
        points = (points / FEET_TO_METRES).numpy()
        t_count = len(scene)
        per_target = k * FUTURE_POINTS
        names = np.asarray(self.recording_names, dtype=object)[batch.recording[scene].numpy()]
        table = pa.table(
            {
                "recording": np.repeat(names, per_target),
                "vehicle_id": np.repeat(batch.vehicle_id[scene, agent].numpy(), per_target),
                "frame_id": np.repeat(batch.frame[scene].numpy(), per_target),
                "mode": np.tile(np.repeat(np.arange(k, dtype=np.int16), FUTURE_POINTS), t_count),
                "prob": np.repeat(prediction.probs[scene, agent].float().numpy().ravel(), FUTURE_POINTS),
                "step": np.tile(np.arange(1, FUTURE_POINTS + 1, dtype=np.int16), t_count * k),
                "t": np.tile(
                    (np.arange(1, FUTURE_POINTS + 1) * STEP_DT_S).astype(np.float32), t_count * k
                ),
                "x": points[..., 0].ravel(),
                "y": points[..., 1].ravel(),
            },
            schema=EXPORT_SCHEMA,
        )
        self._pending.append(table)
        self._pending_rows += table.num_rows
        self.rows += table.num_rows
        if self._pending_rows >= ROWS_PER_WRITE:
            self._flush()

    def _flush(self) -> None:
        """Write the buffered rows as one block (one parquet row group, not one per batch)."""
        if self._pending:
            self._writer.write_table(pa.concat_tables(self._pending))
            self._pending, self._pending_rows = [], 0
            pa.default_memory_pool().release_unused()  # else the allocator keeps every block: RSS grows with the file

    def close(self) -> None:
        """Finish the file and rename it into place."""
        self._flush()
        self._writer.close()
        os.replace(self._temporary, self.path)

    def abort(self) -> None:
        """Drop the partial file."""
        try:
            self._writer.close()
        finally:
            self._temporary.unlink(missing_ok=True)

    def __enter__(self) -> PredictionWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def read_predictions(path: str | Path):
    """Read an export back as a pandas DataFrame."""
    import pandas as pd

    path = Path(path)
    if path.suffix.lower() == ".parquet":
        return pd.read_parquet(path)
    return pd.read_csv(path)
