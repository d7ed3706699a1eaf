"""The prepared dataset: per-track arrays and per-frame indexes, float32, memory-mapped (DESIGN, "The package").

A cache is a folder of ``.npy`` arrays and a ``meta.json``. It is keyed by everything that shaped
it (input files, split rule, sampling constants, format version), written to a temporary folder
and renamed when complete, so a reader never sees half of one. ``meta.json`` is checked against its
schema (``ded.data.cache_meta``) before any field of it is used, and every array against the
manifest written with it (size and SHA-256): a cache without its manifest is refused.

Rows are sorted by (recording, vehicle, frame); a *track* is a contiguous run of frames of one
vehicle (a frame gap splits a vehicle into several tracks, and the number of splits is counted).
Each recording keeps its frame rate in ``meta["recordings"]`` (``frame_rate_hz``: 10 NGSIM, 25
highD) and the step of its kept frames (``frame_step``: 1, or 5 for 25 Hz kept on the 5 Hz grid);
the protocol's windows are taken at that rate (``ded.data.scenes.window_offsets``).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ded.data.cache_meta import check_meta, read_meta
from ded.data.inputs import expand_inputs, read_inputs
from ded.data.lanes import LaneModel, lane_model_of, markings_in_recording_frame
from ded.data.mat_reader import MAT_SPLIT_RULE, is_mat_file, read_cslstm_mat
from ded.data.ranges import check_recording_count
from ded.data.readers import BENCHMARK_LOCATIONS, Recording
from ded.data.splits import SPLIT_RULES, is_split_rule
from ded.data.tracks import ARRAYS, DIMENSION_ARRAYS, TrackTable, build_arrays, unknown_dimensions
from ded.errors import DedError
from ded.io import atomic_directory
from ded.provenance import provenance
from ded.units import (
    DOWNSAMPLE,
    FUTURE_POINTS,
    HISTORY_POINTS,
)

# Format 2 holds a recording at another rate than NGSIM's (each recording's frame_rate_hz and frame_step
# in meta); a cache of 10 Hz recordings only is written as format 1 (its arrays what they were), so its
# key (and every bench result keyed by it) stays, and a ded that predates format 2 refuses a highD cache.
FORMAT_VERSION = 2
NGSIM_RATE_FORMAT = 1
READABLE_FORMATS = (NGSIM_RATE_FORMAT, FORMAT_VERSION)
TEST_LOG = "test-evaluations.json"  # how often each model was scored on this cache's test partition


def cache_key(files: list[Path], split_rule: str, locations: tuple[str, ...] | None, layout: str = "auto",
              fps: float | None = None) -> str:
    """A digest of what shapes a cache: the files (path, size, mtime), split rule, layout, sampling, format."""
    parts = [f"format={NGSIM_RATE_FORMAT}", f"split={split_rule}", f"locations={locations}",
             f"history={HISTORY_POINTS}", f"future={FUTURE_POINTS}", f"downsample={DOWNSAMPLE}"]
    if layout != "auto" or fps is not None:
        parts += [f"layout={layout}", f"fps={fps}"]
    for path in files:
        stat = path.stat()
        parts.append(f"{path.resolve()}|{stat.st_size}|{stat.st_mtime_ns}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def prepare(
    files: list[str | Path],
    out: str | Path,
    split_rule: str | None = None,
    locations: tuple[str, ...] | None = BENCHMARK_LOCATIONS,
    force: bool = False,
    on_phase: Callable[[str], None] | None = None,
    layout: str = "auto",
    fps: float | None = None,
) -> dict:
    """Read raw trajectory files, split vehicles, build the cache at ``out``; returns its ``meta``.

    ``files``: NGSIM ``.txt`` / ``.csv``, highD ``NN_tracks.csv`` (or folders of them), generic tracks
    csv files (``layout="tracks"`` with their ``fps``), or CS-LSTM ``.mat`` files; ``layout`` ``auto``
    tells NGSIM and highD files apart by their header.

    ``on_phase`` is called with ``"read"``, ``"build"`` and ``"write"`` as each phase starts (a
    measurement's hook: ``benchmarks/full_size.py`` samples memory by phase).

    ``split_rule``: one of ``SPLIT_RULES`` for NGSIM files (None: ``paper``); CS-LSTM .mat files carry
    their own split, so a rule given with them is refused and None records ``MAT_SPLIT_RULE``.
    An existing cache with the same key is kept as it is (``meta["reused"]`` is True).
    """
    if split_rule is not None and not is_split_rule(split_rule):
        raise DedError(f"unknown split rule {split_rule!r}; expected one of {', '.join(SPLIT_RULES)}.")
    if not files:
        raise DedError(
            "no input files given; expected one or more NGSIM .txt or .csv files, or CS-LSTM .mat files."
        )
    paths = expand_inputs([Path(f) for f in files], layout)
    mat_paths = [p for p in paths if p.suffix.lower() == ".mat" or is_mat_file(p)]  # by name or by content
    if mat_paths and len(mat_paths) != len(paths):
        raise DedError(
            "CS-LSTM .mat files and NGSIM .txt / .csv files cannot be prepared into one cache (the .mat files "
            "carry their own split and dataset ids); prepare them separately."
        )
    if mat_paths and split_rule is not None:  # a rule given here would be silently ignored: refuse it
        raise DedError(
            f"{', '.join(str(p) for p in mat_paths)}: CS-LSTM .mat files carry their own train / val / test "
            f"split (from their names TrainSet / ValSet / TestSet), so --split-rule {split_rule} cannot apply; "
            "leave --split-rule out."
        )
    if mat_paths:  # the partition comes from the file names (TrainSet / ValSet / TestSet), not a rule
        split_rule = MAT_SPLIT_RULE
    elif split_rule is None:
        split_rule = "paper"  # PROTOCOL section 3's default
    out = Path(out)
    _check_replaceable(out)
    key = cache_key(paths, split_rule, locations, layout, fps)
    if not force and (out / "meta.json").is_file():
        try:  # reused only when whole: a meta.json that fails its schema is rebuilt, never trusted
            existing = read_meta(out / "meta.json")
            check_meta(existing, out / "meta.json", ARRAYS)
        except (OSError, DedError):
            existing = {}
        manifest = existing.get("manifest") or {}
        has_dimensions = all(name in manifest for name in DIMENSION_ARRAYS)
        whole = all((out / f"{name}.npy").is_file() for name in manifest)  # else `open` refuses it as incomplete
        if existing.get("key") == key and has_dimensions and whole:  # one written before the vehicles' sizes is rebuilt
            existing["reused"] = True
            return existing

    phase = on_phase or (lambda name: None)
    started = time.perf_counter()
    phase("read")
    recordings: list[Recording] = []
    if mat_paths:
        recordings = read_cslstm_mat(mat_paths)
    else:
        recordings = read_inputs(paths, layout=layout, fps=fps, locations=locations)
    check_recording_count(len(recordings))
    names = [r.name for r in recordings]
    if len(set(names)) != len(names):
        raise DedError(f"two input recordings share a name ({names}); give files distinct names.")
    summaries = [
        {"name": r.name, "source": str(r.source.resolve()), "location": r.location,
         "time_offset_ms": r.time_offset_ms, "rows": r.num_rows, "vehicles": r.num_vehicles,
         "layout": r.layout, "frame_rate_hz": r.frame_rate_hz, "frame_step": r.frame_step, **r.details}
        for r in recordings
    ]
    # only ``recordings`` holds the rows now: the build frees each once copied
    read_done = time.perf_counter()
    phase("build")
    arrays, counts = build_arrays(recordings, split_rule)
    for summary, lanes in zip(summaries, recording_lane_models(arrays, summaries), strict=True):
        summary["lane_model"] = lanes.to_dict()
    built = time.perf_counter()
    phase("write")
    at_ngsim_rate = all(r["frame_rate_hz"] == 10 and r["frame_step"] == 1 for r in summaries)
    meta = {
        "format_version": NGSIM_RATE_FORMAT if at_ngsim_rate else FORMAT_VERSION,
        "key": key,
        "files": [str(p.resolve()) for p in paths],
        "split_rule": split_rule,
        "locations": list(locations) if locations is not None else None,
        "history_points": HISTORY_POINTS,
        "future_points": FUTURE_POINTS,
        "downsample": DOWNSAMPLE,
        "units": {"positions": "m", "input": "ft" if all(r["layout"] in ("ngsim", "mat") for r in summaries)
                  else "m"},
        "recordings": summaries,
        "counts": counts,
        "prepare_seconds": round(time.perf_counter() - started, 3),
        "phase_seconds": {"read": round(read_done - started, 3), "build": round(built - read_done, 3)},
        **provenance(),
    }
    with atomic_directory(out) as temporary:
        log = out / TEST_LOG
        if log.is_file():  # the count of test evaluations survives a rebuild (PROTOCOL section 3)
            shutil.copy2(log, temporary / TEST_LOG)
        for name in ARRAYS + DIMENSION_ARRAYS:
            np.save(temporary / f"{name}.npy", arrays[name], allow_pickle=False)
        meta["manifest"] = {name: _file_record(temporary / f"{name}.npy") for name in ARRAYS + DIMENSION_ARRAYS}
        (temporary / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    meta["reused"] = False
    return meta


def recording_lane_models(arrays: dict, summaries: list[dict]) -> list[LaneModel]:
    """Each recording's lane model from its rows (``ded.data.lanes``): its lane ids, highD's markings, or the
    density of its lateral positions. A cache written before lane models is given them this way on load."""
    recording_of_row = np.repeat(np.asarray(arrays["track_recording"]), np.asarray(arrays["track_length"]))
    positions, lane = arrays["positions"], arrays["lane_id"]
    bounds = np.searchsorted(recording_of_row, np.arange(len(summaries) + 1))  # rows are sorted by recording
    models = []
    for i, summary in enumerate(summaries):
        rows = slice(int(bounds[i]), int(bounds[i + 1]))
        x = np.asarray(positions[rows, 0], np.float64)
        if len(x) == 0:  # no rows kept, so no scene: one lane
            models.append(LaneModel((1,), (0.0,), (0.0,), (), "none"))
            continue
        models.append(lane_model_of(x, np.asarray(lane[rows]), markings_in_recording_frame(summary)))
    return models


def _file_record(path: Path) -> dict:
    """Size and SHA-256 of one cache file (read in blocks: memory does not grow with the file)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 22), b""):
            digest.update(block)
    return {"bytes": path.stat().st_size, "sha256": digest.hexdigest()}


