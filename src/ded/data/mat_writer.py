"""Writing a ded cache as CS-LSTM's ``TrainSet.mat`` / ``ValSet.mat`` / ``TestSet.mat`` (DESIGN, "The package").

The layout, manoeuvre labels and neighbour grid are the ones described in ``ded.data.mat_layout``.
Files are written with ``scipy.io.savemat(format="5", do_compression=True)``, the on-disk format of
MATLAB's default ``save(..., '-v7')``.

Writing (``export_cache_mat``): dataset id = index of the recording in the cache + 1 (the summary
lists the mapping). Rows with an unknown lane (rule, stated): the vehicle's nearest row in time with
a known lane (the earlier on a tie); a vehicle with no known lane at all gets
``floor(Local_X / 12 ft) + 1`` (at least 1), NGSIM's lanes being about 12 ft wide and counted from the
left edge. US-101 is recognised by the recording's ``location`` (``us-101``), or, without one, by
``us101`` / ``us-101`` in its name.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ded.data.cache import TrajectoryCache
from ded.data.mat_layout import (
    BRAKING_RATIO,
    CELL_LENGTH_FT,
    EARLIER_ROWS,
    FILE_NAMES,
    FUTURE_WINDOW,
    GRID_BASE,
    GRID_CELLS,
    GRID_HALF_LENGTH_FT,
    HISTORY_WINDOW,
    LATERAL_WINDOW,
    TRAJ_COLUMNS,
    US101_MERGED_LANE,
)
from ded.errors import DedError
from ded.io import atomic_path
from ded.units import FEET_TO_METRES

INPUT_DECIMALS_FT = 3  # NGSIM's Local_X / Local_Y carry 0.001 ft (so do `ded simulate`'s files)

LANE_WIDTH_FT = 12.0  # only for vehicles without any known lane
_MAX_EXACT_SINGLE = 2**24  # integers a single-precision traj holds exactly


@dataclass
class MatExportSummary:
    """What ``export_cache_mat`` wrote: per file, samples (traj rows) and vehicles (non-empty tracks)."""

    paths: dict[str, Path]  # file name -> written path
    samples: dict[str, int]
    vehicles: dict[str, int]
    datasets: dict[int, str]  # dataset id -> recording name
    lane_rows_filled: int = 0  # rows with an unknown lane that took the vehicle's nearest known lane
    lane_rows_from_position: int = 0  # rows of vehicles without a known lane: floor(x / 12 ft) + 1
    notes: list[str] = field(default_factory=list)

    def describe(self) -> str:
        """A few lines for the command line."""
        lines = [f"{name}: {self.samples[name]:,} samples, {self.vehicles[name]:,} vehicles -> {path}"
                 for name, path in self.paths.items()]
        lines.append("dataset ids: " + ", ".join(f"{i} = {name}" for i, name in self.datasets.items()))
        if self.lane_rows_filled or self.lane_rows_from_position:
            lines.append(
                f"unknown lanes: {self.lane_rows_filled:,} rows took the vehicle's nearest known lane, "
                f"{self.lane_rows_from_position:,} rows floor(Local_X / 12 ft) + 1"
            )
        return "\n".join(lines)


def export_cache_mat(cache_dir: str | Path, out_dir: str | Path) -> MatExportSummary:
    """Write ``TrainSet.mat``, ``ValSet.mat``, ``TestSet.mat`` of a ded cache into ``out_dir`` (CS-LSTM layout).

    Each file is written to a temporary name and renamed only once all three are complete.
    """
    cache = TrajectoryCache.open(cache_dir)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise DedError(f"{out_dir}: exists and is not a folder; choose another --out for the .mat files.")
    other_rate = [name for name, rate, step in zip(cache.recording_names, cache.frame_rates_hz, cache.frame_steps,
                                                   strict=True) if (rate, step) != (10, 1)]
    if other_rate:  # CS-LSTM's files are NGSIM's 10 Hz frames in feet; its grid and manoeuvres count 10 Hz frames
        raise DedError(f"{cache.root}: recording {other_rate[0]} is not at NGSIM's 10 Hz (every frame kept), and "
                       "CS-LSTM's .mat layout holds 10 Hz NGSIM frames only; export-mat takes caches of NGSIM or "
                       "10 Hz recordings.")
    arrays = cache.arrays
    length = np.asarray(arrays["track_length"])
    start = np.asarray(arrays["track_row_start"])
    if len(length) and (start[0] != 0 or (np.diff(start) != length[:-1]).any()):
        raise DedError(f"{cache.root}: the cache's tracks do not tile its rows; re-run `ded prepare`.")
    recording = np.repeat(np.asarray(arrays["track_recording"]), length)  # (R,)
    vehicle = np.repeat(np.asarray(arrays["track_vehicle_id"]), length)
    partition = np.repeat(np.asarray(arrays["track_partition"]), length)
    frame = np.repeat(np.asarray(arrays["track_first_frame"]), length) + (np.arange(len(recording)) - np.repeat(start, length))
    positions_m = np.asarray(arrays["positions"], dtype=np.float64)  # (R, 2)
    # back to the input's text values: the cache keeps float32 metres, whose round trip to feet is off by
    # up to an ulp; NGSIM records 0.001 ft, so rounding there restores the value MATLAB reads (then single)
    x_ft = np.round(positions_m[:, 0] / FEET_TO_METRES, INPUT_DECIMALS_FT).astype(np.float32)
    y_ft = np.round(positions_m[:, 1] / FEET_TO_METRES, INPUT_DECIMALS_FT).astype(np.float32)
    for name, values in (("vehicle id", vehicle), ("frame", frame)):
        if len(values) and (values.min() < (1 if name == "vehicle id" else 0) or values.max() >= _MAX_EXACT_SINGLE):
            raise DedError(
                f"{cache.root}: a {name} of {values.min()} .. {values.max()} cannot be written to CS-LSTM's layout "
                f"(ids are MATLAB indices from 1 and single precision holds whole numbers below {_MAX_EXACT_SINGLE})."
            )

    # a vehicle: the rows of one (recording, vehicle id), contiguous since rows are sorted that way
    new_vehicle = np.ones(len(recording), dtype=bool)
    new_vehicle[1:] = (recording[1:] != recording[:-1]) | (vehicle[1:] != vehicle[:-1])
    vehicle_start = np.flatnonzero(new_vehicle)
    vehicle_end = np.append(vehicle_start[1:], len(recording))  # exclusive
    owner = np.cumsum(new_vehicle) - 1  # (R,) vehicle index of each row
    first_row, last_row = vehicle_start[owner], vehicle_end[owner] - 1

    lane, filled, from_position = _resolve_lanes(np.asarray(arrays["lane_id"], dtype=np.int64), owner, frame, x_ft)
    us101 = np.array([_is_us101(r) for r in cache.meta["recordings"]], dtype=bool)
    lane = np.where(us101[recording] & (lane >= US101_MERGED_LANE), US101_MERGED_LANE, lane)

    count = vehicle_end[owner] - first_row  # rows of the row's vehicle
    kept = count > EARLIER_ROWS
    kept &= frame[np.minimum(first_row + EARLIER_ROWS, last_row)] <= frame
    kept &= frame[last_row] > frame + 1
    sample = np.flatnonzero(kept)  # (N,) rows that are samples, in (recording, vehicle, frame) order

    traj = np.zeros((len(sample), TRAJ_COLUMNS), dtype=np.float32)
    traj[:, 0] = recording[sample] + 1
    traj[:, 1] = vehicle[sample]
    traj[:, 2] = frame[sample]
    traj[:, 3] = x_ft[sample]
    traj[:, 4] = y_ft[sample]
    traj[:, 5] = lane[sample]
    traj[:, 6] = lateral_manoeuvre(lane, sample, first_row[sample], last_row[sample])
    traj[:, 7] = longitudinal_manoeuvre(y_ft, sample, first_row[sample], last_row[sample])
    traj[:, 8:] = neighbour_grid(recording, frame, lane, y_ft, vehicle, sample)

    summary = MatExportSummary(paths={}, samples={}, vehicles={},
                               datasets={i + 1: name for i, name in enumerate(cache.recording_names)},
                               lane_rows_filled=filled, lane_rows_from_position=from_position)
    contents = []
    for code, name in enumerate(FILE_NAMES):
        mine = partition[sample] == code
        tracks = _tracks_cell(code, partition, recording, vehicle, vehicle_start, vehicle_end, frame, x_ft, y_ft)
        contents.append((name, {"traj": traj[mine], "tracks": tracks}))
        summary.samples[name] = int(mine.sum())
        summary.vehicles[name] = int(sum(np.asarray(t).size > 0 for t in tracks.flat))
    out_dir.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:  # all three temporaries complete before any is renamed
        for name, variables in contents:
            temporary = stack.enter_context(atomic_path(out_dir / name))
            _save(temporary, variables)
            summary.paths[name] = out_dir / name
    return summary


def _save(path: Path, variables: dict[str, np.ndarray]) -> None:
    """MAT 5 with compression: the on-disk format of MATLAB's default ``save(..., '-v7')``."""
    import scipy.io

    with path.open("wb") as handle:
        scipy.io.savemat(handle, variables, format="5", do_compression=True, oned_as="column")


