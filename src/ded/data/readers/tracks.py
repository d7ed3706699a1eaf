"""The generic tracks csv, for trajectories of any other source: ``ded prepare FILE --layout tracks --fps F``.

Columns by name: ``id`` and ``frame`` (or ``time_s``, seconds, on the ``F`` Hz grid), ``x`` and ``y``
the vehicle's centre in metres (x across the road, increasing to the right of travel; y along the
direction of travel), optional ``lane`` (1 = leftmost), ``length`` and ``width`` (metres). Unknown
extra columns are ignored; empty optional cells are unknown. One file is one recording. As with
NGSIM, a track whose frames have gaps is cut into contiguous segments (counted by ``prepare``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ded.data.readers.csv_table import check_values, header_of, read_columns, sort_and_check_rows
from ded.data.readers.recording import Recording
from ded.data.readers.text_checks import line_of
from ded.errors import InputFileError
from ded.units import PROTOCOL_RATE_HZ, stored_frame_step

OPTIONAL = ("lane", "length", "width")
EXPECTED = "a tracks csv with columns id, frame (or time_s), x, y and optional lane, length, width"
TIME_TOLERANCE_FRAMES = 1e-3  # how far from the frame grid a time_s may lie (rounding in the writer)


def check_frame_rate(fps: float | int, where: str) -> int:
    """``fps`` as an int if it is a whole multiple of 5 Hz, else an error naming ``where``."""
    if not (np.isfinite(fps) and fps == round(fps) and round(fps) >= PROTOCOL_RATE_HZ
            and round(fps) % PROTOCOL_RATE_HZ == 0):
        raise InputFileError(f"{where}: a frame rate of {fps!r} Hz; expected a whole multiple of the protocol's "
                             f"{PROTOCOL_RATE_HZ} Hz (5, 10, 15, 20, 25, ...).")
    return int(round(fps))


def read_tracks_csv(path: str | Path, fps: float | None) -> list[Recording]:
    """Read one generic tracks csv recorded at ``fps`` Hz into one ``Recording``.

    Raises:
        InputFileError: naming the file and the column or line at fault, or a missing / bad ``fps``.
    """
    path = Path(path)
    if fps is None:
        raise InputFileError(f"{path}: --layout tracks needs --fps, the file's frame rate in Hz (e.g. --fps 25).")
    rate = check_frame_rate(fps, f"{path}: --fps")
    names = header_of(path, EXPECTED)
    clock = "frame" if "frame" in names else "time_s" if "time_s" in names else None
    if clock is None:
        raise InputFileError(f"{path}: has neither a frame nor a time_s column; expected {EXPECTED}.")
    required = ("id", clock, "x", "y")
    columns = read_columns(path, required, OPTIONAL, EXPECTED)
    check_values(path, columns, required, ("id", "frame"))
    vehicle = columns["id"].astype(np.int64)
    if clock == "frame":
        frame = columns["frame"].astype(np.int64)
    else:
        exact = columns["time_s"] * rate
        frame = np.rint(exact).astype(np.int64)
        off = np.flatnonzero(np.abs(exact - frame) > TIME_TOLERANCE_FRAMES)
        if len(off):
            row = int(off[0])
            raise InputFileError(f"{path}, line {line_of(path, row, 2)}: time_s {float(columns['time_s'][row])!r} is not on "
                                 f"the {rate} Hz frame grid (a multiple of {1 / rate:g} s); expected times of "
                                 "whole frames at --fps.")
    order = sort_and_check_rows(path, vehicle, frame)
    step = stored_frame_step(rate)
    order = order[frame[order] % step == 0]  # the protocol's grid: nothing else is ever read
    lane = columns.get("lane")
    lane = np.full(len(order), -1, dtype=np.int64) if lane is None else \
        np.where(np.isfinite(lane[order]), lane[order], -1).astype(np.int64)

    def optional(name: str) -> np.ndarray | None:
        return None if name not in columns else columns[name][order]

    return [Recording(
        name=path.stem, source=path, location=None, time_offset_ms=None,
        vehicle_id=vehicle[order], frame=frame[order], x_m=columns["x"][order], y_m=columns["y"][order],
        lane_id=lane, frame_rate_hz=rate, frame_step=step, length_m=optional("length"), width_m=optional("width"),
        layout="tracks", details={"clock": clock},
    )]
