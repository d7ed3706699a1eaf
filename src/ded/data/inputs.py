"""Which reader reads which input: NGSIM files, highD recordings (a ``NN_tracks.csv`` or a folder of
them) and the generic tracks csv, read side by side into ``Recording``s (``ded prepare``, ``ded convert``)."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ded.data.readers import (
    Recording,
    highd_tracks_in,
    looks_like_highd,
    read_highd,
    read_ngsim,
    read_tracks_csv,
)
from ded.data.readers.csv_table import header_of
from ded.data.readers.highd import TRACKS_SUFFIX
from ded.errors import DedError

LAYOUTS = ("auto", "ngsim", "highd", "tracks")
READ_THREADS = 2  # files read at once (memory grows with it: one file's parse each)


def expand_inputs(paths: list[Path], layout: str) -> list[Path]:
    """Files for ``paths``: a folder stands for the highD recordings in it (or in its ``data/``)."""
    if layout not in LAYOUTS:
        raise DedError(f"unknown layout {layout!r}; expected one of {', '.join(LAYOUTS)}.")
    files = []
    for path in paths:
        if path.is_dir() and layout in ("auto", "highd"):
            files.extend(highd_tracks_in(path))
        elif not path.is_file():
            raise DedError(f"{path}: no such file." if not path.exists() else f"{path}: is not a file.")
        else:
            files.append(path)
    return files


def layout_of(path: Path, layout: str) -> str:
    """``layout`` itself, or for ``auto`` highD's for a ``NN_tracks.csv`` or a csv with highD's header,
    else NGSIM's."""
    if layout != "auto":
        return layout
    if path.name.endswith(TRACKS_SUFFIX):
        return "highd"
    if path.suffix.lower() == ".csv":
        header = header_of(path, "a trajectory csv")
        if looks_like_highd(header):
            return "highd"
        if looks_like_tracks(header):  # read as NGSIM it would be blamed for a missing Vehicle_ID: say what to give
            raise DedError(f"{path}: looks like a tracks csv (columns {', '.join(n for n in header if n)[:80]}), not "
                           "NGSIM's; read it with `--layout tracks --fps F`, F its frame rate in Hz.")
    return "ngsim"


def looks_like_tracks(header: list[str]) -> bool:
    """Whether a csv header is the generic tracks csv's (id, x, y and frame or time_s) and not NGSIM's."""
    names = set(header)
    return {"id", "x", "y"} <= names and bool(names & {"frame", "time_s"}) and not any(
        n.lower() == "vehicle_id" for n in names)


def read_inputs(files: list[Path], layout: str = "auto", fps: float | None = None,
                locations: tuple[str, ...] | None = None) -> list[Recording]:
    """Every recording of ``files`` (already expanded), in the files' order. ``fps`` is the generic
    tracks csv's frame rate (refused with other layouts, which carry their own); ``locations`` keeps
    a modern NGSIM csv's recordings at those locations."""
    kinds = [layout_of(path, layout) for path in files]
    if fps is not None and any(kind != "tracks" for kind in kinds):
        raise DedError("--fps applies to the generic tracks csv (--layout tracks) only; NGSIM files are 10 Hz and "
                       "highD's recordingMeta.csv gives its frameRate.")

    def read(item: tuple[Path, str]) -> list[Recording]:
        path, kind = item
        if kind == "highd":
            return read_highd(path)
        if kind == "tracks":
            return read_tracks_csv(path, fps)
        found = read_ngsim(path, locations=locations)
        if not found:
            raise DedError(f"{path}: holds no recording at the locations {', '.join(locations or ())}; "
                           "pass --all-locations to read every location.")
        return found

    # the files are parsed side by side (pandas' and pyarrow's C parsers release the GIL)
    workers = max(1, min(len(files), READ_THREADS, os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        read_lists = list(pool.map(read, zip(files, kinds, strict=True)))
    return [recording for found in read_lists for recording in found]
