"""CS-LSTM's ``TrainSet.mat`` / ``ValSet.mat`` / ``TestSet.mat``, both ways (DESIGN, "The package").

The layout is the one ``preprocess_data.m`` of CS-LSTM (Deo & Trivedi 2018, nachiket92/conv-social-pooling)
saves with ``save('TrainSet', 'traj', 'tracks')``: MATLAB's default ``-v7``, which is the MAT 5 on-disk
format with compressed variables. ``scipy.io.savemat(format="5", do_compression=True)`` writes that same
format, and ``scipy.io.loadmat`` (what CS-LSTM's Python loader uses) reads it; MATLAB ``-v7.3`` files are
HDF5 and are not read here.

``traj``: (N, 47) single, one row per kept sample, in feet and 10 Hz frames:

- 1 dataset id (1-based), 2 vehicle id, 3 frame, 4 local x (lateral, NGSIM ``Local_X``), 5 local y
  (longitudinal, ``Local_Y``), 6 lane (US-101 lanes 6 and above, i.e. auxiliary lane and ramps, merged into 6);
- 7 lateral manoeuvre: 1 keep, 2 left, 3 right. With the vehicle's rows numbered 1..n and ``ub = min(n, i + 40)``,
  ``lb = max(1, i - 40)``: 3 if ``lane(ub) > lane(i)`` or ``lane(i) > lane(lb)``, else 2 if either inequality
  holds the other way, else 1 (NGSIM lanes count from the left, so a larger lane id is to the right);
- 8 longitudinal manoeuvre: 1 normal, 2 braking. With ``ub = min(n, i + 50)``, ``lb = max(1, i - 30)``:
  1 if ``ub == i`` or ``lb == i``, else 2 when ``vFut / vHist < 0.8`` for the mean speeds per row
  ``vHist = (y(i) - y(lb)) / (i - lb)``, ``vFut = (y(ub) - y(i)) / (ub - i)``;
- 9..47 the 13 x 3 grid: neighbour vehicle ids (0 empty) of the same dataset and frame, any partition,
  with ``dy`` their local y minus the sample's and ``|dy| < 90`` ft: left lane (``lane - 1``) cells 1..13,
  own lane cells 14..26 (``dy != 0``, which leaves out the vehicle itself), right lane (``lane + 1``) cells
  27..39, cell = base + round((dy + 90) / 15) with base 1, 14, 27 and MATLAB's round (half away from
  zero). When two vehicles fall in one cell, the later row of the raw file wins; rows are in
  (vehicle, frame) order, so that is the larger vehicle id.

All of this arithmetic is single precision in ``preprocess_data.m``; it is done in float32 here too, so
that the labels and cells are the ones the MATLAB script gives for the same positions.

``tracks``: cell array indexed ``{dataset id, vehicle id}`` holding each vehicle of the file's partition as a
3 x T single array ``[frame; x; y]`` (feet), all its rows; empty cells are ``[]``. Its size is (largest
dataset id, largest vehicle id) of the partition, as MATLAB grows it.

A sample is kept when the 31st frame of its track is at most its frame and the track's last frame is
above ``frame + 1`` (the script's ``tracks{..}(1,31) <= t && tracks{..}(1,end) > t+1``: 30 earlier rows
and, with contiguous frames, at least two later ones).

Reading (``ded prepare TrainSet.mat ValSet.mat TestSet.mat``): the vehicles' rows come from ``tracks``
(feet -> metres), their partition from the file name, and one recording per dataset id
(``cslstm-dataset<id>``). Lanes come from ``traj``; rows that are not samples themselves (the first 3 s
of every track, its last frame) take the lane implied by any sample's grid in which they appear (a
left-lane cell means the sample's lane - 1, and so on), and stay unknown (-1) otherwise.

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
from ded.data.readers import Recording
from ded.errors import DedError, InputFileError
from ded.io import atomic_path
from ded.units import FEET_TO_METRES

FILE_NAMES = ("TrainSet.mat", "ValSet.mat", "TestSet.mat")  # partition codes 0 train, 1 val, 2 test
MAT_SPLIT_RULE = "mat-files"  # recorded in the cache: the partition came from the file names
TRAJ_COLUMNS = 47
GRID_ROWS = 13  # cells along the road per lane
GRID_CELLS = 3 * GRID_ROWS
GRID_HALF_LENGTH_FT = np.float32(90.0)
CELL_LENGTH_FT = np.float32(15.0)
GRID_BASE = {-1: 1, 0: 14, 1: 27}  # lane offset (left, own, right) -> first (1-based) cell
LATERAL_WINDOW = 40  # rows (4 s) before and after, lateral manoeuvre
HISTORY_WINDOW, FUTURE_WINDOW = 30, 50  # rows (3 s, 5 s), longitudinal manoeuvre
BRAKING_RATIO = 0.8
EARLIER_ROWS = 30  # a kept sample has its track's 31st frame at or before it
LANE_WIDTH_FT = 12.0  # only for vehicles without any known lane
US101_MERGED_LANE = 6
_MAX_EXACT_SINGLE = 2**24  # integers a single-precision traj holds exactly
_KEY_BITS = 21  # vehicle id and frame each below 2**21 in the (dataset, vehicle, frame) key


def mat_partition(path: str | Path) -> int:
    """Partition code (0 train, 1 val, 2 test) of a CS-LSTM .mat file, from its name."""
    path = Path(path)
    names = {name.lower(): code for code, name in enumerate(FILE_NAMES)}
    code = names.get(path.name.lower())
    if code is None:
        raise InputFileError(
            f"{path}: a CS-LSTM .mat file must be named {', '.join(FILE_NAMES)} (its name gives the "
            "partition: train, val, test); rename it to one of those."
        )
    return code


def read_cslstm_mat(paths: list[str | Path]) -> list[Recording]:
    """Read CS-LSTM ``TrainSet.mat`` / ``ValSet.mat`` / ``TestSet.mat`` into one Recording per dataset id.

    Any non-empty subset of the three files may be given; each Recording carries the per-row
    ``partition`` its file gives. Coordinates in metres.

    Raises:
        InputFileError: naming the file and what was expected, for a wrong name, a file that is not
            MAT 5, a missing ``traj`` / ``tracks``, a wrong shape, or rows that contradict each other.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise DedError(f"no .mat files given; expected {', '.join(FILE_NAMES)}.")
    seen: dict[int, Path] = {}
    for path in paths:
        code = mat_partition(path)
        if code in seen:
            raise InputFileError(f"{path} and {seen[code]}: both are {FILE_NAMES[code]}; give each file once.")
        seen[code] = path

    parts = []  # per file: rows of its tracks, and its traj
    for path in paths:
        traj, tracks = _load(path)
        parts.append((path, mat_partition(path), traj, _track_rows(path, tracks)))

    dataset = np.concatenate([rows[0] for *_, rows in parts])
    vehicle = np.concatenate([rows[1] for *_, rows in parts])
    frame = np.concatenate([rows[2] for *_, rows in parts])
    x_ft = np.concatenate([rows[3] for *_, rows in parts])
    y_ft = np.concatenate([rows[4] for *_, rows in parts])
    file_index = np.concatenate([np.full(len(rows[0]), i) for i, (*_, rows) in enumerate(parts)])
    partition = np.array([code for _, code, _, _ in parts], dtype=np.int8)[file_index]
    order = np.lexsort((frame, vehicle, dataset))
    dataset, vehicle, frame, x_ft, y_ft = dataset[order], vehicle[order], frame[order], x_ft[order], y_ft[order]
    file_index, partition = file_index[order], partition[order]

    same_vehicle = (dataset[1:] == dataset[:-1]) & (vehicle[1:] == vehicle[:-1])
    twice = np.flatnonzero(same_vehicle & (file_index[1:] != file_index[:-1]))
    if len(twice):
        i = twice[0]
        raise InputFileError(
            f"{parts[file_index[i]][0]} and {parts[file_index[i + 1]][0]}: vehicle {vehicle[i]} of dataset "
            f"{dataset[i]} has a track in both; a vehicle belongs to one partition."
        )
    duplicated = np.flatnonzero(same_vehicle & (frame[1:] == frame[:-1]))
    if len(duplicated):
        i = duplicated[0]
        raise InputFileError(
            f"{parts[file_index[i]][0]}: the track of vehicle {vehicle[i]} of dataset {dataset[i]} holds frame "
            f"{frame[i]} twice; expected one column per frame."
        )

    key = _row_key(dataset, vehicle, frame)  # sorted, unique
    lane = np.full(len(key), -1, dtype=np.int64)
    from_grid = []  # (row, lane) implied by the grids, used only where the row is not a sample
    for path, code, traj, _ in parts:
        if len(traj) == 0:
            continue
        ids = traj[:, :3].astype(np.int64)
        row = np.searchsorted(key, _row_key(ids[:, 0], ids[:, 1], ids[:, 2]))
        row = np.minimum(row, len(key) - 1)
        found = (key[row] == _row_key(ids[:, 0], ids[:, 1], ids[:, 2])) & (partition[row] == code)
        if not found.all():
            bad = int(np.flatnonzero(~found)[0])
            raise InputFileError(
                f"{path}: traj row {bad + 1} (dataset {ids[bad, 0]}, vehicle {ids[bad, 1]}, frame {ids[bad, 2]}) "
                "has no column in that vehicle's track in tracks; expected every sample to be in its track."
            )
        sample_lane = traj[:, 5].astype(np.int64)
        lane[row] = sample_lane
        grid = traj[:, 8:].astype(np.int64)  # (N, 39) neighbour ids, 0 empty
        sample, cell = np.nonzero(grid)
        neighbour_key = _row_key(ids[sample, 0], grid[sample, cell], ids[sample, 2])
        at = np.minimum(np.searchsorted(key, neighbour_key), len(key) - 1)
        known = key[at] == neighbour_key  # a neighbour of a file not given is skipped
        offset = cell // GRID_ROWS - 1  # 0..12 left, 13..25 own, 26..38 right
        from_grid.append((at[known], (sample_lane[sample] + offset)[known]))
    for at, implied in from_grid:
        unknown = lane[at] < 0
        lane[at[unknown]] = implied[unknown]

    recordings = []
    for dataset_id in np.unique(dataset):
        rows = np.flatnonzero(dataset == dataset_id)
        recordings.append(
            Recording(
                name=f"cslstm-dataset{dataset_id}",
                source=parts[int(file_index[rows].min())][0],
                location=None,
                time_offset_ms=None,
                vehicle_id=vehicle[rows],
                frame=frame[rows],
                x_m=x_ft[rows].astype(np.float64) * FEET_TO_METRES,
                y_m=y_ft[rows].astype(np.float64) * FEET_TO_METRES,
                lane_id=lane[rows],
                partition=partition[rows],
            )
        )
    return recordings


