"""The reader of the two NGSIM layouts: classic whitespace `.txt` and modern `.csv` (PROTOCOL section 1).

Both are parsed by pandas' C engine (vectorised: a 1.2 M-row recording takes about a second).
Only when something is wrong does a slow line-by-line scan run, to name the line at fault.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pandas as pd

from ded.data.ranges import (
    Where,
    check_frames,
    check_global_time,
    check_ids,
    check_lanes,
    check_positions,
)
from ded.data.readers.recording import Recording
from ded.data.readers.text_checks import check_field_counts, line_of
from ded.errors import InputFileError
from ded.io import release_memory
from ded.units import FEET_TO_METRES

# Classic layout: 18 columns by position, no header.
CLASSIC_COLUMNS = (
    "Vehicle_ID Frame_ID Total_Frames Global_Time Local_X Local_Y Global_X Global_Y v_Length "
    "v_Width v_Class v_Vel v_Acc Lane_ID Preceding Following Space_Headway Time_Headway"
).split()
REQUIRED = ("Vehicle_ID", "Frame_ID", "Local_X", "Local_Y")
DIMENSIONS = ("v_Length", "v_Width", "v_Class")  # optional: the vehicle's footprint (feet) and class (1 motorcycle, 2 auto, 3 truck)
OPTIONAL = ("Global_Time", "Lane_ID", "Location", *DIMENSIONS)
NUMERIC = ("Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "Global_Time", "Lane_ID", *DIMENSIONS)
BENCHMARK_LOCATIONS = ("us-101", "i-80")


def read_ngsim(path: str | Path, locations: tuple[str, ...] | None = None) -> list[Recording]:
    """Read one NGSIM file (classic `.txt` or modern `.csv`) into its recordings.

    Args:
        path: the file.
        locations: keep only recordings whose ``Location`` is one of these (lower case);
            None keeps every recording.

    Raises:
        InputFileError: naming the file and the line or column when the file is not valid NGSIM.
    """
    path = Path(path)
    if not path.exists():
        raise InputFileError(f"{path}: no such file.")
    if path.is_dir():
        raise InputFileError(f"{path}: is a folder; expected an NGSIM .txt or .csv file.")
    first_line, header_present = _sniff(path)
    if header_present:
        frame, line_offset = _read_modern(path, first_line, locations), 2
    else:
        frame, line_offset = _read_classic(path, first_line), 1
    release_memory()  # the parser's freed buffers (a third of a GB at NGSIM's size) back to the OS
    if len(frame) == 0:
        if frame.attrs.get("rows_read", 0) > 0:
            return []  # rows, but none at ``locations``
        raise InputFileError(f"{path}: holds a header but no data rows.")
    _check_values(path, frame, line_offset)
    recordings = _split_recordings(path, frame, line_offset)
    if locations is not None:
        # a file without a Location column is taken as it is; an empty Location cell is not a location
        recordings = [r for r in recordings if (r.location is None and not r.has_location_column)
                      or r.location in locations]
    return recordings


def _sniff(path: Path) -> tuple[str, bool]:
    """The first non-blank line and whether it is a header; rejects empty and binary files."""
    with path.open("rb") as handle:
        head = handle.read(65536)
    if not head.strip():
        raise InputFileError(f"{path}: the file is empty; expected NGSIM trajectory rows.")
    if b"\x00" in head:
        raise InputFileError(
            f"{path}: looks like a binary file (it contains NUL bytes); expected NGSIM text "
            "(classic whitespace-separated .txt or modern .csv with a header)."
        )
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as error:
        whole_file = len(head) < 65536
        if error.start < len(head) - 4 or whole_file:  # not just a multi-byte character cut at the buffer end
            raise InputFileError(
                f"{path}: is not text (byte {error.start} is not UTF-8); expected an NGSIM file."
            ) from None
        text = head[: error.start].decode("utf-8")
    first_line = next((line for line in text.splitlines() if line.strip()), "").lstrip("\ufeff")  # Excel's BOM
    if not first_line.strip():
        raise InputFileError(f"{path}: holds no text line; expected NGSIM trajectory rows.")
    return first_line, "vehicle_id" in first_line.lower()


def _read_classic(path: Path, first_line: str) -> pd.DataFrame:
    """The classic layout: columns by position, feet."""
    n_fields = len(first_line.split())
    needed = {name: CLASSIC_COLUMNS.index(name) for name in REQUIRED + ("Global_Time", "Lane_ID", *DIMENSIONS)}
    for name in REQUIRED:
        if needed[name] >= n_fields:
            raise InputFileError(
                f"{path}: line 1 has {n_fields} columns, so the required column {name} "
                f"(column {needed[name] + 1} of the classic 18-column layout) is missing."
            )
    usecols = {name: i for name, i in needed.items() if i < n_fields}
    lines = check_field_counts(path, n_fields, separator=r"\s+")  # usecols would not see a ragged row
    ordered = sorted(usecols.items(), key=lambda item: item[1])
    try:
        frame = pd.read_csv(
            path, sep=r"\s+", header=None, usecols=[i for _, i in ordered], dtype=np.float64, engine="c",
        )
    except (ValueError, pd.errors.ParserError) as error:
        raise _locate_bad_line(path, error, header=False, columns=usecols) from None
    if len(frame) != lines:  # the parse split a line the count did not (a quote, a stray byte)
        raise _locate_bad_line(path, ValueError(f"{len(frame)} rows parsed from {lines} lines"), header=False,
                               columns=usecols)
    frame.columns = [name for name, _ in ordered]  # usecols keeps the file's order, as ``ordered`` is
    return frame


CSV_CHUNK_ROWS = 1_000_000  # the modern csv is read this many rows at a time


def _read_modern(path: Path, first_line: str, locations: tuple[str, ...] | None = None) -> pd.DataFrame:
    """The modern layout: columns by (case-insensitive) name, empty cells unknown.

    Read ``CSV_CHUNK_ROWS`` rows at a time; with ``locations``, each chunk keeps only the rows of those
    locations (an empty Location cell is none), so that the rows of other sites (the full export's
    Lankershim and Peachtree) never accumulate. The frame's index is each row's position among the
    file's data rows, for error messages.
    """
    separator = "," if "," in first_line else r"\s+"
    names = [name.strip() for name in (first_line.split(",") if separator == "," else first_line.split())]
    by_lower = {name.lower(): name for name in names}
    for name in REQUIRED:
        if name.lower() not in by_lower:
            raise InputFileError(
                f"{path}: the header has no {name} column; the required columns are "
                f"{', '.join(REQUIRED)} (found: {', '.join(names)})."
            )
    wanted = {name: by_lower[name.lower()] for name in REQUIRED + OPTIONAL if name.lower() in by_lower}
    if separator == ",":
        check_field_counts(path, len(names), separator=",")
    dtypes = {wanted[name]: (np.float32 if name in DIMENSIONS else np.float64) for name in NUMERIC if name in wanted}
    if "Location" in wanted:
        dtypes[wanted["Location"]] = "category"  # a handful of values over millions of rows
    location = wanted.get("Location")
    columns: dict[str, list] = {source: [] for source in wanted.values()}  # each chunk's kept values
    rows, rows_read = [], 0  # each kept row's place among the file's data rows, for error messages
    try:
        for chunk in pd.read_csv(
            path, sep=separator, usecols=list(wanted.values()), dtype=dtypes, engine="c",
            skipinitialspace=True, encoding="utf-8-sig", chunksize=CSV_CHUNK_ROWS,
        ):
            rows_read += len(chunk)
            if locations is not None and location is not None:
                column = chunk[location]
                kept = [c for c in column.cat.categories if str(c).strip().lower() in locations]
                chunk = chunk[column.isin(kept)]
            # copied out column by column, so that the chunk's block is freed now and the file's
            # columns are never held twice (chunks and a concatenated frame) at once
            for source, values in columns.items():
                values.append(chunk[source].array if source == location else chunk[source].to_numpy(copy=True))
            rows.append(chunk.index.to_numpy(copy=True))
            del chunk
    except (ValueError, pd.errors.ParserError) as error:
        raise _locate_bad_line(path, error, header=True, columns=None, separator=separator,
                               names=names, wanted=wanted) from None
    data = {}
    for name, source in wanted.items():  # one column at a time: its chunks are freed as it is joined
        parts = columns.pop(source)
        if source == location:  # each chunk has its own categories
            data[name] = pd.api.types.union_categoricals(parts) if parts else pd.Categorical([])
        else:
            data[name] = np.concatenate(parts) if parts else np.zeros(0, dtype=np.float64)
        del parts
    index = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    frame = pd.DataFrame(data, index=index, copy=False)  # the arrays themselves, not copies
    frame.attrs["rows_read"] = rows_read  # before the location filter
    return frame


def _locate_bad_line(
    path: Path,
    error: Exception,
    header: bool,
    columns: dict[str, int] | None,
    separator: str = r"\s+",
    names: list[str] | None = None,
    wanted: dict[str, str] | None = None,
) -> InputFileError:
    """Slow path, run only on failure: scan the file to name the first line that does not parse."""
    if names is not None and wanted is not None:
        columns = {name: names.index(source) for name, source in wanted.items() if name != "Location"}
    assert columns is not None
    n_expected = None
    with path.open("r", encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, start=1):
            if header and number == 1:
                n_expected = len(names or [])
                continue
            if not line.strip():
                continue
            fields = line.rstrip("\r\n").split(",") if separator == "," else line.split()
            if n_expected is None:
                n_expected = len(fields)
            if separator == "," and len(fields) != n_expected:
                return InputFileError(
                    f"{path}, line {number}: expected {n_expected} comma-separated fields, found "
                    f"{len(fields)}."
                )
            for name, index in columns.items():
                value = fields[index].strip() if index < len(fields) else ""
                if value == "" and name not in REQUIRED:
                    continue
                try:
                    float(value)
                except ValueError:
                    shown = value if value else "nothing"
                    return InputFileError(
                        f"{path}, line {number}: column {name} holds {shown!r}; expected a number."
                    )
            if separator != "," and len(fields) != n_expected:
                return InputFileError(
                    f"{path}, line {number}: expected {n_expected} whitespace-separated fields "
                    f"(as on the first line), found {len(fields)}."
                )
    return InputFileError(f"{path}: could not be parsed as NGSIM ({error}).")


def _check_values(path: Path, frame: pd.DataFrame, line_offset: int) -> None:
    """Required values present and finite, ids integral; every quantity within its range (``ded.data.ranges``)."""
    for name in REQUIRED:
        values = frame[name].to_numpy()
        bad = ~np.isfinite(values)
        if name in ("Vehicle_ID", "Frame_ID"):
            bad |= np.isfinite(values) & (values != np.round(values))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            shown = "an empty value" if np.isnan(values[row]) else repr(values[row])
            line = line_of(path, int(frame.index[row]), line_offset)  # the index: the row's place in the file
            kind = "a finite number" if name in ("Local_X", "Local_Y") else "an integer"
            raise InputFileError(
                f"{path}, line {line}: column {name} holds {shown}; "
                f"expected {kind} ({int(bad.sum())} such rows in the file)."
            )
    where = Where(path, lambda row: line_of(path, int(frame.index[row]), line_offset))
    check_ids(frame["Vehicle_ID"].to_numpy(), where, "Vehicle_ID")
    check_frames(frame["Frame_ID"].to_numpy(), where, "Frame_ID")
    for name in ("Local_X", "Local_Y"):
        check_positions(frame[name].to_numpy(), where, name, scale=FEET_TO_METRES)
    if "Lane_ID" in frame:
        check_lanes(frame["Lane_ID"].to_numpy(), where, "Lane_ID")
    if "Global_Time" in frame:
        check_global_time(frame["Global_Time"].to_numpy(), where, "Global_Time")


def _split_recordings(path: Path, frame: pd.DataFrame, line_offset: int) -> list[Recording]:
    """Split by Location, then by Global_Time - 100 * Frame_ID; sort; reject duplicated rows."""
    n = len(frame)
    vehicle = frame["Vehicle_ID"].to_numpy().astype(np.int64)
    frame_id = frame["Frame_ID"].to_numpy().astype(np.int64)
    has_location = "Location" in frame
    if has_location:  # clean the few distinct values, not every row; rows keep small integer codes
        column = frame["Location"]
        if isinstance(column.dtype, pd.CategoricalDtype):  # as the modern reader reads it
            codes, uniques = column.cat.codes.to_numpy(), column.cat.categories
        else:
            codes, uniques = pd.factorize(column)
        cleaned = [str(u).strip().lower() for u in uniques] + [""]  # code -1 (empty cell) -> ""
        name_codes, location_names = pd.factorize(np.array(cleaned, dtype=object))
        location_codes = name_codes.astype(np.int32)[codes]  # codes[-1] picks the "" appended last
        del codes, column
    else:
        location_codes, location_names = np.zeros(n, dtype=np.int32), np.array([""], dtype=object)
    if "Global_Time" in frame:
        global_time = frame["Global_Time"].to_numpy()
        offset = np.where(np.isfinite(global_time), global_time - 100.0 * frame_id, np.nan)
    else:
        offset = np.full(n, np.nan)

    groups: list[tuple[str, float, np.ndarray]] = []
    for code, name in enumerate(location_names):
        rows = np.flatnonzero(location_codes == code)
        if not len(rows):  # a cleaned name no row has (the empty cell's, when no cell is empty)
            continue
        known = np.isfinite(offset[rows])
        offsets = np.unique(offset[rows][known])
        if len(offsets) > 1 and not known.all():
            raise InputFileError(
                f"{path}: location {name or '(none)'!r} holds {len(offsets)} recordings (by "
                f"Global_Time - 100 * Frame_ID) and {int((~known).sum())} rows with an empty "
                "Global_Time that cannot be assigned to one of them."
            )
        if len(offsets) <= 1:
            groups.append((name, offsets[0] if len(offsets) else np.nan, rows))
        else:
            codes = np.searchsorted(offsets, offset[rows])
            groups.extend((name, offsets[i], rows[codes == i]) for i in range(len(offsets)))

    lane = frame["Lane_ID"].to_numpy() if "Lane_ID" in frame else np.full(n, np.nan)
    x_ft, y_ft = frame["Local_X"].to_numpy(), frame["Local_Y"].to_numpy()  # converted per recording below
    dimension = {name: frame[name].to_numpy() if name in frame else None for name in DIMENSIONS}  # feet; class as is

    def dimension_rows(name: str, order: np.ndarray, scale: float) -> np.ndarray | None:
        values = dimension[name]
        return None if values is None else values[order].astype(np.float64) * scale
    recordings = []
    for name, rec_offset, rows in groups:
        v, f = vehicle[rows], frame_id[rows]
        if len(rows) > 1 and not np.all((v[1:] > v[:-1]) | ((v[1:] == v[:-1]) & (f[1:] > f[:-1]))):
            within = np.lexsort((f, v))  # NGSIM's files come sorted by (vehicle, frame): rarely needed
            order, v, f = rows[within], v[within], f[within]
            del within
        else:
            order = rows
        duplicated = np.flatnonzero((v[1:] == v[:-1]) & (f[1:] == f[:-1]))
        if len(duplicated):
            first, second = sorted(int(frame.index[order[duplicated[0] + i]]) for i in (0, 1))
            raise InputFileError(
                f"{path}, lines {line_of(path, first, line_offset)} and "
                f"{line_of(path, second, line_offset)}: vehicle {v[duplicated[0]]} appears twice "
                f"at frame {f[duplicated[0]]} ({len(duplicated)} duplicated (Vehicle_ID, Frame_ID) "
                "pairs in this recording); each vehicle may have one row per frame."
            )
        lanes = lane[order]
        recordings.append(
            Recording(
                name=path.stem,
                source=path,
                location=name or None,
                time_offset_ms=None if np.isnan(rec_offset) else int(rec_offset),
                vehicle_id=v,
                frame=f,
                x_m=x_ft[order] * FEET_TO_METRES,
                y_m=y_ft[order] * FEET_TO_METRES,
                lane_id=np.where(np.isfinite(lanes), lanes, -1).astype(np.int64),
                has_location_column=has_location,
                length_m=dimension_rows("v_Length", order, FEET_TO_METRES),
                width_m=dimension_rows("v_Width", order, FEET_TO_METRES),
                vehicle_class=dimension_rows("v_Class", order, 1.0),
            )
        )
    if len(recordings) > 1:
        for recording in recordings:
            recording.name = f"{path.stem}:{_recording_label(recording)}"
    return recordings


def _recording_label(recording: Recording) -> str:
    """``<location>-<UTC start time>`` for a recording of a multi-recording csv."""
    location = recording.location or "unknown"
    if recording.time_offset_ms is None:
        return location
    start_ms = recording.time_offset_ms + 100 * int(recording.frame.min())
    start = dt.datetime.fromtimestamp(start_ms / 1000, tz=dt.timezone.utc)
    return f"{location}-{start:%Y%m%dT%H%M%S}Z"
