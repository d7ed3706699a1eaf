"""Named numeric columns of a headed csv (highD's files, the generic tracks csv), parsed by pyarrow's
multi-threaded C++ reader; only when something is wrong does a slow scan run, to name the line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from ded.data.readers.text_checks import line_of
from ded.errors import InputFileError

BLOCK_BYTES = 1 << 24  # pyarrow parses blocks of this size in parallel


def header_of(path: Path, expected: str) -> list[str]:
    """The column names of ``path``'s first line; refuses a missing, empty or binary file."""
    if not path.exists():
        raise InputFileError(f"{path}: no such file; expected {expected}.")
    if path.is_dir():
        raise InputFileError(f"{path}: is a folder; expected {expected}.")
    with path.open("rb") as handle:
        head = handle.read(65536)
    if not head.strip():
        raise InputFileError(f"{path}: the file is empty; expected {expected}.")
    if b"\x00" in head:
        raise InputFileError(f"{path}: looks like a binary file (it contains NUL bytes); expected {expected}.")
    first = head.lstrip(b"\xef\xbb\xbf").splitlines()[0] if head.strip() else b""
    try:
        text = first.decode("utf-8")
    except UnicodeDecodeError:
        raise InputFileError(f"{path}: line 1 is not UTF-8 text; expected {expected}.") from None
    return [name.strip() for name in text.split(",")]


def read_columns(
    path: Path, required: tuple[str, ...], optional: tuple[str, ...], expected: str,
) -> dict[str, np.ndarray]:
    """The ``required`` and present ``optional`` columns of ``path`` as float64 (empty cells NaN).

    Raises:
        InputFileError: a missing required column (named), or a line that does not parse (its number).
    """
    names = header_of(path, expected)
    missing = [name for name in required if name not in names]
    if missing:
        raise InputFileError(f"{path}: has no column {', '.join(missing)}; expected {expected} (header: "
                             f"{','.join(names)[:200]}).")
    wanted = [*required, *(name for name in optional if name in names)]
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(use_threads=True, block_size=BLOCK_BYTES),
            convert_options=pacsv.ConvertOptions(include_columns=wanted,
                                                 column_types={name: pa.float64() for name in wanted}),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError, UnicodeDecodeError) as error:
        raise _locate_bad_line(path, names, wanted, expected, error) from None
    if table.num_rows == 0:
        raise InputFileError(f"{path}: holds a header but no data rows; expected {expected}.")
    return {name: table.column(name).to_numpy() for name in wanted}


def _locate_bad_line(path: Path, names: list[str], wanted: list[str], expected: str, error: Exception
                     ) -> InputFileError:
    """Slow path, run only on failure: the first line with the wrong field count or a non-number."""
    index = {name: names.index(name) for name in wanted}
    with path.open("r", encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, start=1):
            if number == 1 or not line.strip():
                continue
            fields = line.rstrip("\r\n").split(",")
            if len(fields) != len(names):
                return InputFileError(f"{path}, line {number}: expected {len(names)} comma-separated fields (as in "
                                      f"the header), found {len(fields)}.")
            for name, at in index.items():
                value = fields[at].strip()
                if value == "":
                    continue
                try:
                    float(value)
                except ValueError:
                    return InputFileError(f"{path}, line {number}: column {name} holds {value!r}; expected a number.")
    return InputFileError(f"{path}: could not be parsed as {expected} ({str(error).splitlines()[0][:200]}).")


def check_values(path: Path, columns: dict[str, np.ndarray], required: tuple[str, ...],
                 integral: tuple[str, ...]) -> None:
    """Required values present and finite, ``integral`` ones whole numbers; the first fault by line."""
    for name in required:
        values = columns[name]
        bad = ~np.isfinite(values)
        if name in integral:
            bad |= np.isfinite(values) & (values != np.round(values))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            what = "an integer" if name in integral else "a finite number"
            raise InputFileError(f"{path}, line {line_of(path, row, 2)}: column {name} holds {float(values[row])!r}; "
                                 f"expected {what}.")


def sort_and_check_rows(path: Path, vehicle: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """The order that sorts rows by (vehicle, frame); refuses a duplicated (vehicle, frame) pair."""
    order = np.lexsort((frame, vehicle))
    v, f = vehicle[order], frame[order]
    dup = np.flatnonzero((v[1:] == v[:-1]) & (f[1:] == f[:-1]))
    if len(dup):
        first, second = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
        raise InputFileError(f"{path}, line {line_of(path, second, 2)}: vehicle {int(v[dup[0]])} at frame "
                             f"{int(f[dup[0]])} again (first on line {line_of(path, first, 2)}); expected one row "
                             "per vehicle and frame.")
    return order