def _row_key(dataset: np.ndarray, vehicle: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """One int64 per (dataset, vehicle, frame), ordered like the triple (ids below 2**21 are checked on read)."""
    return (dataset.astype(np.int64) << (2 * _KEY_BITS)) | (vehicle.astype(np.int64) << _KEY_BITS) | frame.astype(np.int64)


def _load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``traj`` (N, 47) as stored (single) and ``tracks`` (D, V) object array of one file, checked."""
    import scipy.io

    expected = "a CS-LSTM .mat file (MAT 5 / MATLAB -v7, as saved by preprocess_data.m) with variables traj and tracks"
    if not path.is_file():
        raise InputFileError(f"{path}: no such file." if not path.exists() else f"{path}: is not a file.")
    try:
        content = scipy.io.loadmat(path, variable_names=["traj", "tracks"])
    except NotImplementedError:  # scipy's answer to MATLAB -v7.3 (HDF5) files
        raise InputFileError(f"{path}: is a MATLAB -v7.3 (HDF5) file; re-save it in MATLAB with save(..., '-v7').") from None
    except Exception as error:  # noqa: BLE001 - scipy raises ValueError, TypeError, zlib.error, ... on bad bytes
        raise InputFileError(f"{path}: cannot be read as a .mat file ({type(error).__name__}: {error}); expected {expected}.") from None
    for name in ("traj", "tracks"):
        if name not in content:
            found = ", ".join(k for k in content if not k.startswith("__")) or "none"
            raise InputFileError(f"{path}: has no variable {name!r} (variables found: {found}); expected {expected}.")
    traj, tracks = content["traj"], content["tracks"]
    if traj.dtype == object or not np.issubdtype(traj.dtype, np.number):
        raise InputFileError(f"{path}: traj is a {traj.dtype} array; expected a numeric N x {TRAJ_COLUMNS} array.")
    if traj.size == 0:
        traj = np.zeros((0, TRAJ_COLUMNS))
    if traj.ndim != 2 or traj.shape[1] != TRAJ_COLUMNS:
        raise InputFileError(
            f"{path}: traj is {' x '.join(map(str, traj.shape))}; expected N x {TRAJ_COLUMNS} (dataset, vehicle, "
            "frame, x, y, lane, lateral and longitudinal manoeuvre, 39 grid cells)."
        )
    if not np.isfinite(traj).all():
        bad = int(np.flatnonzero(~np.isfinite(traj).all(axis=1))[0])
        raise InputFileError(f"{path}: traj row {bad + 1} holds a non-finite value; expected finite numbers.")
    wrong = np.zeros(len(traj), dtype=bool)
    for columns in (slice(0, 3), slice(5, 6), slice(8, TRAJ_COLUMNS)):  # ids, frame, lane, grid; views
        values = traj[:, columns]
        wrong |= (values != np.round(values)).any(axis=1)
    wrong |= (traj[:, :2] < 1).any(axis=1) | (traj[:, 2] < 0) | (traj[:, 8:] < 0).any(axis=1)
    wrong |= (traj[:, :3] >= 2**_KEY_BITS).any(axis=1) | (traj[:, 8:] >= 2**_KEY_BITS).any(axis=1)
    if wrong.any():
        bad = int(np.flatnonzero(wrong)[0])
        raise InputFileError(
            f"{path}: traj row {bad + 1} holds a dataset, vehicle, frame, lane or neighbour id that is not a "
            f"whole number in 1 .. {2**_KEY_BITS - 1} (frames from 0, grid cells 0 when empty); expected ids."
        )
    if tracks.size == 0:
        tracks = np.empty((0, 0), dtype=object)
    if tracks.dtype != object or tracks.ndim != 2:
        raise InputFileError(
            f"{path}: tracks is a {tracks.dtype} array; expected a cell array indexed {{dataset id, vehicle id}} "
            "of 3 x T [frame; x; y] arrays."
        )
    return traj, tracks


def _track_rows(path: Path, tracks: np.ndarray) -> tuple[np.ndarray, ...]:
    """(dataset, vehicle, frame, x_ft, y_ft) of every column of every track of one file."""
    columns: list[tuple[np.ndarray, ...]] = []
    for (d, v), track in np.ndenumerate(tracks):
        track = np.asarray(track)
        if track.size == 0:
            continue
        where = f"{path}: tracks{{{d + 1}, {v + 1}}}"
        if track.dtype == object or not np.issubdtype(track.dtype, np.number) or track.ndim != 2 or track.shape[0] != 3:
            raise InputFileError(f"{where} is a {' x '.join(map(str, track.shape))} {track.dtype} array; expected 3 x T [frame; x; y].")
        track = track.astype(np.float64)
        if not np.isfinite(track).all() or (track[0] != np.round(track[0])).any():
            raise InputFileError(f"{where} holds a non-finite value or a frame that is not a whole number.")
        if v + 1 >= 2**_KEY_BITS or track[0].max() >= 2**_KEY_BITS or track[0].min() < 0:
            raise InputFileError(f"{where}: vehicle ids and frames must lie in 0 .. {2**_KEY_BITS - 1}.")
        n = track.shape[1]
        columns.append((np.full(n, d + 1), np.full(n, v + 1), track[0].astype(np.int64), track[1], track[2]))
    if not columns:
        empty_int, empty = np.zeros(0, dtype=np.int64), np.zeros(0)
        return empty_int, empty_int, empty_int, empty, empty
    return tuple(np.concatenate([c[i] for c in columns]) for i in range(5))


# --- writing -----------------------------------------------------------------------------------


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
    x_ft = (positions_m[:, 0] / FEET_TO_METRES).astype(np.float32)
    y_ft = (positions_m[:, 1] / FEET_TO_METRES).astype(np.float32)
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
