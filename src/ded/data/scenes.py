"""Scenes built per batch from the cache: every agent present at an anchor frame (PROTOCOL section 2)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ded.data.batch import CENTRE_LAYOUTS, PARTITION_CODES, Batch, SceneItem
from ded.data.cache import TrajectoryCache
from ded.data.lanes import LaneModel, from_density, from_lane_ids
from ded.errors import DedError
from ded.units import FRAME_RATE_HZ, FUTURE_POINTS, HISTORY_POINTS, frames_per_step


def window_offsets(frame_rate_hz: int) -> tuple[np.ndarray, np.ndarray]:
    """The history (16,) and future (25,) frame offsets from an anchor at ``frame_rate_hz``: every
    ``frames_per_step`` frames (f-30 .. f and f+2 .. f+50 at 10 Hz; f-75 .. f and f+5 .. f+125 at 25 Hz)."""
    per_point = frames_per_step(frame_rate_hz)
    return (np.arange(-(HISTORY_POINTS - 1), 1) * per_point, np.arange(1, FUTURE_POINTS + 1) * per_point)


HISTORY_OFFSETS, FUTURE_OFFSETS = window_offsets(FRAME_RATE_HZ)  # NGSIM's 10 Hz: (16,) f-30 .. f, (25,) f+2 .. f+50


def partition_codes(partition: str) -> tuple[int, ...]:
    """Codes of ``partition`` ('train', 'val', 'test', or 'all')."""
    if partition == "all":
        return tuple(PARTITION_CODES.values())
    if partition not in PARTITION_CODES:
        raise DedError(f"unknown partition {partition!r}; expected one of train, val, test, all.")
    return (PARTITION_CODES[partition],)


class SceneDataset(Dataset):
    """One ``SceneItem`` per anchor: the arrays of every agent present at that frame, as numpy.

    Args:
        cache: the prepared data.
        partition: anchors are the frames where some agent of this partition is a target
            ('train', 'val', 'test', 'all').
        stride: keep anchors whose frame number is divisible by this.
        require_future: False selects anchors where some agent merely has a full history
            (prediction on data without a future).
        max_scenes: keep an evenly spaced subset of at most this many anchors (None: all).
    """

    def __init__(
        self,
        cache: TrajectoryCache,
        partition: str = "all",
        stride: int = 1,
        require_future: bool = True,
        max_scenes: int | None = None,
    ) -> None:
        if stride < 1:
            raise DedError(f"the anchor stride must be a positive integer, got {stride}.")
        self.cache = cache
        self.partition = partition
        self.stride = stride
        arrays = cache.arrays
        self.positions = arrays["positions"]
        self.lane = arrays["lane_id"]
        self.row_start = np.asarray(arrays["track_row_start"])
        self.first = np.asarray(arrays["track_first_frame"])
        self.length = np.asarray(arrays["track_length"])
        self.vehicle = np.asarray(arrays["track_vehicle_id"])
        self.track_partition = np.asarray(arrays["track_partition"])
        self.track_length_m = np.asarray(arrays["track_length_m"])
        self.track_width_m = np.asarray(arrays["track_width_m"])
        self.track_class = np.asarray(arrays["track_class"])
        self.frame_offsets = np.asarray(arrays["frame_offsets"])
        self.frame_tracks = arrays["frame_tracks"]
        key_rec = np.asarray(arrays["frame_key_recording"])
        key_frame = np.asarray(arrays["frame_key_frame"])
        self._keys = key_rec * (1 << 40) + key_frame
        tracks = cache.tracks
        self.frame_step = tracks.step  # (N_rec,) frames between a track's rows
        self.offsets = [np.concatenate(window_offsets(int(rate))) for rate in tracks.rate]  # per recording (41,)
        self.lane_models = cache.lane_models  # per recording (ded.data.lanes)
        self.rates = [int(rate) for rate in tracks.rate]  # per recording, Hz
        self.centre = [r.get("layout", "ngsim") in CENTRE_LAYOUTS for r in cache.meta["recordings"]]  # per recording
        self.anchor_recording, self.anchor_frame = cache.tracks.anchors(
            partition_codes(partition), stride, require_future=require_future
        )
        if max_scenes is not None and len(self.anchor_frame) > max_scenes:
            pick = np.linspace(0, len(self.anchor_frame) - 1, max_scenes).round().astype(np.int64)
            self.anchor_recording, self.anchor_frame = self.anchor_recording[pick], self.anchor_frame[pick]

    def __len__(self) -> int:
        return len(self.anchor_frame)

    def __getitem__(self, index: int) -> SceneItem:
        recording, frame = int(self.anchor_recording[index]), int(self.anchor_frame[index])
        k = int(np.searchsorted(self._keys, recording * (1 << 40) + frame))
        tracks = np.asarray(self.frame_tracks[self.frame_offsets[k] : self.frame_offsets[k + 1]])
        first, length = self.first[tracks], self.length[tracks]  # (N,)
        offsets, step = self.offsets[recording], int(self.frame_step[recording])  # (41,) frames, frames per row
        since_first = frame - first[:, None] + offsets[None, :]  # (N, 41) frames after each track's first
        local = since_first // step  # (N, 41) row inside each track (offsets are whole rows: see window_offsets)
        valid = (since_first >= 0) & (local < length[:, None])
        rows = self.row_start[tracks][:, None] + np.clip(local, 0, length[:, None] - 1)
        points = np.asarray(self.positions[rows.ravel()], dtype=np.float32).reshape(*rows.shape, 2)
        anchor_rows = self.row_start[tracks] + (frame - first) // step
        return build_scene(points, valid, lane_id=np.asarray(self.lane[anchor_rows]),
                           partition=self.track_partition[tracks], vehicle_id=self.vehicle[tracks], track=tracks,
                           recording=recording, frame=frame, lane_model=self.lane_models[recording],
                           frame_rate_hz=self.rates[recording],
                           length_m=self.track_length_m[tracks], width_m=self.track_width_m[tracks],
                           vehicle_class=self.track_class[tracks], centre_positions=self.centre[recording])


def build_scene(points: np.ndarray, valid: np.ndarray, lane_id: np.ndarray, partition: np.ndarray,
                vehicle_id: np.ndarray, track: np.ndarray, recording: int, frame: int,
                lane_model: LaneModel | None, frame_rate_hz: int = FRAME_RATE_HZ,
                length_m: np.ndarray | None = None, width_m: np.ndarray | None = None,
                vehicle_class: np.ndarray | None = None, centre_positions: bool = False) -> SceneItem:
    """The one scene builder of every path (the cache's ``SceneDataset``, the streaming ``Predictor``).

    ``points`` (N, 41, 2) float32 m in the recording's frame at the 16 history and 25 future points of
    ``frame`` (the anchor is point 15), ``valid`` (N, 41) bool; ``lane_id`` (N,) each agent's lane at the
    anchor (-1 unknown: ``ded.data.road`` derives it from the position with ``lane_model``, the recording's
    lanes, the same way on every path); ``partition`` (N,) codes (-1 none); ``vehicle_id`` and ``track`` (N,);
    ``frame_rate_hz`` the rate ``frame`` counts in (the noise is keyed by the anchor's time, not its frame number);
    ``length_m``, ``width_m`` (N,) m, NaN unknown, and ``vehicle_class`` (N,), -1 unknown (None: all unknown);
    ``centre_positions``: the positions are the vehicles' centres (highD, tracks files), not NGSIM's front bumper.
    """
    edges, numbers = lane_model.arrays() if lane_model is not None else (None, None)
    n_history = HISTORY_POINTS
    anchor = points[:, n_history - 1]  # (N, 2) position at f, m
    relative = np.where(valid[..., None], points - anchor[:, None], 0.0).astype(np.float32)
    return SceneItem(
        history=relative[:, :n_history],
        history_valid=valid[:, :n_history],
        future=relative[:, n_history:],
        future_valid=valid[:, n_history:],
        anchor_position=anchor.astype(np.float64),
        is_target=valid.all(axis=1),
        partition=np.asarray(partition).astype(np.int64),
        lane_id=np.asarray(lane_id).astype(np.int64),
        vehicle_id=np.asarray(vehicle_id).astype(np.int64),
        track=np.asarray(track).astype(np.int64),
        recording=np.int64(recording),
        frame=np.int64(frame),
        lane_edges=edges,
        lane_numbers=numbers,
        time_key=np.int64(anchor_time_key(frame, frame_rate_hz)),
        length_m=None if length_m is None else np.asarray(length_m).astype(np.float32),
        width_m=None if width_m is None else np.asarray(width_m).astype(np.float32),
        vehicle_class=None if vehicle_class is None else np.asarray(vehicle_class).astype(np.int64),
        centre_positions=bool(centre_positions),
    )


def anchor_time_key(frame: int, frame_rate_hz: int) -> int:
    """An anchor's time in 0.1 s (``STRIDE_UNIT_S``) of its recording's clock: ``frame`` at 10 Hz, ``frame / 2.5``
    at 25 Hz (anchors lie on the kept 0.1 s or 0.2 s grid, so the time is a whole number of tenths)."""
    tenths = int(frame) * FRAME_RATE_HZ
    if tenths % frame_rate_hz:
        raise DedError(f"frame {frame} at {frame_rate_hz} Hz is not on the 0.1 s grid of anchors.")
    return tenths // frame_rate_hz


def scene_lanes(scene: SceneItem) -> tuple[np.ndarray, np.ndarray]:
    """A scene's lane model as (edges (E,), numbers (E + 1,)): its recording's, or for a scene made by hand
    without one, the lanes of its agents' known lane ids (their lateral positions' density where none is known)."""
    if scene.lane_edges is not None:
        return scene.lane_edges, scene.lane_numbers
    x = scene.anchor_position[:, 0]
    model = from_lane_ids(x, scene.lane_id, min_rows=1) if len(x) else None
    if model is None:
        model = from_density(x) if len(x) else LaneModel((1,), (0.0,), (3.5,), (), "density")
    return model.arrays()


def collate_scenes(scenes: Sequence[SceneItem]) -> Batch:
    """Pad scenes to the largest agent count and stack them into a Batch."""
    n_max = max(s.num_agents for s in scenes)
    b = len(scenes)

    def padded(name: str, fill, dtype) -> np.ndarray:  # (B, N_max, ...) of the field ``name`` (None: ``fill``)
        first = next((getattr(s, name) for s in scenes if getattr(s, name) is not None), np.zeros(0))
        out = np.full((b, n_max, *first.shape[1:]), fill, dtype=dtype)
        for i, scene in enumerate(scenes):
            values = getattr(scene, name)
            if values is not None:
                out[i, : len(values)] = values
        return out

    anchor = padded("anchor_position", 0.0, np.float64)  # (B, N, 2) recording frame, m
    agent_valid = np.zeros((b, n_max), dtype=bool)
    for i, scene in enumerate(scenes):
        agent_valid[i, : scene.num_agents] = True
    count = agent_valid.sum(axis=1, keepdims=True)  # (B, 1)
    origin = (anchor * agent_valid[..., None]).sum(axis=1) / count  # (B, 2) mean agent position
    position = np.where(agent_valid[..., None], anchor - origin[:, None], 0.0)
    lanes = [scene_lanes(scene) for scene in scenes]
    e_max = max(len(edges) for edges, _ in lanes)
    lane_edges = np.full((b, e_max), np.inf)  # (B, E) m, +inf padding
    lane_numbers = np.zeros((b, e_max + 1))  # (B, E + 1)
    for i, (edges, numbers) in enumerate(lanes):
        lane_edges[i, : len(edges)] = edges
        lane_numbers[i] = np.concatenate([numbers, np.full(e_max + 1 - len(numbers), numbers[-1])])
    return Batch(
        history=torch.from_numpy(padded("history", 0.0, np.float32)),
        history_valid=torch.from_numpy(padded("history_valid", False, bool)),
        future=torch.from_numpy(padded("future", 0.0, np.float32)),
        future_valid=torch.from_numpy(padded("future_valid", False, bool)),
        position=torch.from_numpy(position.astype(np.float32)),
        scene_origin=torch.from_numpy(origin),
        agent_valid=torch.from_numpy(agent_valid),
        is_target=torch.from_numpy(padded("is_target", False, bool)),
        partition=torch.from_numpy(padded("partition", -1, np.int64)),
        lane_id=torch.from_numpy(padded("lane_id", -1, np.int64)),
        vehicle_id=torch.from_numpy(padded("vehicle_id", -1, np.int64)),
        track=torch.from_numpy(padded("track", -1, np.int64)),
        recording=torch.tensor([int(s.recording) for s in scenes], dtype=torch.int64),
        frame=torch.tensor([int(s.frame) for s in scenes], dtype=torch.int64),
        length_m=torch.from_numpy(padded("length_m", np.nan, np.float32)),
        width_m=torch.from_numpy(padded("width_m", np.nan, np.float32)),
        vehicle_class=torch.from_numpy(padded("vehicle_class", -1, np.int64)),
        lane_edges=torch.from_numpy(lane_edges),
        lane_numbers=torch.from_numpy(lane_numbers),
        time_key=(torch.tensor([int(s.time_key) for s in scenes], dtype=torch.int64)
                  if all(s.time_key is not None for s in scenes) else None),
        centre_positions=torch.tensor([bool(s.centre_positions) for s in scenes], dtype=torch.bool),
    )


def default_workers(accelerator_is_gpu: bool, cpu_count: int | None = None) -> int:
    """Loader worker processes for ``train.num_workers = -1`` (auto).

    On a CPU run none: the loader builds scenes far faster than a model consumes them on the same
    cores (benchmarks/out/loader-throughput.json: docs/results.md, "Scale"), and a worker would take a
    core from the training threads. On a GPU run the model consumes scenes many times faster than one
    CPU core builds them, so half the cores, at most 8, leaving the rest to the main process.
    """
    import os

    cores = cpu_count or os.cpu_count() or 1
    return min(8, max(1, cores // 2)) if accelerator_is_gpu else 0


class ShardSampler(torch.utils.data.Sampler[int]):
    """Scenes ``rank, rank + world, ...`` of a dataset, in order, nothing repeated: one process's share
    of an evaluation, so that the shares of every process together are each scene exactly once
    (torch's DistributedSampler pads with repeats, which would count some targets twice)."""

    def __init__(self, length: int, rank: int, world: int) -> None:
        if not 0 <= rank < world:
            raise DedError(f"rank {rank} is outside a world of {world} processes.")
        self.indices = range(rank, length, world)

    def __iter__(self):
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def scene_loader(
    dataset: SceneDataset,
    batch_size: int = 16,
    shuffle: bool = False,
    num_workers: int = 0,
    seed: int = 0,
    shard: tuple[int, int] | None = None,
    pin_memory: bool = False,
) -> DataLoader:
    """A DataLoader of Batches over the scenes of ``dataset`` (seeded when shuffling).

    ``shard = (rank, world)`` gives one of ``world`` processes its share: when shuffling, torch's
    DistributedSampler (every process the same number of scenes, reshuffled each epoch by the
    seed and the epoch, which Lightning sets); otherwise a ``ShardSampler`` (each scene exactly once
    over all processes). ``pin_memory`` pins each batch for fast copies to a GPU.
    """
    sampler = None
    if shard is not None and shard[1] > 1:
        rank, world = shard
        sampler = (torch.utils.data.DistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=True,
                                                       seed=seed, drop_last=True)
                   if shuffle else ShardSampler(len(dataset), rank, world))
    generator = torch.Generator().manual_seed(seed) if shuffle and sampler is None else None
    return DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=shuffle and sampler is None,
        sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate_scenes,
        generator=generator,
        persistent_workers=num_workers > 0,
        pin_memory=pin_memory,
    )
