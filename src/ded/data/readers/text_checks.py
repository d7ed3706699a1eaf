"""Checks of a delimited text file that name the line at fault: field counts (vectorised over the
file's bytes) and the physical line of a data row."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ded.errors import InputFileError

_SPACE = np.zeros(256, dtype=bool)
_SPACE[[9, 13, 32]] = True  # what the C parser's whitespace separator skips (a line break apart)
_BOM = b"\xef\xbb\xbf"


def check_field_counts(path: Path, n_fields: int, separator: str, chunk_bytes: int = 1 << 22) -> int:
    """Every non-blank line has ``n_fields`` fields (pandas' usecols would ignore a ragged row); returns
    the number of non-blank lines, which the parse must match.

    Vectorised over the file's bytes, read chunk by chunk into one buffer (not memory-mapped: mapped
    pages would stay resident and count against prepare's memory). Lines end as pandas' C parser ends
    them: at LF, CRLF or a lone CR; a leading UTF-8 BOM is no field. With ``separator=","`` a field is
    what lies between commas (NGSIM csv files hold no quoted commas); otherwise fields are runs of
    bytes other than space, tab and CR, as ``sep=r"\\s+"`` splits them. Blank lines are skipped, as
    pandas skips them, and counted in the line numbers.
    """
    size = path.stat().st_size
    by_comma = separator == ","
    lines_done = 0  # complete lines before the current chunk
    non_blank = 0
    previous_end = -1  # global position of the last line break seen
    marks_before = 0  # field marks (commas, or field starts) between previous_end and the chunk
    previous_in_field = False  # whether the byte before the chunk belongs to a field
    buffer = bytearray(min(chunk_bytes, size))
    with path.open("rb") as handle:
        for start in range(0, size, chunk_bytes):
            got = handle.readinto(buffer)
            if not got:  # the file shrank while being read
                break
            chunk = np.frombuffer(buffer, dtype=np.uint8, count=got)
            last = start + got >= size
            following = handle.peek(1)[:1] if not last else b""  # the byte after the chunk
            line_feed = chunk == 10
            next_is_lf = np.append(line_feed[1:], following == b"\n")
            newline = line_feed | ((chunk == 13) & ~next_is_lf)  # a CR before an LF is the LF's
            newlines = np.flatnonzero(newline)
            if last and not newline[-1]:
                newlines = np.append(newlines, len(chunk))  # the last line has no line break
            if by_comma:
                marks = np.flatnonzero(chunk == 44)
            else:
                in_field = ~(_SPACE[chunk] | newline)
                if start == 0 and bytes(chunk[:3]) == _BOM:
                    in_field[:3] = False
                before = np.concatenate(([previous_in_field], in_field[:-1]))
                marks = np.flatnonzero(in_field & ~before)  # where a field starts
                previous_in_field = bool(in_field[-1])
            marks_upto = np.searchsorted(marks, newlines)  # marks in the chunk before each line break
            per_line = np.diff(marks_upto, prepend=0)
            per_line[:1] += marks_before
            ends = newlines + start
            if by_comma:
                fields = per_line + 1
                lengths = np.diff(ends, prepend=previous_end)  # including the line break itself
                blank = lengths <= 2
            else:
                fields = per_line
                blank = per_line == 0
            bad = np.flatnonzero((fields != n_fields) & ~blank)
            if len(bad):
                kind = "comma-separated fields (as in the header)" if by_comma else (
                    "whitespace-separated fields (as on the first line)")
                raise InputFileError(
                    f"{path}, line {lines_done + int(bad[0]) + 1}: expected {n_fields} {kind}, "
                    f"found {int(fields[bad[0]])}."
                )
            non_blank += int((~blank).sum())
            if len(newlines):
                lines_done += len(newlines)
                previous_end = int(ends[-1])
                marks_before = len(marks) - int(marks_upto[-1])
            else:
                marks_before += len(marks)
    return non_blank


def line_of(path: Path, row: int, line_offset: int) -> int:
    """The physical line number of data row ``row`` (0-based), counting blank lines pandas skipped."""
    seen = -1
    with path.open("r", encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, start=1):
            if number < line_offset:
                continue
            if line.strip():
                seen += 1
                if seen == row:
                    return number
    return row + line_offset
