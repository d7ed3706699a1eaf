"""The hand-made features of the `gbt` baseline: the agent's own motion and the road ahead, per agent of a scene.

One vectorised function, ``scene_features``, computes every feature of every agent of a Batch at
once from pairwise (B, N, N) tensors (no Python loop over agents or scenes). Everything is observed
at or before the anchor frame ``f`` (PROTOCOL, scene context): each agent's history and the
positions and last-step speeds at ``f`` of every agent of the scene, whatever its partition.
Missing values are NaN (LightGBM treats NaN as missing natively): an empty distance bin, no
leader, a history too short for a difference.

Lanes: the Batch carries each agent's ``Lane_ID`` at the anchor frame (-1 where the file has none).
Where it is unknown the lane is derived from the lateral position in the recording's frame,
``floor(x / 3.66 m) + 1`` (NGSIM's 12 ft lanes numbered from the left edge, as ``Lane_ID``), per
agent, so that a file without lanes still gets lane-wise context. "Lane - 1" is the lane of the
next lower number, to the left in NGSIM's numbering.

The features, in the order of ``FEATURE_NAMES`` (v is the last-step velocity
``(p(f) - p(f - 0.2 s)) / 0.2 s``, the CV rule; "ahead" is along the road, +y):

| name | unit | meaning |
| --- | --- | --- |
| ``speed_m_s`` | m/s | own longitudinal v_y |
| ``lateral_speed_m_s`` | m/s | own lateral v_x |
| ``acceleration_m_s2`` | m/s^2 | (v_y(f) - v_y(f - 1 s)) / 1 s |
| ``speed_minus_mean_3s_m_s`` | m/s | v_y(f) minus the mean longitudinal speed over the 3 s history |
| ``lateral_shift_3s_m`` | m | x(f) - x(f - 3 s) (a lane change under way) |
| ``lane`` | lane number | Lane_ID at f (or derived, see above) |
| ``leader_gap_m`` | m | distance to the nearest agent ahead in the same lane |
| ``leader_speed_difference_m_s`` | m/s | leader's v_y minus own v_y |
| ``follower_gap_m`` | m | distance to the nearest agent behind in the same lane |
| ``lane_ahead_LO_HI_m_s`` | m/s | mean v_y of same-lane agents LO < dy <= HI m ahead, minus own v_y; bins 0-25, 25-50, 50-100, 100-150, 150-250, 250-350, 350-500 |
| ``lane_minus_1_ahead_LO_HI_m_s`` | m/s | the same for lane - 1, bins up to 150 m |
| ``lane_plus_1_ahead_LO_HI_m_s`` | m/s | the same for lane + 1, bins up to 150 m |

The bins follow the measurement behind the model (the road-ahead issue: the mean speeds of the queue
50-250 m ahead explain much of the 5 s error that constant velocity leaves).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.units import DOWNSAMPLE, FRAME_DT_S, HISTORY_POINTS, STEP_DT_S

LANE_WIDTH_M = 12 * 0.3048  # NGSIM's nominal lane width, for lanes derived from the lateral position
OWN_LANE_BINS_M = (0.0, 25.0, 50.0, 100.0, 150.0, 250.0, 350.0, 500.0)  # edges of the same-lane bins ahead
ADJACENT_LANE_BINS = 4  # the adjacent lanes use the first four bins (0 .. 150 m)
ACCELERATION_WINDOW_S = 1.0  # the speed difference behind acceleration_m_s2
_LAST = HISTORY_POINTS - 1  # index of the anchor point in a history
_ONE_SECOND_BACK = _LAST - round(ACCELERATION_WINDOW_S / STEP_DT_S)  # index of f - 1 s


def _bin_names(prefix: str, count: int) -> list[str]:
    edges = OWN_LANE_BINS_M
    return [f"{prefix}_ahead_{edges[k]:.0f}_{edges[k + 1]:.0f}_m_s" for k in range(count)]


OWN_FEATURES = ("speed_m_s", "lateral_speed_m_s", "acceleration_m_s2", "speed_minus_mean_3s_m_s",
                "lateral_shift_3s_m", "lane", "leader_gap_m", "leader_speed_difference_m_s", "follower_gap_m")
FEATURE_NAMES: tuple[str, ...] = (
    *OWN_FEATURES,
    *_bin_names("lane", len(OWN_LANE_BINS_M) - 1),
    *_bin_names("lane_minus_1", ADJACENT_LANE_BINS),
    *_bin_names("lane_plus_1", ADJACENT_LANE_BINS),
)
NUM_FEATURES = len(FEATURE_NAMES)


def step_velocity(history: Tensor, valid: Tensor, index: int) -> Tensor:
    """(B, N, 2) m/s: ``(p[index] - p[index - 1]) / 0.2 s`` of history (B, N, 16, 2); NaN where either point is missing."""
    step = (history[:, :, index] - history[:, :, index - 1]) / STEP_DT_S
    known = (valid[:, :, index] & valid[:, :, index - 1])[..., None]
    return torch.where(known, step, torch.full_like(step, float("nan")))


def agent_lanes(batch: Batch) -> Tensor:
    """(B, N) float: Lane_ID where known, else the lane derived from the lateral position (module docstring)."""
    x_m = batch.position[..., 0].double() + batch.scene_origin[:, None, 0]  # (B, N) recording frame, m
    derived = torch.floor(x_m / LANE_WIDTH_M) + 1.0
    return torch.where(batch.lane_id >= 0, batch.lane_id.double(), derived).to(batch.position.dtype)


def scene_features(batch: Batch) -> Tensor:
    """(B, N, NUM_FEATURES) float32 features of every agent of every scene (FEATURE_NAMES; NaN = missing).

    Padding agents get NaN everywhere and are never anyone's neighbour.
    """
    history, valid = batch.history.float(), batch.history_valid & batch.agent_valid[..., None]  # (B, N, 16, 2), (B, N, 16)
    nan = float("nan")
    velocity = step_velocity(history, valid, _LAST)  # (B, N, 2) m/s at f
    speed = velocity[..., 1]  # (B, N) m/s
    earlier = step_velocity(history, valid, _ONE_SECOND_BACK)[..., 1]  # (B, N) m/s at f - 1 s
    acceleration = (speed - earlier) / ACCELERATION_WINDOW_S
    span_s = _LAST * DOWNSAMPLE * FRAME_DT_S  # 3 s from the first history point to the anchor
    full = valid[:, :, 0] & valid[:, :, _LAST]  # (B, N) the 3 s history is there
    mean_speed = (history[:, :, _LAST, 1] - history[:, :, 0, 1]) / span_s
    speed_minus_mean = torch.where(full, speed - mean_speed, torch.full_like(speed, nan))
    lateral_shift = torch.where(full, history[:, :, _LAST, 0] - history[:, :, 0, 0], torch.full_like(speed, nan))
    lane = agent_lanes(batch)  # (B, N)

    # pairs [b, i, j]: j seen from i
    n = batch.num_agents
    present = batch.agent_valid  # (B, N)
    pair = present[:, :, None] & present[:, None, :] & ~torch.eye(n, dtype=torch.bool, device=present.device)
    ahead_m = batch.position[:, None, :, 1] - batch.position[:, :, None, 1]  # (B, N, N) y_j - y_i, m
    lane_offset = lane[:, None, :] - lane[:, :, None]  # (B, N, N) lane_j - lane_i
    same_lane = pair & (lane_offset == 0)
    speed_j = speed[:, None, :].expand(-1, n, -1)  # (B, N, N)

    inf = torch.full_like(ahead_m, float("inf"))
    front = torch.where(same_lane & (ahead_m > 0), ahead_m, inf)  # (B, N, N)
    leader = front.argmin(dim=-1)  # (B, N)
    leader_gap = front.gather(-1, leader[..., None])[..., 0]
    follower_gap = torch.where(same_lane & (ahead_m < 0), -ahead_m, inf).amin(dim=-1)
    has_leader = torch.isfinite(leader_gap)
    leader_speed = speed.gather(1, leader)  # (B, N), NaN where the leader's speed is unknown
    leader_difference = torch.where(has_leader, leader_speed - speed, torch.full_like(speed, nan))
    leader_gap = torch.where(has_leader, leader_gap, torch.full_like(speed, nan))
    follower_gap = torch.where(torch.isfinite(follower_gap), follower_gap, torch.full_like(speed, nan))

    bin_means = _binned_relative_speed(ahead_m, lane_offset, pair & ~torch.isnan(speed_j), speed_j, speed)
    own = torch.stack([speed, velocity[..., 0], acceleration, speed_minus_mean, lateral_shift, lane,
                       leader_gap, leader_difference, follower_gap], dim=-1)  # (B, N, 9)
    features = torch.cat([own, bin_means], dim=-1).float()  # (B, N, F)
    return torch.where(present[..., None], features, torch.full_like(features, nan))


def _binned_relative_speed(ahead_m: Tensor, lane_offset: Tensor, usable: Tensor, speed_j: Tensor,
                           speed: Tensor) -> Tensor:
    """(B, N, 7 + 4 + 4) m/s: mean speed of the agents in each (lane, distance bin) minus the agent's own.

    ahead_m, lane_offset, usable, speed_j (B, N, N) over pairs [b, i, j]; speed (B, N). Each pair
    falls into one slot ``lane group * bins + bin`` (lane groups: same, lane - 1, lane + 1), its bin
    found by counting the edges below dy (what ``torch.bucketize`` computes, several times faster for
    8 edges on a CPU), and is summed there by one ``scatter_add_``; pairs outside every bin go to a
    discarded last slot.
    """
    edges = torch.tensor(OWN_LANE_BINS_M, dtype=ahead_m.dtype, device=ahead_m.device)
    bins = len(OWN_LANE_BINS_M) - 1
    bin_index = (ahead_m[..., None] > edges).sum(dim=-1) - 1  # (B, N, N) k where edge_k < dy <= edge_k+1
    group = torch.full_like(bin_index, -1)
    group = torch.where(lane_offset == 0, 0, group)
    group = torch.where(lane_offset == -1, 1, group)
    group = torch.where(lane_offset == 1, 2, group)
    in_bin = usable & (group >= 0) & (bin_index >= 0) & (bin_index < bins)
    discard = 3 * bins
    slot = torch.where(in_bin, group * bins + bin_index, torch.full_like(bin_index, discard))  # (B, N, N)
    shape = (*speed.shape, discard + 1)
    sums = speed.new_zeros(shape).scatter_add_(-1, slot, torch.where(in_bin, speed_j, 0.0))
    counts = speed.new_zeros(shape).scatter_add_(-1, slot, in_bin.to(speed.dtype))
    means = (sums / counts)[..., :discard] - speed[..., None]  # (B, N, 21); 0 / 0 = NaN where empty
    own, minus, plus = means[..., :bins], means[..., bins:bins + ADJACENT_LANE_BINS], means[..., 2 * bins:2 * bins + ADJACENT_LANE_BINS]
    return torch.cat([own, minus, plus], dim=-1)


__all__ = ["FEATURE_NAMES", "NUM_FEATURES", "agent_lanes", "scene_features", "step_velocity"]
