"""`ded convert`: classic NGSIM `.txt` files -> one csv in the public export's 25-column layout.

The public NGSIM export (data.transportation.gov) is one csv of every site: the classic 18 columns,
six more that only the arterial sites fill (O_Zone, D_Zone, Int_ID, Section_ID, Direction,
Movement; empty here) and ``Location`` (``us-101``, ``i-80``, ``lankershim``, ``peachtree``). The
converter writes that layout from classic files, each file's rows under the location given for it,
so that the modern reader, its chunking and its location filter can be exercised at full size
(``benchmarks/full_size.py``). Values are written as read (no unit change, no rounding).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv

from ded.data.ranges import (
    Where,
    check_frames,
    check_global_time,
    check_ids,
    check_lanes,
    check_positions,
)
from ded.data.readers.ngsim import (
    CLASSIC_COLUMNS,
    REQUIRED,
    InputFileError,
    _locate_bad_line,
    _sniff,
)
from ded.data.readers.text_checks import line_of
from ded.io import atomic_path
from ded.units import FEET_TO_METRES

EXPORT_SPELLING = {"v_Length": "v_length"}  # the public export's header spells these so
ARTERIAL_COLUMNS = ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement")
_EXPORT_CLASSIC = tuple(EXPORT_SPELLING.get(name, name) for name in CLASSIC_COLUMNS)
MODERN_COLUMNS = (*_EXPORT_CLASSIC[:14], *ARTERIAL_COLUMNS, *_EXPORT_CLASSIC[14:], "Location")  # 25
INTEGER_COLUMNS = {"Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "v_Class", "Lane_ID", "Preceding",
                   "Following"}
CHUNK_ROWS = 1_000_000


def to_modern_csv(files: list[Path], out: Path, locations: list[str]) -> int:
    """Write ``files`` (classic text) into one modern csv at ``out``; ``locations``: one name for every
    file, or one per file. Returns the rows written; ``out`` appears only when complete."""
    files = [Path(f) for f in files]
    if len(locations) not in (1, len(files)):
        raise InputFileError(f"--location: give one name, or one per file ({len(files)}); got {len(locations)}.")
    names = [name.strip().lower() for name in (locations * len(files) if len(locations) == 1 else locations)]
    if any(not name or "," in name for name in names):
        raise InputFileError(f"--location {locations!r}: names must be non-empty and hold no comma.")
    schema = pa.schema([(c, pa.int64() if c in INTEGER_COLUMNS else pa.string() if c in (*ARTERIAL_COLUMNS, "Location")
                         else pa.float64()) for c in MODERN_COLUMNS])
    rows = 0
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as temporary:
        options = pacsv.WriteOptions(include_header=False, quoting_style="none")
        temporary.write_text(",".join(MODERN_COLUMNS) + "\n")
        with temporary.open("ab") as handle, pacsv.CSVWriter(handle, schema, write_options=options) as writer:
            for path, location in zip(files, names, strict=True):
                rows += _convert_one(path, location, schema, writer)
    return rows


def _check_ranges(path: Path, chunk: pd.DataFrame, rows_before: int) -> None:
    """The ranges ``ded prepare`` reads (``ded.data.ranges``): convert writes nothing its reader would refuse."""
    where = Where(path, lambda row: line_of(path, rows_before + row, 1))
    check_ids(chunk["Vehicle_ID"].to_numpy(), where, "Vehicle_ID")
    check_frames(chunk["Frame_ID"].to_numpy(), where, "Frame_ID")
    for name in ("Local_X", "Local_Y"):
        check_positions(chunk[name].to_numpy(), where, name, scale=FEET_TO_METRES)
    check_lanes(chunk["Lane_ID"].to_numpy(), where, "Lane_ID")
    check_global_time(chunk["Global_Time"].to_numpy(), where, "Global_Time")


def _convert_one(path: Path, location: str, schema: pa.Schema, writer: pacsv.CSVWriter) -> int:
    if not path.is_file():
        raise InputFileError(f"{path}: no such file.")
    _, header_present = _sniff(path)
    if header_present:
        raise InputFileError(f"{path}: has a header, so it is a csv already; `ded convert` reads classic NGSIM .txt.")
    required = {name: CLASSIC_COLUMNS.index(name) for name in REQUIRED}
    rows = 0
    try:
        for chunk in pd.read_csv(path, sep=r"\s+", header=None, engine="c", chunksize=CHUNK_ROWS, dtype=np.float64):
            if chunk.shape[1] != len(CLASSIC_COLUMNS) or chunk.iloc[:, -1].isna().any():
                raise _locate_bad_line(path, ValueError("ragged rows"), header=False, columns=required)
            chunk.columns = list(_EXPORT_CLASSIC)
            _check_ranges(path, chunk, rows)
            n = len(chunk)
            arrays = []
            for column in MODERN_COLUMNS:
                if column in ARTERIAL_COLUMNS:
                    arrays.append(pa.nulls(n, pa.string()))
                elif column == "Location":
                    arrays.append(pa.array(np.full(n, location, dtype=object), pa.string()))
                else:
                    values = chunk[column].to_numpy()
                    if column in INTEGER_COLUMNS:
                        if not np.all(np.isfinite(values) & (values == np.round(values))):
                            row = rows + int(np.flatnonzero(~(np.isfinite(values) & (values == np.round(values))))[0])
                            raise InputFileError(f"{path}, data row {row + 1}: column {column} holds "
                                                 f"{values[row - rows]!r}; expected an integer.")
                        values = values.astype(np.int64)
                    arrays.append(pa.array(values))
            writer.write_table(pa.Table.from_arrays(arrays, schema=schema))
            rows += n
    except (ValueError, pd.errors.ParserError) as error:
        raise _locate_bad_line(path, error, header=False, columns=required) from None
    if rows == 0:
        raise InputFileError(f"{path}: holds no data rows.")
    return rows
