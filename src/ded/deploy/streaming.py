"""A streaming predictor for live traffic: frames of positions in, every agent's K modes out.

``Predictor.update(frame, rows)`` takes one 10 Hz frame of ``(vehicle_id, x, y)`` rows in the
caller's units (NGSIM's axes: x across the road, y along it); ``predict()`` returns, for every
agent on the road in the latest frame, K modes with probabilities in the caller's frame and units.
Agents enter and leave at will: a vehicle absent for more than ``forget_after_frames`` frames is
forgotten. An agent with less than 3 s of history is predicted from what there is and flagged
(``full_history`` False). A frame older than the latest is late and dropped, a second copy of the
latest is a duplicate and dropped, a jump in frame numbers leaves holes in every history; a vehicle
that skips frames has holes in its own; each is counted in ``counts``. Memory is bounded: each
vehicle keeps only the last 3 s of positions, and forgotten vehicles keep nothing.

For an agent with a full history the prediction is the batch path's (``ded predict`` on the same
frames, one scene per batch) to float rounding: the scene is built the same way and the sampling
noise is keyed by (recording, vehicle, frame, seed) in both.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ded.data.batch import SceneItem
from ded.data.scenes import HISTORY_OFFSETS, collate_scenes
from ded.errors import DedError
from ded.io import release_memory
from ded.models.base import TrajectoryModel
from ded.models.diffusion import SamplerChange
from ded.timing import summary_ms
from ded.units import FEET_TO_METRES, FUTURE_POINTS, HISTORY_FRAMES, HISTORY_POINTS, STEP_DT_S

UNITS = {"ft": FEET_TO_METRES, "m": 1.0}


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
        recording: the recording index in the noise keys (0, as for a file predicted alone).
        seed: the sampling noise's seed (as ``ded predict --seed``).
        forget_after_frames: a vehicle absent this many frames in a row is forgotten (default 10: 1 s).
    """

    def __init__(self, model: TrajectoryModel, units: str = "ft", recording: int = 0, seed: int = 0,
                 forget_after_frames: int = 10) -> None:
        if units not in UNITS:
            raise DedError(f"units {units!r}: expected one of {', '.join(UNITS)}.")
        if forget_after_frames < 1:
            raise DedError(f"forget_after_frames must be at least 1, got {forget_after_frames}.")
        self.model = model.eval()
        self.units = units
        self.scale = UNITS[units]
        self.recording = recording
        self.seed = seed
        self.forget_after = forget_after_frames
        self.latest: int | None = None
        self._tracks: dict[int, deque] = {}  # vehicle -> deque of (frame, x_m float32, y_m float32)
        self._last_seen: dict[int, int] = {}
        self.counts = {"frames": 0, "late": 0, "duplicate": 0, "missing_frames": 0, "vehicle_gaps": 0,
                       "entered": 0, "left": 0, "predictions": 0, "short_history_predictions": 0}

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
    def update(self, frame: int, rows) -> bool:
        """Add one frame: ``rows`` of (vehicle_id, x, y) as an (n, 3) array, a sequence of triples, or a
        DataFrame with columns vehicle_id, x, y. Returns False when the frame was dropped (late or duplicate)."""
        frame = int(frame)
        if self.latest is not None and frame < self.latest:
            self.counts["late"] += 1
            return False
        if self.latest is not None and frame == self.latest:
            self.counts["duplicate"] += 1
            return False
        ids, xy = self._parse(rows, frame)
        if self.latest is not None and frame > self.latest + 1:
            self.counts["missing_frames"] += frame - self.latest - 1
        self.latest = frame
        self.counts["frames"] += 1
        points = (xy * self.scale).astype(np.float32)  # metres, stored as the cache stores them
        for vehicle, (x, y) in zip(ids.tolist(), points, strict=True):
            track = self._tracks.get(vehicle)
            if track is None:
                track = self._tracks[vehicle] = deque()
                self.counts["entered"] += 1
            elif frame - self._last_seen[vehicle] > 1:
                self.counts["vehicle_gaps"] += 1
            track.append((frame, x, y))
            while track and track[0][0] < frame - HISTORY_FRAMES:
                track.popleft()
            self._last_seen[vehicle] = frame
        for vehicle in [v for v, seen in self._last_seen.items() if frame - seen >= self.forget_after]:
            del self._tracks[vehicle], self._last_seen[vehicle]
            self.counts["left"] += 1
        if self.counts["frames"] % 600 == 0:
            release_memory()  # once a minute of frames: resident memory stays bounded however long the feed
        return True

    def _parse(self, rows, frame: int) -> tuple[np.ndarray, np.ndarray]:
        if hasattr(rows, "columns"):  # a DataFrame
            missing = [c for c in ("vehicle_id", "x", "y") if c not in rows.columns]
            if missing:
                raise DedError(f"frame {frame}: missing column(s) {', '.join(missing)}; expected vehicle_id, x, y.")
            rows = rows[["vehicle_id", "x", "y"]].to_numpy()
        try:
            array = np.asarray(rows, dtype=np.float64)
        except (TypeError, ValueError):
            raise DedError(f"frame {frame}: rows must be numbers (vehicle_id, x, y).") from None
        if array.size == 0:
            return np.zeros(0, np.int64), np.zeros((0, 2))
        if array.ndim != 2 or array.shape[1] != 3:
            raise DedError(f"frame {frame}: rows must be (vehicle_id, x, y) triples, got shape {array.shape}.")
        if not np.isfinite(array).all():
            bad = int(np.argmax(~np.isfinite(array).all(axis=1)))
            raise DedError(f"frame {frame}: row {bad + 1} is not finite ({array[bad].tolist()}).")
        ids = array[:, 0]
        if (ids != np.round(ids)).any() or (ids < 0).any():
            raise DedError(f"frame {frame}: vehicle ids must be non-negative integers.")
        ids = ids.astype(np.int64)
        unique, first = np.unique(ids, return_index=True)
        if len(unique) != len(ids):
            dup = int(ids[np.setdiff1d(np.arange(len(ids)), first)[0]])
            raise DedError(f"frame {frame}: vehicle {dup} appears twice in one frame.")
        return ids, array[:, 1:]

    # ------------------------------------------------------------------ output
    @property
    def agents(self) -> list[int]:
        """The vehicles on the road in the latest frame, by id."""
        return sorted(v for v, seen in self._last_seen.items() if seen == self.latest)

    def scene(self) -> SceneItem:
        """The latest frame as the scene the batch path builds (agents by vehicle id)."""
        if self.latest is None:
            raise DedError("no frame yet: call update(frame, rows) first.")
        frame = self.latest
        ids = self.agents
        n = len(ids)
        history = np.zeros((n, HISTORY_POINTS, 2), np.float32)
        valid = np.zeros((n, HISTORY_POINTS), bool)
        anchor = np.zeros((n, 2), np.float64)
        for i, vehicle in enumerate(ids):
            points = {f: (x, y) for f, x, y in self._tracks[vehicle]}
            here = np.asarray(points[frame], np.float32)
            anchor[i] = here.astype(np.float64)
            for j, offset in enumerate(HISTORY_OFFSETS):
                if (p := points.get(frame + int(offset))) is not None:
                    history[i, j] = np.asarray(p, np.float32) - here
                    valid[i, j] = True
        return SceneItem(
            history=history, history_valid=valid,
            future=np.zeros((n, FUTURE_POINTS, 2), np.float32), future_valid=np.zeros((n, FUTURE_POINTS), bool),
            anchor_position=anchor, is_target=np.zeros(n, bool), partition=np.full(n, -1, np.int64),
            lane_id=np.full(n, -1, np.int64), vehicle_id=np.asarray(ids, np.int64), track=np.arange(n, dtype=np.int64),
            recording=np.int64(self.recording), frame=np.int64(frame),
        )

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


