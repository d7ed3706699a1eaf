"""Typed scenes: one ``SceneItem`` per anchor, padded into the ``Batch`` every model takes (PROTOCOL section 2)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

PARTITION_CODES = {"train": 0, "val": 1, "test": 2}


CENTRE_LAYOUTS = ("highd", "tracks")  # layouts whose position is the vehicle's centre; the others' is the front bumper

@dataclass
class SceneItem:
    """One scene of N agents at an anchor frame, as numpy: what ``SceneDataset`` yields and ``collate_scenes`` pads.

    All coordinates are metres, axis order (x lateral, y longitudinal). ``history`` and ``future`` are
    relative to each agent's own position at the anchor frame, ``anchor_position``, which is in the
    recording's frame.
    """

    history: np.ndarray  # (N, 16, 2) float32, agent-relative positions at f-30..f, m; 0 where not valid
    history_valid: np.ndarray  # (N, 16) bool
    future: np.ndarray  # (N, 25, 2) float32, agent-relative positions at f+2..f+50, m; 0 where not valid
    future_valid: np.ndarray  # (N, 25) bool
    anchor_position: np.ndarray  # (N, 2) float64, position at f in the recording frame, m
    is_target: np.ndarray  # (N,) bool: full history and full future (scored agents)
    partition: np.ndarray  # (N,) int64: 0 train, 1 val, 2 test (PARTITION_CODES)
    lane_id: np.ndarray  # (N,) int64, -1 where unknown
    vehicle_id: np.ndarray  # (N,) int64, as in the input file
    track: np.ndarray  # (N,) int64, index of the track segment in the dataset
    recording: np.int64  # index into the dataset's recordings
    frame: np.int64  # anchor frame (10 Hz frame number of the input file)
    length_m: np.ndarray | None = None  # (N,) float32 vehicle length, m, NaN unknown (None: all unknown)
    width_m: np.ndarray | None = None  # (N,) float32 vehicle width, m, NaN unknown
    vehicle_class: np.ndarray | None = None  # (N,) int64 NGSIM v_Class (1 motorcycle, 2 auto, 3 truck), -1 unknown
    lane_edges: np.ndarray | None = None  # (E,) float64, the recording's lane edges across the road, m
    lane_numbers: np.ndarray | None = None  # (E + 1,) float64, the lane between consecutive edges (ded.data.lanes);
    # None: the lanes of the scene's own known lane ids (collate_scenes), for scenes made by hand
    time_key: np.int64 | None = None  # the anchor's time in 0.1 s of the recording's clock (frame x 10 / rate):
    # the sampling noise's key (ded.models.noise), the same for the same traffic at any frame rate; None: frame
    centre_positions: bool = False  # the positions are the vehicles' centres (highD, tracks), not NGSIM's front bumper

    @property
    def num_agents(self) -> int:
        return len(self.track)


@dataclass
class Batch:
    """B scenes, each padded to N agents. Axis order of every 2-vector: (x lateral, y longitudinal).

    All coordinates are metres. ``history`` and ``future`` are relative to each agent's own
    position at the anchor frame; ``position`` is that position relative to the scene's
    ``scene_origin`` (the mean position of its agents), which is in the recording's frame.
    """

    history: Tensor  # (B, N, 16, 2) agent-relative positions at f-30..f, m; 0 where not valid
    history_valid: Tensor  # (B, N, 16) bool
    future: Tensor  # (B, N, 25, 2) agent-relative positions at f+2..f+50, m; 0 where not valid
    future_valid: Tensor  # (B, N, 25) bool
    position: Tensor  # (B, N, 2) position at f relative to scene_origin, m
    scene_origin: Tensor  # (B, 2) float64, recording frame, m
    agent_valid: Tensor  # (B, N) bool, False for padding
    is_target: Tensor  # (B, N) bool: full history and full future (scored agents)
    partition: Tensor  # (B, N) int64: 0 train, 1 val, 2 test (PARTITION_CODES)
    lane_id: Tensor  # (B, N) int64, -1 where unknown
    vehicle_id: Tensor  # (B, N) int64, as in the input file
    track: Tensor  # (B, N) int64, index of the track segment in the dataset, -1 for padding
    recording: Tensor  # (B,) int64, index into the dataset's recordings
    frame: Tensor  # (B,) int64, anchor frame (10 Hz frame number of the input file)
    length_m: Tensor | None = None  # (B, N) float32 vehicle length, m, NaN unknown (None: every one unknown)
    width_m: Tensor | None = None  # (B, N) float32 vehicle width, m, NaN unknown
    vehicle_class: Tensor | None = None  # (B, N) int64 NGSIM v_Class, -1 unknown
    lane_edges: Tensor | None = None  # (B, E) float64 each scene's lane edges across the road, recording frame, m;
    # +inf padding. A lane unknown in lane_id is lane_numbers[searchsorted(lane_edges, x)] (ded.data.road)
    lane_numbers: Tensor | None = None  # (B, E + 1) float64, the last number repeated over the padding
    time_key: Tensor | None = None  # (B,) int64 the anchor's time in 0.1 s (SceneItem.time_key); None: frame
    centre_positions: Tensor | None = None  # (B,) bool: SceneItem.centre_positions (None: every one NGSIM's front bumper)

    def lengths(self) -> Tensor:
        """(B, N) float32 vehicle lengths, m, NaN where unknown (all NaN for a batch without them)."""
        if self.length_m is None:
            return torch.full(self.agent_valid.shape, float("nan"), device=self.agent_valid.device)
        return self.length_m

    def widths(self) -> Tensor:
        """(B, N) float32 vehicle widths, m, NaN where unknown."""
        if self.width_m is None:
            return torch.full(self.agent_valid.shape, float("nan"), device=self.agent_valid.device)
        return self.width_m

    def classes(self) -> Tensor:
        """(B, N) int64 vehicle classes, -1 where unknown."""
        if self.vehicle_class is None:
            return torch.full(self.agent_valid.shape, -1, dtype=torch.int64, device=self.agent_valid.device)
        return self.vehicle_class

    @property
    def num_scenes(self) -> int:
        return self.history.shape[0]

    @property
    def num_agents(self) -> int:
        return self.history.shape[1]

    def target_mask(self, partition: str | None = None) -> Tensor:
        """(B, N) bool: the targets of ``partition`` ('train', 'val', 'test'; None or 'all' for every one)."""
        if partition is None or partition == "all":
            return self.is_target
        if partition not in PARTITION_CODES:
            raise ValueError(f"unknown partition {partition!r}; expected one of train, val, test, all")
        return self.is_target & (self.partition == PARTITION_CODES[partition])

    def neighbour_mask(self, longitudinal_m: float = 30.0, lateral_m: float = 8.0) -> Tensor:
        """(B, N, N) bool: [b, i, j] is True when agent j is inside agent i's window (j != i).

        The window is +-``longitudinal_m`` along the road and +-``lateral_m`` across it, around
        agent i's position at the anchor; ``float('inf')`` for both gives the full scene graph.
        """
        offset = self.position[:, None, :, :] - self.position[:, :, None, :]  # (B, N, N, 2) j - i
        inside = (offset[..., 0].abs() <= lateral_m) & (offset[..., 1].abs() <= longitudinal_m)
        valid = self.agent_valid[:, :, None] & self.agent_valid[:, None, :]
        eye = torch.eye(self.num_agents, dtype=torch.bool, device=self.position.device)
        return inside & valid & ~eye

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        """A copy with every tensor on ``device`` (scene_origin stays float64); ``non_blocking`` as
        torch's (Lightning passes it when it moves a pinned batch to a GPU)."""
        return Batch(**{f.name: _move(getattr(self, f.name), lambda t: t.to(device, non_blocking=non_blocking))
                        for f in fields(self)})

    def pin_memory(self) -> Batch:
        """A copy in page-locked memory (the DataLoader calls it with ``pin_memory=True``)."""
        return Batch(**{f.name: _move(getattr(self, f.name), lambda t: t.pin_memory()) for f in fields(self)})


def _move(value: Tensor | None, how) -> Tensor | None:
    """``how(value)`` for a tensor, None (an optional field left out) as it is."""
    return None if value is None else how(value)
