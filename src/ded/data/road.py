"""The road ahead and behind each agent, lane by lane: a scene context any learned model can read.

Computed from a ``Batch`` alone (every agent of each scene at the anchor frame ``f``, whatever its
partition: PROTOCOL, scene context), for every agent of every scene at once. The agents of all
scenes are sorted once by (scene, lane, position along the road); an agent's leader, follower and
distance bins are binary searches in that order, with prefix sums for counts and speeds
(O(N log N) per scene instead of the N x N pairs; the pairwise definition is the tests' reference).

Lanes. The Batch carries each agent's ``Lane_ID`` at ``f`` (-1 where the file has none) and each
scene's lane model (``lane_edges``, ``lane_numbers``: its recording's lanes, ``ded.data.lanes``, measured
from the recording itself: its lane ids' lateral centres, highD's lane markings, or the troughs of the
density of its lateral positions). Where Lane_ID is unknown the lane is the model's lane at the agent's
lateral position, so that a file without lanes still gets lane-wise context, whatever its lateral
origin or lane width (no constant of NGSIM's road is assumed). "Lane - 1" is the lane of the next
lower number: to the left in NGSIM's numbering (and in highD's, turned to it). Mirroring a scene
(training augmentation) mirrors lanes with positions, so lane + 1 stays the lane towards larger x.

Speeds are last-step velocities, ``v = (p(f) - p(f - 0.2 s)) / 0.2 s`` (the CV rule); an agent with a
single history point has none and counts in densities and gaps but not in mean speeds.

``road_context(batch)`` gives each agent ``ROAD_CONTEXT_DIM`` numbers, in the order of
``ROAD_CONTEXT_NAMES``, each scaled to order one (the scale is in its name's table below):

| block | per | value | scale |
| --- | --- | --- | --- |
| mean speed | lane - 1, own lane, lane + 1 x 7 bins | mean v_y of the agents in the bin minus the agent's own v_y | / 10 m/s |
| density | the same 21 cells | agents in the bin per km of the bin's length | / 100 veh/km |
| empty | the same 21 cells | 1 where the bin holds no agent (its speed and density then read 0) | 1 |
| leader, follower | nearest same-lane agent ahead, behind | gap (m), its v_y minus own (m/s), 1 where there is none | / 100 m, / 10 m/s |

The bins along the road, ``dy = y_other - y_agent`` in metres, (low, high]: behind (-50, -25],
(-25, 0), ahead (0, 25], (25, 50], (50, 100], (100, 150], (150, 250]: the queue that will reach the
vehicle within 5 s is in the far bins (the road-ahead issue's measurement). Padding agents get zeros
and are never anyone's neighbour.

``road_context(batch, last_second=True)`` appends the same numbers for the scene as it was one
second earlier (every agent's position and last-step speed at f - 1 s, from the histories; lanes as
at f where Lane_ID is known, since the Batch carries Lane_ID at f only, else derived from the
position then), so that a queue's motion (a slowdown spreading back) is visible as a change, not
only its state; an agent with no point at f - 1 s gets zeros there (``model.road_context_last_second``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.units import HISTORY_POINTS, STEP_DT_S

# edges along the road, (low, high]; the bin (-BEHIND_GAP_M, 0] that holds the agent itself is skipped
BEHIND_GAP_M = 1e-3
CONTEXT_EDGES_M = (-50.0, -25.0, -BEHIND_GAP_M, 0.0, 25.0, 50.0, 100.0, 150.0, 250.0)
SELF_BIN = 2  # index of the skipped bin (-1 mm, 0]
CONTEXT_LANES = (-1, 0, 1)  # lane offsets: left, own, right
SPEED_SCALE_M_S = 10.0
DENSITY_SCALE_PER_KM = 100.0
GAP_SCALE_M = 100.0
_LAST = HISTORY_POINTS - 1  # index of the anchor point in a history
LAST_SECOND_S = 1.0  # how far back the optional second context looks (``road_context(..., last_second=True)``)


def _bin_label(low: float, high: float) -> str:
    def word(edge: float) -> str:
        return f"{abs(edge):.0f}"
    if high <= 0:
        return f"behind_{word(high)}_{word(low)}_m"
    return f"ahead_{word(low)}_{word(high)}_m"


_BINS = [(CONTEXT_EDGES_M[k], CONTEXT_EDGES_M[k + 1]) for k in range(len(CONTEXT_EDGES_M) - 1) if k != SELF_BIN]
_LANE_WORDS = {-1: "lane_minus_1", 0: "lane", 1: "lane_plus_1"}
ROAD_CONTEXT_NAMES: tuple[str, ...] = (
    *[f"{_LANE_WORDS[d]}_{_bin_label(lo, hi)}_speed" for d in CONTEXT_LANES for lo, hi in _BINS],
    *[f"{_LANE_WORDS[d]}_{_bin_label(lo, hi)}_density" for d in CONTEXT_LANES for lo, hi in _BINS],
    *[f"{_LANE_WORDS[d]}_{_bin_label(lo, hi)}_empty" for d in CONTEXT_LANES for lo, hi in _BINS],
    "leader_gap", "leader_speed_difference", "no_leader",
    "follower_gap", "follower_speed_difference", "no_follower",
)
ROAD_CONTEXT_DIM = len(ROAD_CONTEXT_NAMES)


def step_velocity(history: Tensor, valid: Tensor, index: int) -> Tensor:
    """(B, N, 2) m/s: ``(p[index] - p[index - 1]) / 0.2 s`` of history (B, N, 16, 2); NaN where either point is missing."""
    step = (history[:, :, index] - history[:, :, index - 1]) / STEP_DT_S
    known = (valid[:, :, index] & valid[:, :, index - 1])[..., None]
    return torch.where(known, step, torch.full_like(step, float("nan")))


def agent_lanes(batch: Batch, position: Tensor | None = None) -> Tensor:
    """(B, N) float: Lane_ID where known, else the scene's lane model's lane at the lateral position
    (module docstring): ``position`` (B, N, 2) relative to the scene origin, default the anchor's."""
    if batch.lane_edges is None or batch.lane_numbers is None:
        raise ValueError("a Batch without a lane model: build batches with ded.data.scenes.collate_scenes")
    position = batch.position if position is None else position
    x_m = position[..., 0].double() + batch.scene_origin[:, None, 0]  # (B, N) recording frame, m
    edges = batch.lane_edges.to(x_m)  # (B, E)
    index = torch.searchsorted(edges.contiguous(), x_m.contiguous(), right=True)  # (B, N) in 0 .. E
    derived = batch.lane_numbers.to(x_m).gather(1, index)
    return torch.where(batch.lane_id >= 0, batch.lane_id.double(), derived).to(batch.position.dtype)


