"""The per-track arrays of a cache: built from recordings (tracks cut at frame gaps and impossible
jumps, vehicles split, frames indexed, everything counted) and queried (where targets and full
histories are)."""

from __future__ import annotations

import numpy as np

from ded.data.readers import Recording
from ded.data.splits import split_vehicles
from ded.units import FUTURE_FRAMES, HISTORY_FRAMES, PARTITIONS

ARRAYS = (
    "positions",  # (R, 2) float32, (x lateral, y longitudinal) in metres
    "lane_id",  # (R,) int16, -1 unknown
    "track_row_start",  # (T,) int64, first row of each track
    "track_length",  # (T,) int64, frames in the track
    "track_first_frame",  # (T,) int64
    "track_vehicle_id",  # (T,) int64
    "track_recording",  # (T,) int64, index into meta["recordings"]
    "track_partition",  # (T,) int8, 0 train / 1 val / 2 test
    "frame_key_recording",  # (F,) int64, the (recording, frame) pairs that have agents, sorted
    "frame_key_frame",  # (F,) int64
    "frame_offsets",  # (F + 1,) int64, CSR offsets into frame_tracks
    "frame_tracks",  # (R,) int64, tracks present at each (recording, frame)
)


def stray_recordings(recordings: list[Recording]) -> dict:
    """Recordings split off a file by a Global_Time offset that only a handful of rows share (under 1 % of
    the file's largest recording): most likely a few rows with a wrong time, not a recording; counted."""
    stray = []
    for source in {r.source for r in recordings}:
        same = [r for r in recordings if r.source == source]
        largest = max(r.num_rows for r in same)
        stray += [r for r in same if len(same) > 1 and r.num_rows < 0.01 * largest]
    return {"stray_rows": sum(r.num_rows for r in stray), "stray_recordings": len(stray),
            "stray_examples": [f"{r.name}: {r.num_rows} rows of {r.num_vehicles} vehicle(s)" for r in stray[:3]]}


SUSPECT_JUMP_M = 10.0  # metres in one 0.1 s frame (360 km/h): no vehicle does that; NGSIM's largest step is 5.0 m