def stream_frames(table, frame_column: str = "frame_id"):
    """(frame, rows) of a long table of (frame_id, vehicle_id, x, y), in frame order (for replays and tests)."""
    order = np.argsort(table[frame_column].to_numpy(), kind="stable")
    table = table.iloc[order]
    for frame, rows in table.groupby(frame_column, sort=True):
        yield int(frame), rows[["vehicle_id", "x", "y"]].to_numpy()


def replay_recording(predictor: Predictor, recording, start: int | None = None, seconds: float | None = None,
                     every: int = 1, on_prediction=None) -> dict:
    """Stream ``recording`` (a ``ded.data.readers.Recording``, metres) through ``predictor`` frame by frame
    from ``start`` for ``seconds`` (all of it when None), predicting every ``every`` frames; returns the
    latency per predicted frame (update plus predict, ms: median, p90, p95, max), the agents per frame and the
    predictor's counts. ``on_prediction(StreamPrediction)`` is called with each prediction."""
    if predictor.units != "m":
        raise DedError("replay_recording feeds metres (a Recording's unit): build the Predictor with units='m'.")
    rate = getattr(recording, "frame_rate_hz", 10)
    if (rate, getattr(recording, "frame_step", 1)) != (10, 1):  # the predictor's frames are NGSIM's 0.1 s
        raise DedError(f"{recording.name}: a {rate} Hz recording; the streaming predictor takes 10 Hz frames (NGSIM's), "
                       "every frame.")
    order = np.lexsort((recording.vehicle_id, recording.frame))
    frame, vehicle = recording.frame[order], recording.vehicle_id[order]
    xy = np.column_stack([recording.x_m, recording.y_m])[order]
    first = int(frame[0]) if start is None else int(start)
    last = int(frame[-1]) if seconds is None else first + int(round(seconds * 10)) - 1
    keep = (frame >= first) & (frame <= last)
    if not keep.any():
        raise DedError(f"{recording.name}: no rows between frames {first} and {last}; its frames run from "
                       f"{int(frame[0])} to {int(frame[-1])}.")
    frame, vehicle, xy = frame[keep], vehicle[keep], xy[keep]
    bounds = np.flatnonzero(np.diff(frame)) + 1
    starts, ends = np.concatenate([[0], bounds]), np.concatenate([bounds, [len(frame)]])
    latencies, agents = [], []
    for i, (lo, hi) in enumerate(zip(starts, ends, strict=True)):
        began = time.perf_counter()
        predictor.update(int(frame[lo]), np.column_stack([vehicle[lo:hi], xy[lo:hi]]))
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
