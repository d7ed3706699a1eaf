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

Lanes, speeds and the sorted order that finds neighbours and bins are the data layer's road
context (``ded.data.road``: Lane_ID where known, else the recording's lane model's lane at the lateral position; the
streaming ``Predictor`` uses the lanes of its rows the same way).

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

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.data.road import LaneOrder, agent_lanes, step_velocity
from ded.units import DOWNSAMPLE, FRAME_DT_S, HISTORY_POINTS, STEP_DT_S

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


def scene_features(batch: Batch) -> Tensor:
    """(B, N, NUM_FEATURES) float32 features of every agent of every scene (FEATURE_NAMES; NaN = missing).

    Padding agents get NaN everywhere and are never anyone's neighbour.
    """
    return _features(batch, leaders=False)[0]


def scene_features_and_leaders(batch: Batch) -> tuple[Tensor, Tensor]:
    """``scene_features`` and (B, N) int64 each agent's leader: the index (into N) of the agent that
    ``leader_gap_m`` measures, -1 where there is none."""
    features, leader = _features(batch, leaders=True)
    return features, leader


def _features(batch: Batch, leaders: bool) -> tuple[Tensor, Tensor | None]:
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
    road = LaneOrder(batch.position[..., 1].double(), lane.double(), speed.double(), present)
    leader_gap, leader_speed = road.neighbour(ahead=True)
    follower_gap, _ = road.neighbour(ahead=False)
    _, means = road.binned(OWN_LANE_BINS_M, (0, -1, 1))  # (B, N, 3, 7) m/s
    bins = ADJACENT_LANE_BINS
    bin_means = torch.cat([means[..., 0, :], means[..., 1, :bins], means[..., 2, :bins]], dim=-1)
    bin_means = bin_means - speed.double()[..., None]  # (B, N, 15) m/s
    own = torch.stack([speed, velocity[..., 0], acceleration, speed_minus_mean, lateral_shift, lane,
                       leader_gap.float(), (leader_speed - speed.double()).float(), follower_gap.float()],
                      dim=-1)  # (B, N, 9)
    features = torch.cat([own, bin_means.float()], dim=-1)  # (B, N, F)
    features = torch.where(present[..., None], features, torch.full_like(features, nan))
    return features, road.neighbour_index(ahead=True) if leaders else None


# ----------------------------------------------------------------- the scene's rounds (``GBTConfig.scene_rounds``)
LEADER_FEATURE_NAMES = tuple(f"leader_{name}" for name in FEATURE_NAMES)  # the leader's own features
FUTURE_SECONDS = (1, 2, 3, 4, 5)
FUTURE_STEPS = tuple(round(t / STEP_DT_S) for t in FUTURE_SECONDS)  # 5, 10, .., 25
LEADER_FUTURE_NAMES = (*(f"leader_predicted_residual_y_{t}s_m" for t in FUTURE_SECONDS),
                       *(f"leader_gap_at_own_cv_{t}s_m" for t in FUTURE_SECONDS))


def design_names(leader_features: bool, reads_leader_future: bool) -> tuple[str, ...]:
    """The feature names of a round's trees: the agent's, its leader's (``leader_features``) and, from the
    second round on, the leader's future as the round before predicted it."""
    return (*FEATURE_NAMES, *(LEADER_FEATURE_NAMES if leader_features else ()),
            *(LEADER_FUTURE_NAMES if reads_leader_future else ()))


@dataclass
class SceneRows:
    """Every present agent of a set of scenes as one row: its features, its leader's row (-1: none) and
    its position along the road in its scene's frame."""

    features: np.ndarray  # (P, NUM_FEATURES) float64, NaN = missing
    leader: np.ndarray  # (P,) int64 row of the leader in these rows, -1 where there is none
    y_m: np.ndarray  # (P,) float64 position along the road at the anchor, m
    recording: np.ndarray | None = None  # (P,) int64 the scene's recording (what the cross-fitting folds by)
    frame: np.ndarray | None = None  # (P,) int64 the scene's anchor frame