def build_arrays(recordings: list[Recording], split_rule: str) -> tuple[dict[str, np.ndarray], dict]:
    """Concatenate recordings, cut tracks at frame gaps, split vehicles, index frames; and count.
    ``recordings`` is emptied (each recording is released once its rows are copied).

    Memory is what bounds ``prepare`` at NGSIM's size (this phase, not the parse, holds its peak):
    each row column is filled in place, once, in the narrowest type that holds it, and the stored
    arrays keep their types.
    """
    stray, names = stray_recordings(recordings), [r.name for r in recordings]
    n_rows = sum(r.num_rows for r in recordings)
    rec_index = np.empty(n_rows, dtype=np.int32)
    vehicle = np.empty(n_rows, dtype=np.int64)
    frame = np.empty(n_rows, dtype=np.int64)
    positions = np.empty((n_rows, 2), dtype=np.float32)
    lane = np.empty(n_rows, dtype=np.int16)
    partition_of_row = np.empty(n_rows, dtype=np.int8)
    at = 0
    for i in range(len(recordings)):
        r = recordings.pop(0)  # the list is consumed: a recording's rows are freed once copied
        rows = slice(at, at + r.num_rows)
        rec_index[rows], vehicle[rows], frame[rows], lane[rows] = i, r.vehicle_id, r.frame, r.lane_id
        positions[rows, 0], positions[rows, 1] = r.x_m, r.y_m
        partition_of_row[rows] = split_vehicles(r.vehicle_id, split_rule) if r.partition is None else r.partition
        at += r.num_rows
    r = None  # the last recording too

    # rows are sorted by (vehicle, frame) inside each recording: a track starts where the vehicle
    # or recording changes or a frame is skipped, and where a vehicle jumps farther in one frame than
    # any vehicle can drive (a suspect row: reported, and no history or future spans it)
    new_track = np.ones(len(frame), dtype=bool)
    same = (rec_index[1:] == rec_index[:-1]) & (vehicle[1:] == vehicle[:-1]) & (frame[1:] == frame[:-1] + 1)
    # (R - 1,) m between consecutive rows, from the stored float32 positions (a float32 difference
    # errs by under 1e-4 m on NGSIM's roads: nothing next to the 10 m threshold)
    step = np.hypot(np.diff(positions[:, 0]), np.diff(positions[:, 1]))
    jump = same & (step > SUSPECT_JUMP_M)
    new_track[1:] = ~same | jump
    track_row_start = np.flatnonzero(new_track)
    track_length = np.diff(np.append(track_row_start, len(frame)))
    track_of_row = np.cumsum(new_track) - 1

    order = np.lexsort((frame, rec_index))  # rows by (recording, frame)
    key_rec, key_frame = rec_index[order], frame[order]
    key_start = np.ones(len(order), dtype=bool)
    key_start[1:] = (key_rec[1:] != key_rec[:-1]) | (key_frame[1:] != key_frame[:-1])
    starts = np.flatnonzero(key_start)

    arrays = {
        "positions": positions,
        "lane_id": lane,
        "track_row_start": track_row_start.astype(np.int64),
        "track_length": track_length.astype(np.int64),
        "track_first_frame": frame[track_row_start],
        "track_vehicle_id": vehicle[track_row_start],
        "track_recording": rec_index[track_row_start].astype(np.int64),
        "track_partition": partition_of_row[track_row_start],
        "frame_key_recording": key_rec[starts].astype(np.int64),
        "frame_key_frame": key_frame[starts],
        "frame_offsets": np.append(starts, len(order)).astype(np.int64),
        "frame_tracks": track_of_row[order].astype(np.int64),
    }
    vehicle_key = rec_index.astype(np.int64) * (1 << 40) + vehicle
    n_vehicles = len(np.unique(vehicle_key))  # one sort of every row, done once
    counts = {
        "recordings": len(names),
        "rows": int(len(frame)),
        "vehicles": int(n_vehicles),
        "segments": int(len(track_row_start)),
        "segment_splits": int(len(track_row_start) - n_vehicles),
        **stray,
        "suspect_jumps": int(jump.sum()),
        "suspect_examples": [
            {"recording": names[int(rec_index[i + 1])], "vehicle": int(vehicle[i + 1]),
             "frame": int(frame[i + 1]), "metres": round(float(step[i]), 1)}
            for i in np.flatnonzero(jump)[:5]
        ],
        "partitions": {},
    }
    tracks = TrackTable(arrays)
    for code, name in enumerate(PARTITIONS):
        in_partition = arrays["track_partition"] == code
        counts["partitions"][name] = {
            "vehicles": int(len(np.unique(vehicle_key[track_row_start][in_partition]))),
            "segments": int(in_partition.sum()),
            "anchors": int(len(tracks.anchors(partitions=(code,), stride=1)[0])),
            "targets": int(tracks.target_count(partitions=(code,))),
        }
    counts["partitions"]["all"] = {
        "vehicles": counts["vehicles"],
        "segments": counts["segments"],
        "anchors": int(len(tracks.anchors(partitions=(0, 1, 2), stride=1)[0])),
        "targets": int(tracks.target_count(partitions=(0, 1, 2))),
    }
    return arrays, counts


class TrackTable:
    """Queries over the per-track arrays: where targets and full histories are."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.first = np.asarray(arrays["track_first_frame"])
        self.length = np.asarray(arrays["track_length"])
        self.recording = np.asarray(arrays["track_recording"])
        self.partition = np.asarray(arrays["track_partition"])
        self.last = self.first + self.length - 1

    def target_count(self, partitions: tuple[int, ...]) -> int:
        """Number of (track, anchor) targets at stride 1 in those partitions."""
        span = HISTORY_FRAMES + FUTURE_FRAMES  # a target needs f-30 .. f+50 inside the track
        chosen = np.isin(self.partition, partitions)
        return int(np.maximum(self.length[chosen] - span, 0).sum())

    def anchors(
        self, partitions: tuple[int, ...], stride: int, require_future: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """(recording, frame) arrays of anchors where some track of ``partitions`` is a target.

        With ``require_future=False``: anchors where some track has a full 16-point history.
        Only frames divisible by ``stride`` are kept.
        """
        chosen = np.isin(self.partition, partitions)
        start = self.first + HISTORY_FRAMES
        end = self.last - (FUTURE_FRAMES if require_future else 0)
        chosen &= end >= start
        if not chosen.any():
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        recs, frames = [], []
        for rec in np.unique(self.recording[chosen]):
            mine = chosen & (self.recording == rec)
            lo, hi = int(start[mine].min()), int(end[mine].max())
            coverage = np.zeros(hi - lo + 2, dtype=np.int64)
            np.add.at(coverage, start[mine] - lo, 1)
            np.add.at(coverage, end[mine] - lo + 1, -1)
            covered = np.flatnonzero(np.cumsum(coverage)[:-1] > 0) + lo
            covered = covered[covered % stride == 0]
            recs.append(np.full(len(covered), rec, dtype=np.int64))
            frames.append(covered.astype(np.int64))
        return np.concatenate(recs), np.concatenate(frames)