class LaneOrder:
    """Every agent of a batch sorted by (scene, lane, position along the road): the neighbours ahead
    and behind and the distance bins of each agent by binary search, O(N log N) per scene.

    The sort key is ``scene * 1e9 + lane * 1e5 + y`` in float64 (y relative to the scene's origin,
    always within +-5e4 m; lanes within +-1e4), so one sorted vector holds every scene and lane,
    and a query ``key_i + d`` finds the agents of i's lane up to d metres ahead. Bins are
    (low, high] along the road, as the pairwise definition ``low < y_j - y_i <= high``. Padding gets
    an infinite key and sorts last, never matched.

    Args:
        y_m: (B, N) position along the road relative to the scene origin, m.
        lane: (B, N) lane numbers.
        speed: (B, N) longitudinal speed, m/s, NaN where unknown (such agents count as neighbours
            and in the bins' counts, but not in the bins' mean speeds).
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
        self.order = order  # the flat agent (scene * N + index) in each sorted slot
        usable = (present & ~speed.isnan()).flatten()[order]
        zero = self.sorted_key.new_zeros(1)
        self.present_before = torch.cat([zero, present.flatten()[order].double().cumsum(0)])  # (B N + 1,)
        self.count_before = torch.cat([zero, usable.double().cumsum(0)])  # usable agents before each slot
        self.speed_before = torch.cat([zero, torch.where(usable, speed.flatten()[order], 0.0).cumsum(0)])
        self.sorted_y = y_m.flatten()[order]
        self.sorted_speed = speed.flatten()[order]
        self.sorted_lane_key = (self.scene_key.expand_as(key) + lane * self.LANE_SPACING).flatten()[order]
        self.sorted_lane_key = torch.where(present.flatten()[order], self.sorted_lane_key, float("nan"))

    def _nearest(self, ahead: bool) -> tuple[Tensor, Tensor]:
        """The sorted slot of each agent's nearest agent ahead (or behind) (B N,) and whether it is one of
        the same scene and lane (B N,) bool."""
        query = self.key.flatten()
        slot = (torch.searchsorted(self.sorted_key, query, right=True) if ahead
                else torch.searchsorted(self.sorted_key, query, right=False) - 1)
        slot = slot.clamp(0, len(self.sorted_key) - 1)
        own_lane = (self.scene_key.expand_as(self.key) + self.lane * self.LANE_SPACING).flatten()
        return slot, (self.sorted_lane_key[slot] == own_lane) & (self.sorted_key[slot] != query)

    def neighbour(self, ahead: bool) -> tuple[Tensor, Tensor]:
        """(B, N) gap (m) to the nearest agent ahead (or behind) in the same lane and that agent's
        speed (m/s); NaN where there is none."""
        slot, found = self._nearest(ahead)
        gap = (self.sorted_y[slot] - self.y_m.flatten()).abs()
        nan = torch.full_like(gap, float("nan"))
        shape = self.key.shape
        return (torch.where(found, gap, nan).reshape(shape),
                torch.where(found, self.sorted_speed[slot], nan).reshape(shape))

    def neighbour_index(self, ahead: bool) -> Tensor:
        """(B, N) int64 the index (into N) of the agent ``neighbour`` measures, -1 where there is none."""
        slot, found = self._nearest(ahead)
        n = self.key.shape[1]
        return torch.where(found, self.order[slot] % n, -1).reshape(self.key.shape)

    def binned(self, edges_m: tuple[float, ...], lane_offsets: tuple[int, ...]) -> tuple[Tensor, Tensor]:
        """Per agent, lane offset and bin ``(edges_m[k], edges_m[k + 1]]``: the number of agents (B, N, L, K)
        and their mean speed (B, N, L, K) m/s (NaN where the bin holds no agent with a speed)."""
        edges = torch.tensor(edges_m, dtype=self.key.dtype, device=self.key.device)  # (K + 1,)
        offsets = torch.tensor(lane_offsets, dtype=self.key.dtype, device=self.key.device)  # (L,)
        base = self.scene_key + self.lane * self.LANE_SPACING + self.y_m  # (B, N), also for padding
        query = base[..., None, None] + offsets[:, None] * self.LANE_SPACING + edges  # (B, N, L, K + 1)
        slot = torch.searchsorted(self.sorted_key, query.flatten(), right=True).reshape(query.shape)
        present = self.present_before[slot].diff(dim=-1)  # (B, N, L, K) agents in (edge_k, edge_k+1]
        count = self.count_before[slot].diff(dim=-1)  # of them with a speed
        means = self.speed_before[slot].diff(dim=-1) / count  # 0 / 0 = NaN where empty
        return present, means


def check_road_context_switches(enabled: bool, last_second: bool) -> None:
    """A model config's two switches (``model.road_context``, ``model.road_context_last_second``) together."""
    if last_second and not enabled:
        raise ValueError("model.road_context_last_second needs model.road_context: true")


