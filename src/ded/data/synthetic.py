"""A synthetic highway scene made without any data file: the fixed input of complexity measurements.

The scene is deterministic for a seed and goes through the same ``SceneItem`` / ``collate_scenes``
path as the scenes of a cache, so a model sees it exactly as it sees real data.
"""

from __future__ import annotations

import numpy as np

from ded.data.batch import PARTITION_CODES, Batch, SceneItem
from ded.data.scenes import collate_scenes
from ded.units import FUTURE_POINTS, HISTORY_POINTS, STEP_DT_S


def synthetic_scene(
    num_agents: int = 100,
    seed: int = 0,
    lanes: int = 5,
    lane_width_m: float = 3.7,
    speed_range_m_s: tuple[float, float] = (10.0, 30.0),
    mean_gap_m: float = 30.0,
    lane_change_share: float = 0.1,
    partition: str = "test",
) -> Batch:
    """One deterministic highway scene of ``num_agents`` vehicles, every one a target of ``partition``.

    The vehicles are spread over ``lanes`` lanes ``lane_width_m`` apart, about ``mean_gap_m`` apart
    along each lane (gaps uniform in [0.5, 1.5] x mean), so that the default neighbour window
    (+-30 m, +-8 m) holds a few vehicles of the own and the adjacent lanes. Each drives at a speed
    drawn in ``speed_range_m_s`` (slower lanes on the right) with a small constant acceleration,
    and ``lane_change_share`` of them change lane smoothly over 4 s around the anchor. Every agent
    has its full 16-point history and 25-point future; the Batch is made by the project's own
    ``collate_scenes`` from one ``SceneItem``, exactly as ``SceneDataset`` produces them.
    """
    if num_agents < 1 or lanes < 1:
        raise ValueError(f"need at least one agent and one lane, got {num_agents} agents and {lanes} lanes")
    rng = np.random.default_rng(seed)
    lane = np.arange(num_agents) % lanes  # round robin: the lanes fill evenly
    rng.shuffle(lane)
    y0 = np.zeros(num_agents)
    for index in range(lanes):  # positions along the road, lane by lane
        members = np.flatnonzero(lane == index)
        if len(members) == 0:  # fewer agents than lanes
            continue
        gaps = rng.uniform(0.5, 1.5, size=len(members)) * mean_gap_m
        y0[members] = rng.uniform(0.0, mean_gap_m) + np.cumsum(gaps) - gaps[0]
    low, high = speed_range_m_s
    lane_mean = low + (high - low) * (0.3 + 0.4 * lane / max(lanes - 1, 1))  # faster to the left
    speed = np.clip(lane_mean + rng.normal(0.0, 0.12 * (high - low), size=num_agents), low, high)
    accel = rng.normal(0.0, 0.4, size=num_agents)  # m/s^2
    # keep the speed inside the range over the whole 8 s window (-3 s .. 5 s)
    accel = np.clip(accel, (low - speed) / 5.0, (high - speed) / 5.0)
    accel = np.clip(accel, (speed - high) / 3.0, (speed - low) / 3.0)

    t = np.concatenate([np.arange(-(HISTORY_POINTS - 1), 1), np.arange(1, FUTURE_POINTS + 1)]) * STEP_DT_S  # (41,)
    y = y0[:, None] + speed[:, None] * t + 0.5 * accel[:, None] * t**2  # (N, 41)
    x = np.repeat(((lane + 0.5) * lane_width_m)[:, None], len(t), axis=1)
    changing = rng.random(num_agents) < lane_change_share
    direction = np.where(lane == 0, 1.0, np.where(lane == lanes - 1, -1.0, rng.choice([-1.0, 1.0], num_agents)))
    if lanes == 1:
        changing[:] = False
    start = rng.uniform(-2.0, 1.0, size=num_agents)  # s: the manoeuvre spans [start, start + 4]
    ramp = np.clip((t[None, :] - start[:, None]) / 4.0, 0.0, 1.0)
    x = x + np.where(changing, direction, 0.0)[:, None] * lane_width_m * (3 * ramp**2 - 2 * ramp**3)
    points = np.stack([x, y], axis=-1)  # (N, 41, 2) recording frame, m
    anchor = points[:, HISTORY_POINTS - 1]  # (N, 2)
    relative = (points - anchor[:, None]).astype(np.float32)
    scene = SceneItem(
        history=relative[:, :HISTORY_POINTS],
        history_valid=np.ones((num_agents, HISTORY_POINTS), dtype=bool),
        future=relative[:, HISTORY_POINTS:],
        future_valid=np.ones((num_agents, FUTURE_POINTS), dtype=bool),
        anchor_position=anchor.astype(np.float64),
        is_target=np.ones(num_agents, dtype=bool),
        partition=np.full(num_agents, PARTITION_CODES[partition], dtype=np.int64),
        lane_id=(lane + 1).astype(np.int64),
        vehicle_id=np.arange(1, num_agents + 1, dtype=np.int64),
        track=np.arange(num_agents, dtype=np.int64),
        recording=np.int64(0),
        frame=np.int64(1000),
    )
    return collate_scenes([scene])