def scene_rows(batch: Batch) -> tuple[SceneRows, Tensor]:
    """The batch's present agents as rows (scene by scene, in index order) and the (B, N) mask of them."""
    features, leader = scene_features_and_leaders(batch)
    present = batch.agent_valid
    row = torch.full(present.shape, -1, dtype=torch.long)
    row[present] = torch.arange(int(present.sum()))
    leader_row = torch.where(leader >= 0, row.gather(1, leader.clamp(min=0)), -1)
    per_scene = lambda x: x[:, None].expand_as(present)[present].numpy()  # noqa: E731
    return SceneRows(features[present].double().numpy(), leader_row[present].numpy(),
                     batch.position[..., 1][present].double().numpy(), per_scene(batch.recording),
                     per_scene(batch.frame)), present


def concatenated(parts: list[SceneRows]) -> SceneRows:
    """Several ``SceneRows`` as one (the leaders' rows offset)."""
    offsets = np.cumsum([0] + [len(p.leader) for p in parts[:-1]])
    keyed = all(p.recording is not None and p.frame is not None for p in parts)
    return SceneRows(np.concatenate([p.features for p in parts]),
                     np.concatenate([np.where(p.leader >= 0, p.leader + o, -1) for p, o in zip(parts, offsets, strict=True)]),
                     np.concatenate([p.y_m for p in parts]),
                     np.concatenate([p.recording for p in parts]) if keyed else None,
                     np.concatenate([p.frame for p in parts]) if keyed else None)


def time_halves(recording: np.ndarray, frame: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(P,) 0 or 1: each row's half of its recording in time, cut at the median anchor frame of ``rows``
    (bool (P,), the rows fitted on) of that recording. Scenes a few anchors apart hold the same vehicles
    with nearly the same futures, so a cross-fit by scene would predict a row with trees fitted on its own
    vehicle at the next anchor; two contiguous halves of each recording share only the vehicles at the cut."""
    half = np.zeros(len(frame), dtype=np.int64)
    for r in np.unique(recording):
        mine = recording == r
        fitted = frame[mine & rows]
        if len(fitted):
            half[mine] = frame[mine] >= np.median(fitted)
    return half


def design(rows: SceneRows, leader_features: bool, leader_residual_y: np.ndarray | None) -> np.ndarray:
    """(P, F') a round's features (``design_names``): each row's own, its leader's own, and with
    ``leader_residual_y`` (P, 5) (every row's longitudinal residual from constant velocity at 1..5 s, as
    the round before predicted it) the leader's residual and the gap to the leader at 1..5 s were this
    agent to keep its speed (both agents' speed the last-step one, ``speed_m_s``). NaN where no leader."""
    columns = [rows.features]
    lead, has = rows.leader, rows.leader >= 0
    if leader_features:
        theirs = np.full_like(rows.features, np.nan)
        theirs[has] = rows.features[lead[has]]
        columns.append(theirs)
    if leader_residual_y is not None:
        t = np.asarray(FUTURE_SECONDS, dtype=np.float64)
        speed = rows.features[:, 0]
        future = np.full((len(lead), 2 * len(t)), np.nan)
        residual = leader_residual_y[lead[has]]
        leader_y = rows.y_m[lead[has], None] + speed[lead[has], None] * t + residual
        future[has, :len(t)] = residual
        future[has, len(t):] = leader_y - (rows.y_m[has, None] + speed[has, None] * t)
        columns.append(future)
    return np.hstack(columns) if len(columns) > 1 else rows.features


__all__ = ["FEATURE_NAMES", "LEADER_FEATURE_NAMES", "LEADER_FUTURE_NAMES", "NUM_FEATURES", "SceneRows", "concatenated",
           "design", "design_names", "scene_features", "scene_features_and_leaders", "scene_rows", "time_halves"]
