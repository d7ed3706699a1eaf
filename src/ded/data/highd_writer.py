"""`ded convert --to highd`: recordings written in highD's published three-file layout (docs/highd.md).

Each output recording is ``NN_tracks.csv``, ``NN_tracksMeta.csv``, ``NN_recordingMeta.csv`` and the
``NN_highway.png`` that highD ships beside them (readers such as lxd-io want it): the inverse of
``ded.data.readers.highd``. One source recording becomes the lower carriageway (drivingDirection 2,
towards larger x); with ``both_directions`` consecutive source recordings are paired, the second on
the upper carriageway (drivingDirection 1, towards smaller x, its ids shifted above the first's).
Recordings read from highD go back to their own carriageway and lane lines.

What highD measures and ded does not (the neighbour ids, headways, sight distances) is written as
highD writes "none": 0 for ids and distances, -1 for the minima of tracksMeta. Velocities and
accelerations are finite differences of the written positions. At another ``fps`` than the
source's, positions are interpolated linearly in time inside each contiguous segment; a vehicle cut
into several segments becomes one track per segment (a highD track has no gaps), the later ones
under new ids above the recording's largest.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from ded.data.ranges import check_frame_rate
from ded.data.readers import Recording
from ded.errors import DedError
from ded.io import atomic_directory, atomic_path
from ded.units import LANE_WIDTH_M

TRACKS_COLUMNS = ("frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,"
                  "backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,"
                  "leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId").split(",")
TRACKS_META_COLUMNS = ("id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,traveledDistance,"
                       "minXVelocity,maxXVelocity,meanXVelocity,minDHW,minTHW,minTTC,numLaneChanges").split(",")
RECORDING_META_COLUMNS = ("id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,totalDrivenDistance,"
                          "totalDrivenTime,numVehicles,numCars,numTrucks,upperLaneMarkings,lowerLaneMarkings").split(",")
EDGE_M, MEDIAN_M = 2.0, 2.0  # image margin above the upper lines, gap between the carriageways
DEFAULT_LENGTH_M, DEFAULT_WIDTH_M = 4.5, 1.8  # a car, where the source has no vehicle size
TRUCK_LENGTH_M = 6.0  # tracksMeta's class: Truck from this length up
POSITION_DECIMALS = 4
IMAGE_M_PER_PX = 0.4  # highD's images: 0.1 m per px at full size, lxd-io's scale factor 4


@dataclass
class Carriageway:
    """One direction's rows, resampled to the output rate, in ded's frame (x lateral, y along travel)."""

    direction: int  # 1 upper, 2 lower
    vehicle: np.ndarray  # (R,) int64, rows sorted by (vehicle, frame), every frame of each track present
    frame: np.ndarray  # (R,) int64 at the output rate
    x_m: np.ndarray  # (R,) lateral, right of travel, from the median-side line
    y_m: np.ndarray  # (R,) along travel
    lane: np.ndarray  # (R,) int64, 1 = leftmost (median), -1 unknown
    length_m: np.ndarray  # (R,)
    width_m: np.ndarray  # (R,)
    markings: list[float] | None  # the lane lines' image y of a recording read from highD, else None


def resample(recording: Recording, fps: int) -> tuple[np.ndarray, ...]:
    """(vehicle, frame, x, y, lane, length, width) at ``fps``: every output frame inside each contiguous
    segment, positions interpolated linearly in time (exact where an output frame is a source frame)."""
    vehicle, frame = np.asarray(recording.vehicle_id, np.int64), np.asarray(recording.frame, np.int64)
    rate, step = recording.frame_rate_hz, recording.frame_step
    n = len(frame)
    new = np.ones(n, dtype=bool)
    new[1:] = (vehicle[1:] != vehicle[:-1]) | (frame[1:] != frame[:-1] + step)
    start = np.flatnonzero(new)  # (S,) first row of each segment
    end = np.append(start[1:], n) - 1  # (S,) last row
    lo = -(-frame[start] * fps // rate)  # (S,) first output frame at or after the segment's first time
    hi = frame[end] * fps // rate  # (S,) last output frame at or before its last time
    count = np.maximum(hi - lo + 1, 0)
    segment = np.repeat(np.arange(len(start)), count)  # (R_out,)
    out_frame = lo[segment] + np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    numerator = out_frame * rate - frame[start][segment] * fps  # in 1 / fps source frames
    denominator = step * fps
    row = start[segment] + numerator // denominator
    weight = (numerator % denominator) / denominator
    following = np.minimum(row + 1, end[segment])

    def at(values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, np.float64)
        return values[row] * (1 - weight) + values[following] * weight

    def size(values: np.ndarray | None, default: float) -> np.ndarray:  # the row's own, never interpolated
        return np.full(len(row), default) if values is None else np.asarray(values, np.float64)[row]

    # a vehicle's later segments get new ids above the recording's largest (a highD track has no gaps)
    first_of_vehicle = np.ones(len(start), dtype=bool)
    first_of_vehicle[1:] = vehicle[start[1:]] != vehicle[start[:-1]]
    fresh = np.cumsum(~first_of_vehicle) * (~first_of_vehicle)
    segment_id = np.where(first_of_vehicle, vehicle[start], (vehicle.max() if n else 0) + fresh)
    return (segment_id[segment], out_frame, at(recording.x_m), at(recording.y_m),
            np.asarray(recording.lane_id, np.int64)[row], size(recording.length_m, DEFAULT_LENGTH_M),
            size(recording.width_m, DEFAULT_WIDTH_M))


def carriageway(recording: Recording, fps: int, direction: int, id_offset: int = 0) -> Carriageway:
    """``recording`` resampled to ``fps`` for one carriageway (ids shifted by ``id_offset``)."""
    vehicle, frame, x, y, lane, length, width = resample(recording, fps)
    order = np.lexsort((frame, vehicle))
    markings = recording.details.get("lane_markings_m") if recording.layout == "highd" else None
    return Carriageway(direction, vehicle[order] + id_offset, frame[order], x[order], y[order], lane[order],
                       length[order], width[order], markings)


def lane_lines(ways: list[Carriageway]) -> tuple[list[float], list[float]]:
    """The upper and lower lane lines' image y: a highD recording's own, else evenly spaced lanes as
    many as the largest lane (or lateral position) on either carriageway."""
    own = {w.direction: w.markings for w in ways if w.markings}
    lanes = 1
    for w in ways:
        known = w.lane[w.lane > 0]
        widest = int(np.ceil(w.x_m.max() / LANE_WIDTH_M)) if len(w.x_m) else 1
        lanes = max(lanes, int(known.max()) if len(known) else widest)
    upper = own.get(1) or list(EDGE_M + LANE_WIDTH_M * np.arange(lanes + 1))
    lower = own.get(2) or list(upper[-1] + MEDIAN_M + LANE_WIDTH_M * np.arange(lanes + 1))
    return [round(float(v), 4) for v in upper], [round(float(v), 4) for v in lower]


def write_highd_recording(folder: Path, number: int, ways: list[Carriageway], fps: int, location_id: int = 0) -> dict:
    """Write recording ``number`` (``NN_tracks.csv`` and the rest) of ``ways`` (one or two carriageways)
    into ``folder`` (``to_highd`` writes them into a temporary folder renamed into place whole).
    Returns what was written."""
    if len({w.direction for w in ways}) != len(ways):
        raise DedError("two carriageways of one highD recording travel the same direction.")
    upper, lower = lane_lines(ways)
    road_m = max(float(np.abs(w.y_m).max()) if len(w.y_m) else 0.0 for w in ways) + 10.0
    columns: dict[str, list[np.ndarray]] = {name: [] for name in TRACKS_COLUMNS}
    meta_rows = []
    for w in ways:
        # ded's frame back to the image's: direction 2 travels +x with the median at the smallest y of its
        # lines, direction 1 travels -x (x = road length - y, kept positive) with the median at the largest
        sign = 1.0 if w.direction == 2 else -1.0
        origin = lower[0] if w.direction == 2 else upper[-1]
        # (a recording read from highD's direction 1 already has y = -x <= 0: x = -y, exactly the file's)
        shift = road_m if len(w.y_m) and float(w.y_m.max()) > 0 else 0.0
        centre_x = w.y_m if w.direction == 2 else shift - w.y_m
        centre_y = origin + sign * w.x_m
        lanes_here = len(lower if w.direction == 2 else upper) - 1
        unknown_lane = np.clip(np.floor(w.x_m / LANE_WIDTH_M).astype(np.int64) + 1, 1, lanes_here)
        lane = np.where(w.lane > 0, np.minimum(w.lane, lanes_here), unknown_lane)
        lane_id = lane + len(upper) + 1 if w.direction == 2 else len(upper) - lane + 1
        starts = np.flatnonzero(np.append(True, w.vehicle[1:] != w.vehicle[:-1]))
        ends = np.append(starts[1:], len(w.vehicle)) - 1
        per_track = np.diff(np.append(starts, len(w.vehicle)))
        track_of_row = np.repeat(np.arange(len(starts)), per_track)
        # constant per track, as in highD, at highD's precision (the centre is x + width / 2 exactly as written)
        length = np.round(w.length_m[starts], 2)[track_of_row]
        width = np.round(w.width_m[starts], 2)[track_of_row]
        vx, ax = _derivatives(centre_x, starts, ends, track_of_row, fps)
        vy, ay = _derivatives(centre_y, starts, ends, track_of_row, fps)
        zeros = np.zeros(len(w.vehicle))
        values = {"frame": w.frame, "id": w.vehicle, "x": centre_x - length / 2, "y": centre_y - width / 2,
                  "width": length, "height": width, "xVelocity": vx, "yVelocity": vy, "xAcceleration": ax,
                  "yAcceleration": ay, "laneId": lane_id}
        for name in TRACKS_COLUMNS:
            columns[name].append(values.get(name, zeros.astype(np.int64) if name.endswith("Id") else zeros))
        changes = np.add.reduceat(np.append(lane_id[1:] != lane_id[:-1], False) & (track_of_row == np.append(
            track_of_row[1:], -1)), starts) if len(starts) else np.zeros(0, np.int64)
        speed = np.abs(vx)
        meta_rows.append({
            "id": w.vehicle[starts], "width": length[starts], "height": width[starts], "initialFrame": w.frame[starts],
            "finalFrame": w.frame[ends], "numFrames": per_track, "class": np.where(
                length[starts] >= TRUCK_LENGTH_M, "Truck", "Car"), "drivingDirection": np.full(len(starts), w.direction),
            "traveledDistance": np.round(np.abs(centre_x[ends] - centre_x[starts]), 2),
            "minXVelocity": np.round(np.minimum.reduceat(speed, starts), 2) if len(starts) else zeros[:0],
            "maxXVelocity": np.round(np.maximum.reduceat(speed, starts), 2) if len(starts) else zeros[:0],
            "meanXVelocity": np.round(np.add.reduceat(speed, starts) / per_track, 2) if len(starts) else zeros[:0],
            "minDHW": np.full(len(starts), -1), "minTHW": np.full(len(starts), -1), "minTTC": np.full(len(starts), -1),
            "numLaneChanges": changes,
        })
    folder.mkdir(parents=True, exist_ok=True)
    prefix = f"{number:02d}_"
    merged = {name: np.concatenate(parts) for name, parts in columns.items()}
    order = np.lexsort((merged["frame"], merged["id"]))
    # floats printed as highD prints them, always with a decimal point (readers infer a column's type
    # from its first rows): positions to 0.1 mm (NGSIM's 0.001 ft is 0.3 mm), the rest to highD's 0.01
    tracks = pa.table({name: _fixed(values[order], POSITION_DECIMALS if name in ("x", "y") else 2)
                       if values.dtype.kind == "f" else values[order] for name, values in merged.items()})
    _write_csv(folder / f"{prefix}tracks.csv", tracks)
    meta_values = {name: np.concatenate([row[name] for row in meta_rows]) for name in TRACKS_META_COLUMNS}
    by_id = np.argsort(meta_values["id"])
    meta = pa.table({name: _fixed(values[by_id].astype(np.float64), 2) if values.dtype.kind == "f"
                     or name.startswith("min") or name == "traveledDistance" else values[by_id]
                     for name, values in meta_values.items()})
    _write_csv(folder / f"{prefix}tracksMeta.csv", meta)
    n_rows, last = tracks.num_rows, int(tracks.column("frame").to_numpy().max()) if tracks.num_rows else 0
    classes = meta.column("class").to_numpy(zero_copy_only=False)
    recording_meta = {
        "id": number, "frameRate": fps, "locationId": location_id, "speedLimit": -1, "month": "", "weekDay": "",
        "startTime": "", "duration": f"{last / fps:.2f}",
        "totalDrivenDistance": f"{float(meta_values['traveledDistance'].sum()):.2f}",
        "totalDrivenTime": f"{n_rows / fps:.2f}", "numVehicles": meta.num_rows,
        "numCars": int((classes == "Car").sum()), "numTrucks": int((classes == "Truck").sum()),
        "upperLaneMarkings": ";".join(f"{v:g}" for v in upper), "lowerLaneMarkings": ";".join(f"{v:g}" for v in lower),
    }
    with atomic_path(folder / f"{prefix}recordingMeta.csv") as temporary:
        temporary.write_text(",".join(RECORDING_META_COLUMNS) + "\n"
                             + ",".join(str(recording_meta[c]) for c in RECORDING_META_COLUMNS) + "\n")
    _write_image(folder / f"{prefix}highway.png", road_m, upper, lower)
    return {"number": number, "rows": n_rows, "vehicles": meta.num_rows, "directions": [w.direction for w in ways]}


def _derivatives(values: np.ndarray, starts: np.ndarray, ends: np.ndarray, track_of_row: np.ndarray, fps: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per-row first and second time derivatives inside each track (one-sided at a track's ends)."""
    def derivative(v: np.ndarray) -> np.ndarray:
        out = np.zeros_like(v)
        if len(v) < 2:
            return out
        forward = np.append((v[1:] - v[:-1]) * fps, 0.0)
        same_next = np.append(track_of_row[1:] == track_of_row[:-1], False)
        out = np.where(same_next, forward, np.roll(forward, 1))  # the last row of a track: the backward step
        out[starts[starts == ends]] = 0.0  # a one-row track does not move
        return out

    first = derivative(np.asarray(values, np.float64))
    return first, derivative(first)


