"""Random highway scenes for the tests of per-agent scene features (the gbt's and the road context's)."""

from __future__ import annotations

import numpy as np

from ded.data.batch import SceneItem
from ded.units import FUTURE_POINTS, HISTORY_POINTS, LANE_WIDTH_M, STEP_DT_S


def random_scene(n: int, seed: int) -> SceneItem:
    """A random scene: agents on 4 lanes over 600 m, some with short histories, some without a lane id."""
    rng = np.random.default_rng(seed)
    lane = rng.integers(1, 5, size=n)
    y0 = rng.uniform(0.0, 600.0, size=n)
    x0 = (lane - 0.5) * LANE_WIDTH_M + rng.normal(0.0, 0.3, size=n)
    speed = rng.uniform(2.0, 30.0, size=n)
    t = np.arange(-(HISTORY_POINTS - 1), 1) * STEP_DT_S  # (16,)
    y = y0[:, None] + speed[:, None] * t + rng.normal(0.0, 0.05, size=(n, len(t)))
    x = x0[:, None] + rng.normal(0.0, 0.05, size=(n, len(t)))
    points = np.stack([x, y], axis=-1)
    anchor = points[:, -1]
    start = np.where(rng.random(n) < 0.3, rng.integers(0, HISTORY_POINTS, size=n), 0)  # short histories
    valid = np.arange(HISTORY_POINTS)[None, :] >= start[:, None]
    relative = np.where(valid[..., None], points - anchor[:, None], 0.0).astype(np.float32)
    lane_id = np.where(rng.random(n) < 0.15, -1, lane)  # some lanes unknown: derived from x
    return SceneItem(
        history=relative, history_valid=valid,
        future=np.zeros((n, FUTURE_POINTS, 2), np.float32), future_valid=np.zeros((n, FUTURE_POINTS), bool),
        anchor_position=anchor, is_target=np.zeros(n, bool), partition=np.zeros(n, np.int64),
        lane_id=lane_id.astype(np.int64), vehicle_id=np.arange(n, dtype=np.int64), track=np.arange(n, dtype=np.int64),
        recording=np.int64(0), frame=np.int64(100),
    )


def derived_lane(scene: SceneItem, x_m: float) -> float:
    """The lane a scene's lane model gives a lateral position (the recording's, else its known lanes'), one
    agent at a time: the reference of ``ded.data.road.agent_lanes``."""
    from ded.data.scenes import scene_lanes

    edges, numbers = scene_lanes(scene)
    return float(numbers[sum(1 for edge in edges if x_m >= edge)])
