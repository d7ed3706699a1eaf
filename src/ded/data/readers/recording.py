"""The one type every reader returns: a recording's rows, sorted by (vehicle, frame), in metres."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ded.units import FRAME_RATE_HZ


@dataclass
class Recording:
    """One recording, rows sorted by (vehicle, frame). Coordinates in metres, y along the direction of
    travel, x across it (increasing to the right of travel; lane 1 is the leftmost)."""

    name: str  # file stem, or "<stem>:<location>-<UTC start>" when a csv holds several, "<stem>:dir1" (highD)
    source: Path
    location: str | None  # lower-case Location column value, None if the file has none
    time_offset_ms: int | None  # Global_Time - 100 * Frame_ID, constant within a recording
    vehicle_id: np.ndarray  # (R,) int64
    frame: np.ndarray  # (R,) int64, frame numbers at ``frame_rate_hz`` (every ``frame_step``-th kept)
    x_m: np.ndarray  # (R,) float64, Local_X (lateral) in metres
    y_m: np.ndarray  # (R,) float64, Local_Y (longitudinal) in metres
    lane_id: np.ndarray  # (R,) int64, -1 where unknown
    has_location_column: bool = False
    partition: np.ndarray | None = None  # (R,) int8 0 train / 1 val / 2 test fixed by the input
    # (CS-LSTM .mat files); None: the split rule decides
    frame_rate_hz: int = FRAME_RATE_HZ  # the source's frame rate (10 Hz NGSIM, 25 Hz highD)
    frame_step: int = 1  # rows are kept at frames divisible by this (ded.units.stored_frame_step)
    length_m: np.ndarray | None = None  # (R,) float64 vehicle length where the file has one
    width_m: np.ndarray | None = None  # (R,) float64 vehicle width
    vehicle_class: np.ndarray | None = None  # (R,) float64 NGSIM v_Class (1 motorcycle, 2 auto, 3 truck), NaN unknown
    layout: str = "ngsim"  # "ngsim", "mat", "highd", "tracks": how the rows were read
    details: dict = field(default_factory=dict)  # layout facts kept in the cache's meta (highD: direction, markings)

    @property
    def num_rows(self) -> int:
        return len(self.frame)

    @property
    def num_vehicles(self) -> int:
        return len(np.unique(self.vehicle_id))
