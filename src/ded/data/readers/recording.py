"""The one type every reader returns: a recording's rows, sorted by (vehicle, frame), in metres."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class Recording:
    """One NGSIM recording, rows sorted by (vehicle, frame). Coordinates in metres."""

    name: str  # file stem, or "<stem>:<location>-<UTC start>" when a csv holds several
    source: Path
    location: str | None  # lower-case Location column value, None if the file has none
    time_offset_ms: int | None  # Global_Time - 100 * Frame_ID, constant within a recording
    vehicle_id: np.ndarray  # (R,) int64
    frame: np.ndarray  # (R,) int64, 10 Hz frame numbers
    x_m: np.ndarray  # (R,) float64, Local_X (lateral) in metres
    y_m: np.ndarray  # (R,) float64, Local_Y (longitudinal) in metres
    lane_id: np.ndarray  # (R,) int64, -1 where unknown
    has_location_column: bool = False
    partition: np.ndarray | None = None  # (R,) int8 0 train / 1 val / 2 test fixed by the input
    # (CS-LSTM .mat files); None: the split rule decides

    @property
    def num_rows(self) -> int:
        return len(self.frame)

    @property
    def num_vehicles(self) -> int:
        return len(np.unique(self.vehicle_id))