def _verify(path: Path, expected: dict | None, root: Path) -> None:
    """The file against the manifest written with it: a truncated, grown or altered array is refused."""
    if expected is None:
        raise DedError(f"{root}: meta.json's manifest has no entry for {path.name}; re-run `ded prepare`.")
    size = path.stat().st_size
    if size != expected["bytes"]:
        raise DedError(f"{path}: {size:,} bytes where the cache's manifest says {expected['bytes']:,} (truncated or "
                       "overwritten); re-run `ded prepare`.")
    if _file_record(path)["sha256"] != expected["sha256"]:
        raise DedError(f"{path}: its checksum differs from the cache's manifest (the file was altered or damaged); "
                       "re-run `ded prepare`.")


def _check_replaceable(out: Path) -> None:
    """``out`` must be absent, an empty folder, or a ded cache: prepare never deletes anything else."""
    if not out.exists():
        return
    if not out.is_dir():
        raise DedError(f"{out}: exists and is not a folder; choose another --out for the cache.")
    if not any(out.iterdir()):
        return
    try:
        is_cache = "format_version" in json.loads((out / "meta.json").read_text())
    except (OSError, ValueError, TypeError):  # ValueError: not JSON, or not UTF-8
        is_cache = False
    if not is_cache:
        raise DedError(
            f"{out}: is a folder that is not a ded cache; prepare replaces its --out folder whole, so "
            "it refuses to touch this one. Choose a new or empty folder."
        )