def _fixed(values: np.ndarray, decimals: int) -> pa.Array:
    """``values`` as text with exactly ``decimals`` decimals ("0.00", "-1.25"), vectorised in Arrow."""
    scale = 10**decimals
    scaled = np.rint(np.asarray(values, np.float64) * scale).astype(np.int64)
    magnitude = np.abs(scaled)
    whole = pc.cast(pa.array(magnitude // scale), pa.string())
    fraction = pc.utf8_lpad(pc.cast(pa.array(magnitude % scale), pa.string()), width=decimals, padding="0")
    sign = pa.array(np.where(scaled < 0, "-", ""))
    return pc.binary_join_element_wise(sign, whole, ".", fraction, "")


def _write_csv(path: Path, table: pa.Table) -> None:
    """``table`` as csv with the bare header highD's files have (no quotes)."""
    with atomic_path(path) as temporary:
        temporary.write_text(",".join(table.column_names) + "\n")
        with temporary.open("ab") as handle:
            pacsv.write_csv(table, handle, write_options=pacsv.WriteOptions(include_header=False,
                                                                            quoting_style="none"))


def _write_image(path: Path, road_m: float, upper: list[float], lower: list[float]) -> None:
    """A top view like highD's ``NN_highway.png``: grey road, white lane lines, to scale."""
    from PIL import Image, ImageDraw

    width_px = max(2, int(np.ceil(road_m / IMAGE_M_PER_PX)))
    height_px = max(2, int(np.ceil((lower[-1] + EDGE_M) / IMAGE_M_PER_PX)))
    image = Image.new("RGB", (width_px, height_px), (90, 90, 90))
    draw = ImageDraw.Draw(image)
    for y in (*upper, *lower):
        row = int(round(y / IMAGE_M_PER_PX))
        draw.line([(0, row), (width_px, row)], fill=(255, 255, 255), width=1)
    with atomic_path(path) as temporary:
        image.save(temporary, format="PNG")


def cache_recordings(root: Path) -> list[Recording]:
    """The recordings of a prepared cache, back as ``Recording``s (float32 positions as stored)."""
    from ded.data.cache import TrajectoryCache

    cache = TrajectoryCache.open(root)
    arrays = cache.arrays
    length = np.asarray(arrays["track_length"])
    track_rec = np.asarray(arrays["track_recording"])
    row_start = np.asarray(arrays["track_row_start"])
    positions, lanes = arrays["positions"], arrays["lane_id"]
    recordings = []
    for index, summary in enumerate(cache.meta["recordings"]):
        step = int(summary.get("frame_step", 1))
        tracks = np.flatnonzero(track_rec == index)
        rows = np.repeat(row_start[tracks], length[tracks]) + (
            np.arange(int(length[tracks].sum())) - np.repeat(np.cumsum(length[tracks]) - length[tracks], length[tracks]))
        within = rows - np.repeat(row_start[tracks], length[tracks])
        frame = np.repeat(np.asarray(arrays["track_first_frame"])[tracks], length[tracks]) + within * step
        vehicle = np.repeat(np.asarray(arrays["track_vehicle_id"])[tracks], length[tracks])
        order = np.lexsort((frame, vehicle))
        details = {k: summary[k] for k in ("highd_recording", "driving_direction", "lane_markings_m") if k in summary}
        recordings.append(Recording(
            name=summary["name"], source=Path(summary["source"]), location=summary.get("location"),
            time_offset_ms=summary.get("time_offset_ms"), vehicle_id=vehicle[order], frame=frame[order],
            x_m=np.asarray(positions[rows[order], 0], np.float64), y_m=np.asarray(positions[rows[order], 1], np.float64),
            lane_id=np.asarray(lanes[rows[order]], np.int64), frame_rate_hz=int(summary.get("frame_rate_hz", 10)),
            frame_step=step, layout=summary.get("layout", "ngsim"), details=details,
        ))
    return recordings


def to_highd(recordings: list[Recording], out: Path, fps: int | None = None, both_directions: bool = False) -> list[dict]:
    """Write ``recordings`` into ``out`` as highD recordings 01, 02, ...; ``fps`` the output frame rate
    (None: each source's own). Recordings read from highD go back together, on their own carriageways;
    others each fill the lower carriageway, or with ``both_directions`` two by two both carriageways."""
    if not recordings:
        raise DedError("no recordings to write in highD's layout.")
    if fps is not None:
        fps = check_frame_rate(fps, "--fps")  # the rates ded's own reader reads back, no other
    groups: list[list[tuple[int, Recording]]] = []
    from_highd: dict[tuple, list[tuple[int, Recording]]] = {}
    others = []
    for recording in recordings:
        direction = recording.details.get("driving_direction") if recording.layout == "highd" else None
        if direction in (1, 2):
            key = (str(recording.source), recording.details.get("highd_recording"))
            if key not in from_highd:
                from_highd[key] = []
                groups.append(from_highd[key])
            from_highd[key].append((int(direction), recording))
        else:
            others.append(recording)
    pairs = [others[i:i + 2] for i in range(0, len(others), 2)] if both_directions else [[r] for r in others]
    groups += [[(2, pair[0]), *([(1, pair[1])] if len(pair) > 1 else [])] for pair in pairs]
    out = Path(out)
    _check_target(out, len(groups))
    written = []
    with atomic_directory(out) as folder:  # the recordings appear together, or not at all
        for number, group in enumerate(groups, start=1):
            rates = {r.frame_rate_hz for _, r in group}
            rate = fps or max(rates)
            ways, offset = [], 0
            for direction, recording in group:
                way = carriageway(recording, rate, direction, id_offset=0 if recording.layout == "highd" else offset)
                offset = int(way.vehicle.max()) if len(way.vehicle) else offset
                ways.append(way)
            summary = write_highd_recording(folder, number, ways, rate)
            summary["sources"] = [r.name for _, r in group]
            written.append(summary)
    return written


def _check_target(out: Path, count: int) -> None:
    """``out`` is absent, empty, or holds only the files of recordings 01..``count`` that this conversion
    writes again (then it is replaced whole); anything else in it (another recording, another file) is
    refused, never left beside the new recordings nor deleted."""
    if not out.exists():
        return
    if not out.is_dir():
        raise DedError(f"{out}: exists and is not a folder; give --out a folder for the highD recordings.")
    written = {f"{n:02d}_{kind}" for n in range(1, count + 1)
               for kind in ("tracks.csv", "tracksMeta.csv", "recordingMeta.csv", "highway.png")}
    other = sorted(p.name for p in out.iterdir() if p.name not in written and not p.name.startswith("."))
    if other:
        shown = ", ".join(other[:4]) + (f" and {len(other) - 4} more" if len(other) > 4 else "")
        raise DedError(f"{out}: holds {shown}, which this conversion ({count} recording(s)) would not write; "
                       "the folder is written as one unit, so choose a new or empty folder (or remove them).")
