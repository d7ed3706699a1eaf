"""The hand-made features of the `gbt` baseline: the agent's own motion and the road ahead, per agent of a scene.

One vectorised function, ``scene_features``, computes every feature of every agent of a Batch at
once (no Python loop over agents or scenes): the agents of all scenes are sorted once by (scene,
lane, position along the road), and the leader, the follower and the distance bins of every agent
are binary searches in that order, with prefix sums for the bins' mean speeds (O(N log N) per scene
instead of the N x N pairs; the pairwise definition is the test's reference). Everything is observed
at or before the anchor frame ``f`` (PROTOCOL, scene context): each agent's history and the
positions and last-step speeds at ``f`` of every agent of the scene, whatever its partition.
Missing values are NaN (LightGBM treats NaN as missing natively): an empty distance bin, no
leader, a history too short for a difference.

Lanes: the Batch carries each agent's ``Lane_ID`` at the anchor frame (-1 where the file has none).
Where it is unknown the lane is derived from the lateral position in the recording's frame,
``floor(x / 3.66 m) + 1`` (NGSIM's 12 ft lanes numbered from the left edge, as ``Lane_ID``), per
agent, so that a file without lanes still gets lane-wise context. The two agree closely: on the
shared partial US-101 csv, where 69 % of the rows have no Lane_ID, the derived lane equals Lane_ID on
98.6 % of the rows that have one (99 %+ on lanes 1-5, 86 % on the auxiliary lane 6; the ramps, 7 and
8, are never derived), so agents with and without a Lane_ID are placed in one consistent set of
lanes. The streaming ``Predictor`` carries no Lane_ID: there every lane is derived. "Lane - 1" is the
lane of the next lower number, to the left in NGSIM's numbering.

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

    present = batch.agent_valid  # (B, N)
    road = _LaneOrder(batch.position[..., 1].double(), lane.double(), speed.double(), present)
    leader_gap, leader_speed = road.neighbour(ahead=True)
    follower_gap, _ = road.neighbour(ahead=False)
    bin_means = road.binned_mean_speed() - speed.double()[..., None]  # (B, N, 15) m/s
    own = torch.stack([speed, velocity[..., 0], acceleration, speed_minus_mean, lateral_shift, lane,
                       leader_gap.float(), (leader_speed - speed.double()).float(), follower_gap.float()],
                      dim=-1)  # (B, N, 9)
    features = torch.cat([own, bin_means.float()], dim=-1)  # (B, N, F)
    return torch.where(present[..., None], features, torch.full_like(features, nan))


class _LaneOrder:
    """Every agent of a batch sorted by (scene, lane, position along the road): the neighbours ahead
    and behind and the distance bins of each agent by binary search, O(N log N) per scene.

    The sort key is ``scene * 1e9 + lane * 1e5 + y`` in float64 (y relative to the scene's origin,
    always within +-5e4 m; lanes within +-1e4), so one sorted vector holds every scene and lane,
    and a query ``key_i + d`` finds the agents of i's lane up to d metres ahead. Bins are
    (low, high] along the road, as the pairwise definition ``low < y_j - y_i <= high``: agent i itself
    (dy = 0) is in none of them. Padding gets an infinite key and sorts last, never matched.

    Args:
        y_m: (B, N) position along the road relative to the scene origin, m.
        lane: (B, N) lane numbers.
        speed: (B, N) longitudinal speed, m/s, NaN where unknown (such agents count as neighbours
            for the gaps, but not in the bins' means).
        present: (B, N) bool, False for padding.
    """

    SCENE_SPACING = 1e9
    LANE_SPACING = 1e5

    def __init__(self, y_m: Tensor, lane: Tensor, speed: Tensor, present: Tensor) -> None:
        b = y_m.shape[0]
        self.scene_key = torch.arange(b, dtype=y_m.dtype, device=y_m.device)[:, None] * self.SCENE_SPACING  # (B, 1)
        self.lane, self.y_m, self.speed = lane, y_m, speed
        key = torch.where(present, self.scene_key + lane * self.LANE_SPACING + y_m, float("inf"))  # (B, N)
        self.key = key
        self.sorted_key, order = key.flatten().sort()  # (B N,)
        usable = (present & ~speed.isnan()).flatten()[order]
        zero = self.sorted_key.new_zeros(1)
        self.count_before = torch.cat([zero, usable.double().cumsum(0)])  # (B N + 1,) usable agents before each slot
        self.speed_before = torch.cat([zero, torch.where(usable, speed.flatten()[order], 0.0).cumsum(0)])
        self.sorted_y = y_m.flatten()[order]
        self.sorted_speed = speed.flatten()[order]
        self.sorted_lane_key = (self.scene_key.expand_as(key) + lane * self.LANE_SPACING).flatten()[order]
        self.sorted_lane_key = torch.where(present.flatten()[order], self.sorted_lane_key, float("nan"))

    def neighbour(self, ahead: bool) -> tuple[Tensor, Tensor]:
        """(B, N) gap (m) to the nearest agent ahead (or behind) in the same lane and that agent's
        speed (m/s); NaN where there is none."""
        query = self.key.flatten()
        slot = (torch.searchsorted(self.sorted_key, query, right=True) if ahead
                else torch.searchsorted(self.sorted_key, query, right=False) - 1)
        slot = slot.clamp(0, len(self.sorted_key) - 1)
        own_lane = (self.scene_key.expand_as(self.key) + self.lane * self.LANE_SPACING).flatten()
        found = (self.sorted_lane_key[slot] == own_lane) & (self.sorted_key[slot] != query)
        gap = (self.sorted_y[slot] - self.y_m.flatten()).abs()
        nan = torch.full_like(gap, float("nan"))
        shape = self.key.shape
        return (torch.where(found, gap, nan).reshape(shape),
                torch.where(found, self.sorted_speed[slot], nan).reshape(shape))

    def binned_mean_speed(self) -> Tensor:
        """(B, N, 7 + 4 + 4) m/s: the mean speed of the agents in each distance bin ahead, in the own
        lane (7 bins to 500 m), then lane - 1 and lane + 1 (4 bins to 150 m); NaN where a bin is empty."""
        edges = torch.tensor(OWN_LANE_BINS_M, dtype=self.key.dtype, device=self.key.device)  # (8,)
        offsets = torch.tensor([0.0, -1.0, 1.0], dtype=self.key.dtype, device=self.key.device)  # (3,) lane groups
        base = self.scene_key + self.lane * self.LANE_SPACING + self.y_m  # (B, N), also for padding
        query = base[..., None, None] + offsets[:, None] * self.LANE_SPACING + edges  # (B, N, 3, 8)
        slot = torch.searchsorted(self.sorted_key, query.flatten(), right=True).reshape(query.shape)
        count = self.count_before[slot].diff(dim=-1)  # (B, N, 3, 7) agents in (edge_k, edge_k+1]
        total = self.speed_before[slot].diff(dim=-1)
        means = total / count  # 0 / 0 = NaN where empty
        bins = ADJACENT_LANE_BINS
        return torch.cat([means[..., 0, :], means[..., 1, :bins], means[..., 2, :bins]], dim=-1)


__all__ = ["FEATURE_NAMES", "NUM_FEATURES", "agent_lanes", "scene_features", "step_velocity"]