@dataclass
class TrajectoryCache:
    """A prepared cache opened read-only; arrays are memory-mapped."""

    root: Path
    meta: dict
    arrays: dict[str, np.ndarray]
    _lane_models: list[LaneModel] | None = field(default=None, repr=False)

    @classmethod
    def open(cls, root: str | Path) -> TrajectoryCache:
        """Open the cache folder ``root`` made by ``ded prepare``."""
        root = Path(root)
        meta_path = root / "meta.json"
        if not meta_path.is_file():
            raise DedError(
                f"{root}: is not a ded cache (no meta.json); make one with `ded prepare FILE... --out {root}`."
            )
        meta = read_meta(meta_path)
        if meta.get("format_version") not in READABLE_FORMATS:
            raise DedError(
                f"{root}: cache format {meta.get('format_version')!r} is not the format {FORMAT_VERSION} "
                "this version of ded reads; re-run `ded prepare` to rebuild it."
            )
        check_meta(meta, meta_path, ARRAYS)  # the integrity record included: a cache without one is refused
        arrays = {}
        for name in ARRAYS:
            path = root / f"{name}.npy"
            if not path.is_file():
                raise DedError(f"{root}: the cache is incomplete ({path.name} is missing); re-run `ded prepare`.")
            _verify(path, meta["manifest"][name], root)
            try:
                arrays[name] = np.load(path, mmap_mode="r", allow_pickle=False)
            except (ValueError, OSError, EOFError) as error:
                raise DedError(f"{path}: unreadable ({error}); the cache is damaged, re-run `ded prepare`.") from None
        dimensions = unknown_dimensions(len(arrays["track_row_start"]))  # a cache written before them: unknown
        for name in DIMENSION_ARRAYS:
            path = root / f"{name}.npy"
            if name in meta["manifest"]:  # written with the sizes: their files are as much the cache as the others
                if not path.is_file():
                    raise DedError(f"{root}: the cache is incomplete ({path.name} is missing); re-run `ded prepare`.")
                _verify(path, meta["manifest"][name], root)
                dimensions[name] = np.load(path, mmap_mode="r", allow_pickle=False)
        arrays.update(dimensions)
        return cls(root=root, meta=meta, arrays=arrays)

    @property
    def recording_names(self) -> list[str]:
        return [r["name"] for r in self.meta["recordings"]]

    @property
    def frame_rates_hz(self) -> list[int]:
        """Each recording's frame rate (10 Hz in caches of format 1, which held NGSIM only)."""
        return [int(r.get("frame_rate_hz", 10)) for r in self.meta["recordings"]]

    @property
    def frame_steps(self) -> list[int]:
        """Each recording's kept-frame step (1: every frame)."""
        return [int(r.get("frame_step", 1)) for r in self.meta["recordings"]]

    @property
    def lane_models(self) -> list[LaneModel]:
        """Each recording's lanes (``ded.data.lanes``): as ``prepare`` wrote them in meta, or measured from the
        rows on first use in a cache written before lane models (its key unchanged: the same rows give the
        same model)."""
        if self._lane_models is None:
            written = [r.get("lane_model") for r in self.meta["recordings"]]
            self._lane_models = ([LaneModel.from_dict(w) for w in written] if all(written)
                                 else recording_lane_models(self.arrays, self.meta["recordings"]))
        return self._lane_models

    @property
    def tracks(self) -> TrackTable:
        return TrackTable(self.arrays, self.frame_rates_hz, self.frame_steps)