def _is_us101(recording: dict) -> bool:
    """Whether a cache recording is US-101 (its lanes 6 and above are merged), by location or by name."""
    location = recording.get("location")
    if location:
        return location.lower() == "us-101"
    name = str(recording.get("name", "")).lower()
    return "us101" in name or "us-101" in name


def _resolve_lanes(
    lane: np.ndarray, owner: np.ndarray, frame: np.ndarray, x_ft: np.ndarray
) -> tuple[np.ndarray, int, int]:
    """Lane per row (R,) with unknowns (-1) filled: nearest known row of the vehicle, else from Local_X.

    Returns the lanes, the count of rows filled from the vehicle's own lanes, and from the position.
    """
    known = lane >= 0
    if known.all():
        return lane, 0, 0
    index = np.arange(len(lane))
    before = np.maximum.accumulate(np.where(known, index, -1))  # last known row at or before
    after = np.minimum.accumulate(np.where(known, index, len(lane))[::-1])[::-1]  # first at or after
    before_ok = (before >= 0) & (owner[np.maximum(before, 0)] == owner)
    after_ok = (after < len(lane)) & (owner[np.minimum(after, len(lane) - 1)] == owner)
    gap_before = np.where(before_ok, frame - frame[np.maximum(before, 0)], np.iinfo(np.int64).max)
    gap_after = np.where(after_ok, frame[np.minimum(after, len(lane) - 1)] - frame, np.iinfo(np.int64).max)
    nearest = np.where(gap_before <= gap_after, before, after)
    from_vehicle = ~known & (before_ok | after_ok)
    from_position = ~known & ~from_vehicle
    resolved = lane.copy()
    resolved[from_vehicle] = lane[nearest[from_vehicle]]
    resolved[from_position] = np.maximum(np.floor(x_ft[from_position] / LANE_WIDTH_FT).astype(np.int64) + 1, 1)
    return resolved, int(from_vehicle.sum()), int(from_position.sum())


