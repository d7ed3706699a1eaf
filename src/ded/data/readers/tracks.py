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

from ded.data.ranges import (
    MAX_FRAME,
    MAX_LENGTH_M,
    MAX_WIDTH_M,
    Where,
    check_frame_rate,
    check_frames,
    check_ids,
    check_integers,
    check_lanes,
    check_positions,
    check_sizes,
)
from ded.data.readers.csv_table import check_values, header_of, read_columns, sort_and_check_rows
from ded.data.readers.recording import Recording
from ded.data.readers.text_checks import line_of
from ded.errors import InputFileError
from ded.units import stored_frame_step

OPTIONAL = ("lane", "length", "width")
EXPECTED = "a tracks csv with columns id, frame (or time_s), x, y and optional lane, length, width"
TIME_TOLERANCE_FRAMES = 1e-3  # how far from the frame grid a time_s may lie (rounding in the writer)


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
    beside = ("time_s",) if clock == "frame" else ()  # a time_s beside frame must agree with it
    columns = read_columns(path, required, OPTIONAL + beside, EXPECTED)
    check_values(path, columns, required, ("id", "frame"))
    where = Where(path, lambda row: line_of(path, row, 2))
    check_ids(columns["id"], where, "id")
    for name in ("x", "y"):
        check_positions(columns[name], where, name)
    if "lane" in columns:
        check_lanes(columns["lane"], where, "lane")
    for name, largest in (("length", MAX_LENGTH_M), ("width", MAX_WIDTH_M)):
        if name in columns:
            check_sizes(columns[name], where, name, largest, optional=True)
    vehicle = columns["id"].astype(np.int64)
    if "time_s" in columns:
        exact = columns["time_s"] * rate
        with np.errstate(invalid="ignore"):
            grid = np.where(np.isfinite(exact), np.rint(exact), np.nan)
        check_integers(grid, where, "time_s (in frames at --fps)", 0, MAX_FRAME, optional=clock == "frame")
        off = np.flatnonzero(np.abs(exact - grid) > TIME_TOLERANCE_FRAMES)
        if len(off):
            row = int(off[0])
            raise InputFileError(f"{path}, line {line_of(path, row, 2)}: time_s {float(columns['time_s'][row])!r} is not on "
                                 f"the {rate} Hz frame grid (a multiple of {1 / rate:g} s); expected times of "
                                 "whole frames at --fps.")
    if clock == "frame":
        check_frames(columns["frame"], where, "frame")
        frame = columns["frame"].astype(np.int64)
        if "time_s" in columns:
            wrong = np.flatnonzero(~np.isnan(grid) & (grid != frame))
            if len(wrong):
                row = int(wrong[0])
                raise InputFileError(f"{path}, line {line_of(path, row, 2)}: time_s {float(columns['time_s'][row])!r} "
                                     f"is frame {int(grid[row])} at {rate} Hz, but column frame holds {int(frame[row])}; "
                                     "expected the two clocks to agree (or give one of them).")
    else:
        frame = grid.astype(np.int64)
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