def write_synthetic_recording(
    path,
    minutes: float = 2.0,
    lanes: int = 5,
    headway_s: float = 2.0,
    road_ft: float = 2000.0,
    seed: int = 0,
    time_offset_ms: int = 1_000_000_000_000,
) -> int:
    """A synthetic highway recording in the classic 18-column NGSIM layout, made without SUMO: for
    checks on machines that have no simulator (``benchmarks/gpu_check.sh``), never for results.

    Vehicles enter each of ``lanes`` lanes every ``headway_s`` on average, drive ``road_ft`` with
    speeds that oscillate around a lane's mean (so constant velocity is a poor predictor), a third
    change lane once; 10 Hz frames, feet, ``Global_Time = time_offset_ms + 100 Frame_ID`` (give
    recordings meant for one csv distinct offsets). With the defaults about 70
    vehicles are on the road at once. Returns the rows written.
    """
    from ded.data.classic_txt import NGSIM_COLUMNS, write_classic_txt

    rng = np.random.default_rng(seed)
    frames = int(round(minutes * 600))
    parts: dict[str, list[np.ndarray]] = {"Vehicle_ID": [], "Frame_ID": [], "Total_Frames": [], "Local_X": [],
                                          "Local_Y": [], "v_Vel": [], "Lane_ID": []}
    vehicle = 0
    for lane in range(1, lanes + 1):
        entry = -rng.uniform(0.0, 60.0)  # s; vehicles already on the road at the start
        while entry < frames / 10.0:
            vehicle += 1
            base = 45.0 + 8.0 * lane + rng.normal(0.0, 4.0)  # ft/s, faster to the left
            period, phase = rng.uniform(6.0, 14.0), rng.uniform(0.0, 2 * np.pi)
            t = np.arange(0.0, road_ft / 30.0, 0.1)  # s since entry (long enough to leave the road)
            speed = base + 12.0 * np.sin(2 * np.pi * t / period + phase)
            y = np.cumsum(speed) * 0.1
            frame = np.round((entry + t) * 10.0).astype(np.int64)
            keep = (y <= road_ft) & (frame >= 0) & (frame < frames)
            x = np.full(len(t), 12.0 * lane - 6.0)
            lane_of = np.full(len(t), lane)
            if vehicle % 3 == 0 and lanes > 1:  # one lane change, to the left unless in the leftmost lane
                side = 1 if lane < lanes else -1
                start = rng.uniform(5.0, 25.0)
                ramp = np.clip((t - start) / 4.0, 0.0, 1.0)
                x = x + 12.0 * side * (3 * ramp**2 - 2 * ramp**3)
                lane_of = np.where(ramp > 0.5, lane + side, lane)
            n = int(keep.sum())
            if n >= 2:
                for name, values in (("Vehicle_ID", np.full(n, vehicle)), ("Frame_ID", frame[keep]),
                                     ("Total_Frames", np.full(n, n)), ("Local_X", x[keep]), ("Local_Y", y[keep]),
                                     ("v_Vel", speed[keep]), ("Lane_ID", lane_of[keep])):
                    parts[name].append(values)
            entry += rng.uniform(0.5, 1.5) * headway_s
    columns = {name: np.concatenate(values) if values else np.zeros(0) for name, values in parts.items()}
    rows = len(columns["Vehicle_ID"])
    columns["Global_Time"] = time_offset_ms + 100 * columns["Frame_ID"].astype(np.int64)
    constants = {"v_Length": 15.0, "v_Width": 6.0, "v_Class": 2}
    for name in NGSIM_COLUMNS:
        if name not in columns:
            columns[name] = np.full(rows, constants.get(name, 0))
    write_classic_txt(path, columns)
    return rows