def road_context_dim(last_second: bool = False) -> int:
    """The width of ``road_context``'s rows: ``ROAD_CONTEXT_DIM``, twice that with the last second."""
    return ROAD_CONTEXT_DIM * (2 if last_second else 1)


def road_context(batch: Batch, last_second: bool = False) -> Tensor:
    """(B, N, road_context_dim(last_second)) float32: the road context of every agent (module docstring),
    zeros for padding. With ``last_second``, the same numbers one second before the anchor follow
    (``LAST_SECOND_S``: every agent's position and last-step speed at f - 1 s, lanes as at f where
    Lane_ID is known, else derived from the position then; an agent without that point gets zeros)."""
    now = _context_at(batch, _LAST)
    if not last_second:
        return now
    return torch.cat([now, _context_at(batch, _LAST - round(LAST_SECOND_S / STEP_DT_S))], dim=-1)


def _context_at(batch: Batch, index: int) -> Tensor:
    """The ``ROAD_CONTEXT_DIM`` numbers of every agent from the scene as it was at history point ``index``."""
    history = batch.history.float()
    valid = batch.history_valid & batch.agent_valid[..., None]
    speed = step_velocity(history, valid, index)[..., 1].double()  # (B, N) m/s, NaN where unknown
    if index == _LAST:  # the anchor: every agent of the scene, where it is
        present, position = batch.agent_valid, batch.position
    else:  # (B, N, 2) relative to the scene origin, at that earlier point
        present, position = valid[:, :, index], batch.position + batch.history[:, :, index]
    road = LaneOrder(position[..., 1].double(), agent_lanes(batch, position).double(), speed, present)
    count, means = road.binned(CONTEXT_EDGES_M, CONTEXT_LANES)  # (B, N, 3, 8)
    keep = [k for k in range(len(CONTEXT_EDGES_M) - 1) if k != SELF_BIN]
    count, means = count[..., keep], means[..., keep]  # (B, N, 3, 7)
    edges = torch.tensor(CONTEXT_EDGES_M, dtype=torch.float64, device=count.device)
    length_km = (edges[1:] - edges[:-1])[keep] / 1000.0  # (7,)
    own = torch.nan_to_num(speed, nan=0.0)[..., None, None]  # an agent without a speed compares with 0
    relative = torch.nan_to_num((means - own) / SPEED_SCALE_M_S, nan=0.0)
    density = count / length_km / DENSITY_SCALE_PER_KM
    empty = (count == 0).double()
    leader_gap, leader_speed = road.neighbour(ahead=True)
    follower_gap, follower_speed = road.neighbour(ahead=False)

    def pair(gap: Tensor, other_speed: Tensor) -> list[Tensor]:
        none = gap.isnan()
        difference = torch.nan_to_num((other_speed - own[..., 0, 0]) / SPEED_SCALE_M_S, nan=0.0)
        return [torch.where(none, 0.0, gap / GAP_SCALE_M), torch.where(none, 0.0, difference), none.double()]

    b, n = present.shape
    context = torch.cat([
        relative.reshape(b, n, -1), density.reshape(b, n, -1), empty.reshape(b, n, -1),
        torch.stack([*pair(leader_gap, leader_speed), *pair(follower_gap, follower_speed)], dim=-1),
    ], dim=-1)
    return torch.where(present[..., None], context, 0.0).float()


__all__ = ["LAST_SECOND_S", "ROAD_CONTEXT_DIM", "ROAD_CONTEXT_NAMES", "LaneOrder", "agent_lanes",
           "check_road_context_switches", "road_context", "road_context_dim", "step_velocity"]
