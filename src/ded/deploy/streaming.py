"""A streaming predictor for live traffic: frames of positions in, every agent's K modes out.

``Predictor(model, units=..., frame_rate_hz=...)`` states the feed's length unit (``"ft"``, NGSIM's, or
``"m"``) and frame rate (10 Hz NGSIM's, 25 Hz highD's, any whole multiple of 5 Hz up to 1000 Hz).
``update(frame, rows, time_s=None)`` takes one frame of ``(vehicle_id, x, y)``, ``(vehicle_id, x,
y, lane)`` or ``(vehicle_id, x, y, lane, length, width, vehicle_class)`` rows (NGSIM's axes: x across
the road, increasing to the right of travel, y along it; lane 1 the leftmost); ``predict()`` returns, for every agent on the road in the latest frame, K
modes with probabilities in the caller's frame and units, 0.2 .. 5 s ahead.

- Rates: frames are numbered at the stated rate. As the readers do, a feed faster than 10 Hz is
  thinned to the cache's grid (``ded.units.stored_frame_step``: every 5th frame of 25 Hz, counted
  ``thinned``), and the protocol's windows are taken at that rate. Where the caller gives a frame's
  ``time_s``, frames whose spacing disagrees with the stated rate are refused with a message.
- Lanes: a row's lane is used as the batch path uses a file's ``Lane_ID``; a row without one gets the
  lane of the road's lane model (``ded.data.lanes``), as the batch path derives it for a file without
  ``Lane_ID``. Give the model with ``lanes=``: a cache's (``cache.lane_models[i]``, what the batch path
  uses for that recording), one from highD's markings (``ded.data.lanes.from_markings``), or one of
  your road's; without it the Predictor estimates one from its own first minute of rows (the rows'
  lane ids where they carry them, else the density of their lateral positions: ``lane_model_of``),
  re-estimated at each prediction during that minute and fixed after it (``lane_model``).
- Sizes: a vehicle's length, width (caller's units) and class (NGSIM's v_Class) are those of the first
  row of its history, as the cache takes a track's from its first row (unknown where not given: the
  models that use them, ``idm``, then assume their fitted default, as for a file without them).
- Checks (``ded.deploy.stream_inputs``): frame numbers whole, 0 .. 2^31 - 1; vehicle ids whole;
  positions finite and within +-8192 m (kept to 1 mm as float32), else a ``DedError`` naming the
  frame and vehicle. A vehicle whose position jumps further than it can move in the frames since it
  was last seen (100 m/s: the readers' cut, ``ded.data.tracks.suspect_jump_m``) starts its history
  afresh (counted ``jumps``), as the cache cuts its track there.
- Agents enter and leave at will: a vehicle absent for more than ``forget_after_frames`` frames (1 s
  by default) is forgotten. An agent with less than 3 s of history is predicted from what there is
  and flagged (``full_history`` False). A frame older than the latest is late and dropped, a second
  copy of the latest is a duplicate and dropped, a jump in frame numbers leaves holes in every
  history; a vehicle that skips frames has holes in its own; each is counted in ``counts``. Memory is
  bounded: each vehicle keeps only the last 3 s of positions, and forgotten vehicles keep nothing.

Every scene is built by ``ded.data.scenes.build_scene``, the batch path's builder, so for an agent
with a full history the prediction is the batch path's (``ded predict`` on a file of the same rows,
one scene per batch) to float rounding, for every model, with the rows' lanes (the file's
``Lane_ID``) or without (the file without ``Lane_ID``): the scene, its lanes and the sampling noise,
keyed by (recording, vehicle, anchor time, seed), are the same (``tests/test_streaming.py``, every model of
the registry and both shipped models). A vehicle that skips frames is the exception: the cache cuts
its track at the gap, the Predictor keeps one history with holes.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ded.data.batch import SceneItem
from ded.data.lanes import LaneModel, lane_model_of, markings_in_recording_frame
from ded.data.scenes import build_scene, collate_scenes, window_offsets
from ded.data.tracks import SUSPECT_SPEED_M_S
from ded.deploy.stream_inputs import (
    DIMENSION_COLUMNS,
    UNITS,
    check_frame,
    check_rate,
    check_spacing,
    check_time,
    check_units,
    parse_rows,
)
from ded.errors import DedError
from ded.io import release_memory
from ded.models.base import TrajectoryModel
from ded.models.diffusion import SamplerChange
from ded.timing import summary_ms
from ded.units import FUTURE_POINTS, HISTORY_POINTS, STEP_DT_S, stored_frame_step

__all__ = ["UNITS", "Predictor", "StreamPrediction", "replay_recording", "stream_frames"]


@dataclass
class StreamPrediction:
    """The prediction made at one frame, in the caller's frame and units.

    ``modes`` (N, K, 25, 2) are absolute positions (x, y) at t = 0.2 .. 5 s; ``probs`` (N, K) sum to 1
    per agent, the most likely mode being the largest; ``full_history`` (N,) is False for an agent
    seen less than 3 s (predicted from what there is).
    """

    frame: int
    vehicle_id: np.ndarray
    modes: np.ndarray
    probs: np.ndarray
    full_history: np.ndarray
    t: np.ndarray = field(default_factory=lambda: np.arange(1, FUTURE_POINTS + 1) * STEP_DT_S)
    seconds: float = 0.0

    def most_likely(self) -> np.ndarray:
        """(N, 25, 2) the most likely mode of every agent."""
        return self.modes[np.arange(len(self.modes)), self.probs.argmax(axis=1)]


class Predictor:
    """Feed frames with ``update``, ask with ``predict`` (module docstring).

    Args:
        model: a trained model (``from_checkpoint`` loads one).
        units: the caller's length unit, ``"ft"`` (NGSIM) or ``"m"``.
        frame_rate_hz: the feed's frame rate (frame numbers count frames of this rate; 10: NGSIM).
        recording: the recording index in the noise keys (0, as for a file predicted alone).
        seed: the sampling noise's seed (as ``ded predict --seed``).
        forget_after_frames: a vehicle absent this many frames in a row is forgotten (None: 1 s of frames).
        lanes: the road's lane model (metres, whatever ``units``; the feed's lateral axis) (None: estimated from the first minute of rows).
        centre_positions: the feed's positions are the vehicles' centres (highD, tracks), not NGSIM's front bumper
            (what a model that resolves overlaps draws its footprints from).
    """

    LANE_ESTIMATE_S = 60.0  # without ``lanes``, the lane model comes from this first stretch of the feed

    def __init__(self, model: TrajectoryModel, units: str = "ft", frame_rate_hz: int = 10, recording: int = 0,
                 seed: int = 0, forget_after_frames: int | None = None, lanes: LaneModel | None = None,
                 centre_positions: bool = False) -> None:
        if lanes is not None and not isinstance(lanes, LaneModel):
            raise DedError(f"lanes must be a ded.data.lanes.LaneModel (or None), got {type(lanes).__name__}.")
        self.scale = check_units(units)
        self.frame_rate_hz = check_rate(frame_rate_hz)
        forget = self.frame_rate_hz if forget_after_frames is None else forget_after_frames
        if isinstance(forget, bool) or not isinstance(forget, int) or forget < 1:
            raise DedError(f"forget_after_frames must be a whole number of at least 1, got {forget_after_frames!r}.")
        self.model = model.eval()
        self.centre_positions = bool(centre_positions)
        self.units = units
        self.recording = recording
        self.seed = seed
        self.forget_after = forget
        self.step = stored_frame_step(self.frame_rate_hz)  # frames between kept frames (5 at 25 Hz)
        history_offsets, _ = window_offsets(self.frame_rate_hz)
        self.history_offsets = history_offsets  # (16,) frames before the anchor, at the feed's rate
        self.history_span = int(-history_offsets[0])  # 30 frames at 10 Hz, 75 at 25 Hz
        self.max_step_m = SUSPECT_SPEED_M_S / self.frame_rate_hz  # a vehicle moves at most this far per frame
        self._lanes = lanes
        self._lane_rows: list[tuple[np.ndarray, np.ndarray]] = []  # the first minute's (x m, lane) when estimating
        self._lane_first: int | None = None
        self._estimate: LaneModel | None = None
        self.latest: int | None = None
        self._received: tuple[int, float | None] | None = None  # the last frame received (kept or thinned), its time
        self._tracks: dict[int, deque] = {}  # vehicle -> deque of (frame, x_m float32, y_m float32, lane)
        self._last_seen: dict[int, int] = {}
        self._sizes: dict[int, np.ndarray] = {}  # vehicle -> (3,) length m, width m, class of its history's first row
        self.counts = {"frames": 0, "late": 0, "duplicate": 0, "thinned": 0, "missing_frames": 0, "vehicle_gaps": 0,
                       "jumps": 0, "entered": 0, "left": 0, "predictions": 0, "short_history_predictions": 0}

    @classmethod
    def from_checkpoint(cls, path: str | Path | None = None, sampler: SamplerChange | None = None,
                        **kwargs) -> Predictor:
        """A Predictor of the model in a checkpoint of ``ded train`` (the shipped model when ``path`` is
        None), its sampler changed by ``sampler`` (e.g. ``SamplerChange(num_samples=8)``); ``kwargs``
        go to the constructor."""
        from ded.models.checkpoint import load_model
        from ded.models.shipped import checkpoint_or_shipped

        model, _ = load_model(checkpoint_or_shipped(path), sampler)
        return cls(model, **kwargs)

    # ------------------------------------------------------------------ input
    def update(self, frame: int, rows, time_s: float | None = None) -> bool:
        """Add one frame: ``rows`` of (vehicle_id, x, y), (vehicle_id, x, y, lane) or (vehicle_id, x, y, lane, length,
        width, vehicle_class) as an (n, 3, 4 or 7) array, a sequence of them, or a DataFrame with columns
        vehicle_id, x, y (and lane, length, width, vehicle_class); ``time_s`` the frame's
        time stamp, checked against the stated rate where given. Returns False when the frame was dropped
        (late, duplicate, or thinned to the protocol's grid)."""
        frame = check_frame(frame)
        time_s = check_time(time_s, frame)
        ids, points, lanes, sizes = parse_rows(rows, frame, self.scale)
        if self._received is not None:
            last_frame, last_time = self._received
            if frame < last_frame:
                self.counts["late"] += 1
                return False
            if frame == last_frame:
                self.counts["duplicate"] += 1
                return False
            if time_s is not None and last_time is not None:
                check_spacing(frame, time_s, last_frame, last_time, self.frame_rate_hz)
        self._received = (frame, time_s)
        if frame % self.step:
            self.counts["thinned"] += 1
            return False
        if self.latest is not None and frame > self.latest + self.step:
            self.counts["missing_frames"] += (frame - self.latest) // self.step - 1
        self.latest = frame
        self.counts["frames"] += 1
        self._keep_for_lanes(frame, points, lanes)
        for vehicle, (x, y), lane, size in zip(ids.tolist(), points, lanes.tolist(), sizes, strict=True):
            track = self._tracks.get(vehicle)
            if track is None:
                track = self._tracks[vehicle] = deque()
                self.counts["entered"] += 1
            else:
                last_frame, last_x, last_y, _ = track[-1]
                if np.hypot(float(x) - float(last_x), float(y) - float(last_y)) > self.max_step_m * (frame - last_frame):
                    track.clear()  # an impossible jump: a new history, as the cache cuts a new track
                    self.counts["jumps"] += 1
                elif frame - self._last_seen[vehicle] > self.step:
                    self.counts["vehicle_gaps"] += 1
            if not track:
                self._sizes[vehicle] = size  # the first row's, as the cache takes a track's size
            track.append((frame, x, y, lane))
            while track and track[0][0] < frame - self.history_span:
                track.popleft()
            self._last_seen[vehicle] = frame
        for vehicle in [v for v, seen in self._last_seen.items() if frame - seen >= self.forget_after]:
            del self._tracks[vehicle], self._last_seen[vehicle], self._sizes[vehicle]
            self.counts["left"] += 1
        if self.counts["frames"] % 600 == 0:
            release_memory()  # every 600 kept frames: resident memory stays bounded however long the feed
        return True

    def _keep_for_lanes(self, frame: int, points: np.ndarray, lanes: np.ndarray) -> None:
        """The first minute's lateral positions and lanes, kept to estimate the lane model where none was given."""
        if self._lanes is not None:
            return
        self._lane_first = frame if self._lane_first is None else self._lane_first
        if frame - self._lane_first < self.LANE_ESTIMATE_S * self.frame_rate_hz and len(points):
            self._lane_rows.append((points[:, 0].astype(np.float64), lanes))
            self._estimate = None

    @property
    def lane_model(self) -> LaneModel | None:
        """The lanes rows without a lane are given: ``lanes`` as given, else the first minute's estimate
        (None before any row)."""
        if self._lanes is not None:
            return self._lanes
        if not self._lane_rows:
            return None
        if self._estimate is None:
            x = np.concatenate([x for x, _ in self._lane_rows])
            self._estimate = lane_model_of(x, np.concatenate([lane for _, lane in self._lane_rows]))
        return self._estimate

    # ------------------------------------------------------------------ output
    @property
    def agents(self) -> list[int]:
        """The vehicles on the road in the latest frame, by id."""
        return sorted(v for v, seen in self._last_seen.items() if seen == self.latest)

    def scene(self) -> SceneItem:
        """The latest frame as the scene the batch path builds (agents by vehicle id; ``build_scene``)."""
        if self.latest is None:
            raise DedError("no frame yet: call update(frame, rows) first.")
        frame = self.latest
        ids = self.agents
        n = len(ids)
        points = np.zeros((n, HISTORY_POINTS + FUTURE_POINTS, 2), np.float32)  # (N, 41, 2) m; no future
        valid = np.zeros((n, HISTORY_POINTS + FUTURE_POINTS), bool)
        lanes = np.full(n, -1, np.int64)
        for i, vehicle in enumerate(ids):
            track = {f: (x, y, lane) for f, x, y, lane in self._tracks[vehicle]}
            lanes[i] = track[frame][2]
            for j, offset in enumerate(self.history_offsets):
                if (p := track.get(frame + int(offset))) is not None:
                    points[i, j] = p[:2]
                    valid[i, j] = True
        sizes = np.array([self._sizes[vehicle] for vehicle in ids]).reshape(n, 3)
        return build_scene(points, valid, lane_id=lanes, partition=np.full(n, -1), vehicle_id=np.asarray(ids, np.int64),
                           track=np.arange(n), recording=self.recording, frame=frame, lane_model=self.lane_model,
                           frame_rate_hz=self.frame_rate_hz, length_m=sizes[:, 0], width_m=sizes[:, 1],
                           vehicle_class=np.where(np.isnan(sizes[:, 2]), -1, sizes[:, 2]),
                           centre_positions=self.centre_positions)

    def predict(self) -> StreamPrediction:
        """K modes for every agent on the road in the latest frame (module docstring)."""
        started = time.perf_counter()
        scene = self.scene()
        if scene.num_agents == 0:
            empty = np.zeros((0, 1, FUTURE_POINTS, 2))
            return StreamPrediction(int(scene.frame), np.zeros(0, np.int64), empty, np.zeros((0, 1)), np.zeros(0, bool))
        batch = collate_scenes([scene])
        full = batch.history_valid.all(dim=-1)  # (1, N)
        prediction = self.model.predict(batch, batch.agent_valid, noise_seed=self.seed)
        origin = (batch.scene_origin[0] + batch.position[0].double())  # (N, 2) m
        modes = (origin[:, None, None, :] + prediction.trajectories[0].double()).numpy() / self.scale
        k = prediction.num_modes
        probs = prediction.probs[0].double().numpy().reshape(-1, k)
        full_history = full[0].numpy()
        self.counts["predictions"] += len(full_history)
        self.counts["short_history_predictions"] += int((~full_history).sum())
        return StreamPrediction(int(scene.frame), scene.vehicle_id, modes, probs, full_history,
                                seconds=time.perf_counter() - started)

    def memory_points(self) -> int:
        """Positions held in memory (bounded by agents x 31)."""
        return sum(len(track) for track in self._tracks.values())


def stream_frames(table, frame_column: str = "frame_id", lanes: bool = False, sizes: bool = False):
    """(frame, rows) of a long table of (frame_id, vehicle_id, x, y[, lane][, length, width, vehicle_class]), in
    frame order (for replays and tests); the rows carry the lane column where ``lanes`` (NaN, not known, where
    only ``sizes``) and the size columns where ``sizes``."""
    order = np.argsort(table[frame_column].to_numpy(), kind="stable")
    table = table.iloc[order]
    columns = ["vehicle_id", "x", "y", *(["lane"] if lanes or sizes else []), *(DIMENSION_COLUMNS if sizes else ())]
    if sizes and not lanes:
        table = table.drop(columns="lane", errors="ignore")
    for frame, rows in table.groupby(frame_column, sort=True):
        yield int(frame), rows.reindex(columns=columns).to_numpy(dtype=np.float64 if sizes else None)


def _sizes_of(recording) -> list[np.ndarray]:
    """A recording's (R,) lengths, widths (m) and classes as row columns, NaN unknown (the cache's reading: a size
    not > 0 unknown); none where the file has none of them."""
    columns = [getattr(recording, name, None) for name in ("length_m", "width_m", "vehicle_class")]
    if all(c is None for c in columns):
        return []
    unknown = np.full(len(recording.x_m), np.nan)
    length, width, cls = (unknown if c is None else np.asarray(c, np.float64) for c in columns)
    with np.errstate(invalid="ignore"):
        return [np.where(length > 0, length, np.nan), np.where(width > 0, width, np.nan), cls]


def replay_recording(predictor: Predictor, recording, start: int | None = None, seconds: float | None = None,
                     every: int = 1, on_prediction=None) -> dict:
    """Stream ``recording`` (a ``ded.data.readers.Recording``, metres) through ``predictor`` frame by frame
    from ``start`` for ``seconds`` (all of it when None), predicting every ``every`` frames; returns the
    latency per predicted frame (update plus predict, ms: median, p90, p95, max), the agents per frame and the
    predictor's counts. ``on_prediction(StreamPrediction)`` is called with each prediction. The rows carry the
    file's lanes and vehicle sizes; a Predictor built without ``lanes`` gets the recording's own lane model, measured from all its
    rows as a cache measures it (``ded.data.lanes.lane_model_of``), for the rows without one."""
    if predictor.units != "m":
        raise DedError("replay_recording feeds metres (a Recording's unit): build the Predictor with units='m'.")
    rate = int(getattr(recording, "frame_rate_hz", 10))
    if rate != predictor.frame_rate_hz:
        raise DedError(f"{recording.name}: a {rate} Hz recording; build the Predictor with frame_rate_hz={rate}.")
    if predictor._lanes is None and predictor.latest is None:
        x_m = np.asarray(recording.x_m, np.float32).astype(np.float64)  # as the cache stores them
        predictor._lanes = lane_model_of(x_m, recording.lane_id, markings_in_recording_frame(recording.details))
    order = np.lexsort((recording.vehicle_id, recording.frame))
    frame, vehicle = recording.frame[order], recording.vehicle_id[order]
    rows = np.column_stack([recording.x_m, recording.y_m, recording.lane_id, *_sizes_of(recording)])[order]
    first = int(frame[0]) if start is None else int(start)
    last = int(frame[-1]) if seconds is None else first + int(round(seconds * rate)) - 1
    keep = (frame >= first) & (frame <= last)
    if not keep.any():
        raise DedError(f"{recording.name}: no rows between frames {first} and {last}; its frames run from "
                       f"{int(frame[0])} to {int(frame[-1])}.")
    frame, vehicle, rows = frame[keep], vehicle[keep], rows[keep]
    bounds = np.flatnonzero(np.diff(frame)) + 1
    starts, ends = np.concatenate([[0], bounds]), np.concatenate([bounds, [len(frame)]])
    latencies, agents = [], []
    for i, (lo, hi) in enumerate(zip(starts, ends, strict=True)):
        began = time.perf_counter()
        predictor.update(int(frame[lo]), np.column_stack([vehicle[lo:hi], rows[lo:hi]]))
        if i % every == every - 1:
            out = predictor.predict()
            latencies.append((time.perf_counter() - began) * 1000.0)  # update + predict: one lap over both
            agents.append(len(out.vehicle_id))
            if on_prediction is not None:
                on_prediction(out)
    figures = summary_ms(latencies) if latencies else None
    return {
        "recording": recording.name, "first_frame": int(frame[0]), "last_frame": int(frame[-1]),
        "frames": len(starts), "predicted_frames": len(latencies), "every": every,
        "agents_per_frame_median": float(np.median(agents)) if agents else 0.0,
        "agents_per_frame_max": int(max(agents)) if agents else 0,
        "latency_ms": {"median": figures["median_ms"], "p90": figures["p90_ms"], "p95": figures["p95_ms"],
                       "max": figures["max_ms"]} if figures else None,
        "counts": dict(predictor.counts),
        "memory_points": predictor.memory_points(),
    }