def lateral_manoeuvre(lane: np.ndarray, sample: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(N,) 1 keep / 2 left / 3 right from the lanes 40 rows before and after each sample row.

    lane (R,) per row; sample, first, last (N,): the sample's row and its vehicle's first and last rows.
    """
    later = lane[np.minimum(last, sample + LATERAL_WINDOW)]
    earlier = lane[np.maximum(first, sample - LATERAL_WINDOW)]
    now = lane[sample]
    right = (later > now) | (now > earlier)
    left = (later < now) | (now < earlier)
    return np.where(right, 3, np.where(left, 2, 1))


def longitudinal_manoeuvre(y_ft: np.ndarray, sample: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(N,) 1 normal / 2 braking: mean speed over the next 50 rows below 0.8 x that over the last 30 (float32).

    y_ft (R,) float32 longitudinal positions; sample, first, last (N,) as in ``lateral_manoeuvre``.
    """
    upper = np.minimum(last, sample + FUTURE_WINDOW)
    lower = np.maximum(first, sample - HISTORY_WINDOW)
    with np.errstate(divide="ignore", invalid="ignore"):  # a standing vehicle: x / 0 as MATLAB has it
        past = (y_ft[sample] - y_ft[lower]) / (sample - lower).astype(np.float32)
        future = (y_ft[upper] - y_ft[sample]) / (upper - sample).astype(np.float32)
        braking = (future / past) < BRAKING_RATIO
    braking &= (upper != sample) & (lower != sample)
    return np.where(braking, 2, 1)


def neighbour_grid(
    recording: np.ndarray, frame: np.ndarray, lane: np.ndarray, y_ft: np.ndarray, vehicle: np.ndarray,
    sample: np.ndarray,
) -> np.ndarray:
    """(N, 39) neighbour vehicle ids (0 empty) of each sample row, by lane and 15 ft cells (float32 maths).

    recording, frame, lane, vehicle (R,) int and y_ft (R,) float32 per row; sample (N,) rows.
    """
    grid = np.zeros((len(sample), GRID_CELLS), dtype=np.int64)
    if len(sample) == 0:
        return grid
    index = _GridIndex(recording, frame, lane, y_ft)
    for begin in range(0, len(sample), _GRID_CHUNK):  # bounded memory on full NGSIM recordings
        chunk = slice(begin, begin + _GRID_CHUNK)
        grid[chunk] = index.cells(sample[chunk], y_ft, vehicle)
    return grid


_GRID_CHUNK = 200_000  # samples per pass: a few million (sample, candidate) pairs


class _GridIndex:
    """Rows sorted by (recording, frame, lane, y), for finding each sample's neighbours by binary search."""

    def __init__(self, recording: np.ndarray, frame: np.ndarray, lane: np.ndarray, y_ft: np.ndarray) -> None:
        # y replaced by its exact rank among the values, so that the sort key is an exact int64
        lanes = int(lane.max()) + 3  # lane + 1 of any row stays below this
        frames = int(frame.max() - frame.min()) + 1
        self.group = (recording * frames + (frame - frame.min())) * lanes + (lane + 1)
        self.values = np.unique(y_ft)
        self.width = len(self.values) + 1
        key = self.group * self.width + np.searchsorted(self.values, y_ft)
        self.order = np.argsort(key, kind="stable")
        self.key = key[self.order]

    def cells(self, sample: np.ndarray, y_ft: np.ndarray, vehicle: np.ndarray) -> np.ndarray:
        """(n, 39) neighbour ids of the sample rows ``sample`` (n,)."""
        grid = np.zeros((len(sample), GRID_CELLS), dtype=np.int64)
        y_sample = y_ft[sample].astype(np.float64)
        # a candidate window slightly wider than +-90 ft; the exact float32 test follows
        low = np.searchsorted(self.values, y_sample - 91.0, side="left")
        high = np.searchsorted(self.values, y_sample + 91.0, side="right")  # first rank past the window
        for offset, base in GRID_BASE.items():
            target = self.group[sample] + offset
            lo = np.searchsorted(self.key, target * self.width + low, side="left")
            hi = np.searchsorted(self.key, target * self.width + high, side="left")
            counts = hi - lo
            total = int(counts.sum())
            if total == 0:
                continue
            who = np.repeat(np.arange(len(sample)), counts)  # (P,) index into sample
            within = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
            other = self.order[np.repeat(lo, counts) + within]  # (P,) candidate rows
            dy = y_ft[other] - y_ft[sample[who]]  # float32, as in the MATLAB script
            near = np.abs(dy) < GRID_HALF_LENGTH_FT
            if offset == 0:
                near &= dy != 0
            who, other, dy = who[near], other[near], dy[near]
            scaled = (dy + GRID_HALF_LENGTH_FT) / CELL_LENGTH_FT  # float32, in (0, 12)
            rounded = np.floor(scaled)
            rounded += (scaled - rounded) >= 0.5  # MATLAB's round: half away from zero (scaled > 0)
            cell = base - 1 + rounded.astype(np.int64)  # 0-based column of the grid
            np.maximum.at(grid, (who, cell), vehicle[other])  # the later (larger) vehicle id wins a cell
        return grid


def _tracks_cell(
    code: int, partition: np.ndarray, recording: np.ndarray, vehicle: np.ndarray,
    vehicle_start: np.ndarray, vehicle_end: np.ndarray, frame: np.ndarray, x_ft: np.ndarray, y_ft: np.ndarray,
) -> np.ndarray:
    """The ``tracks`` cell array of one partition: (datasets, vehicles) object array of 3 x T float32."""
    mine = [(s, e) for s, e in zip(vehicle_start, vehicle_end, strict=True) if partition[s] == code]
    if not mine:
        return np.empty((0, 0), dtype=object)
    datasets = max(int(recording[s]) + 1 for s, _ in mine)
    vehicles = max(int(vehicle[s]) for s, _ in mine)
    cell = np.empty((datasets, vehicles), dtype=object)
    for index in np.ndindex(cell.shape):
        cell[index] = np.zeros((0, 0))  # MATLAB's [] in an unfilled cell
    for s, e in mine:
        cell[int(recording[s]), int(vehicle[s]) - 1] = np.stack(
            [frame[s:e].astype(np.float32), x_ft[s:e], y_ft[s:e]]
        )  # (3, T) [frame; x; y], feet
    return cell
