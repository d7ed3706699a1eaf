"""Traffic statistics lane by lane (NGSIM US-101: 1 median .. 5, 6 auxiliary, 7 on-ramp, 8 off-ramp),
from positions and ``Lane_ID`` only, for a real file or a simulated recording alike.

Per lane: the share of the rows (how the vehicles present divide among the lanes), the vehicles
present per frame, the mean speed (central difference of ``Local_Y``), the flow (vehicles per hour
crossing the lane's median ``Local_Y`` while in it, so a lane shorter than the section counts where
it exists), and the rows per minute (the least of any whole minute shows an empty stretch).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ded.data.readers import Recording
from ded.units import FRAME_RATE_HZ

__all__ = ["LANES", "lane_statistics"]

LANES = (1, 2, 3, 4, 5, 6, 7, 8)
FRAMES_PER_MINUTE = 60 * FRAME_RATE_HZ


def _speeds(vehicle: np.ndarray, frame: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    """(n,) speed along the road, (y(f+1) - y(f-1)) / 0.2 s, NaN where either neighbour frame is missing."""
    speed = np.full(len(y_m), np.nan)
    inner = np.flatnonzero((vehicle[2:] == vehicle[:-2]) & (frame[2:] == frame[:-2] + 2)) + 1
    speed[inner] = (y_m[inner + 1] - y_m[inner - 1]) * (FRAME_RATE_HZ / 2)
    return speed


def lane_statistics(
    recording: Recording | Sequence[Recording], frames: tuple[int, int] | None = None
) -> dict[int, dict[str, float]]:
    """{lane: {row_share, vehicles_per_frame, speed_mean_mps, flow_vph, min_rows_per_minute}}.

    Several recordings are pooled (their frames and hours add up); ``frames=(first, last)`` keeps the
    rows of that inclusive window first. A lane with no rows has zeros and a NaN speed; rows whose
    lane is unknown (-1) count in no lane but in the shares' total."""
    recordings = [recording] if isinstance(recording, Recording) else list(recording)
    rows = {lane: 0 for lane in LANES}
    speed_sum = {lane: 0.0 for lane in LANES}
    speed_n = {lane: 0 for lane in LANES}
    crossings = {lane: 0 for lane in LANES}
    least = {lane: np.inf for lane in LANES}
    total_rows = total_frames = 0
    for r in recordings:
        keep = np.ones(r.num_rows, dtype=bool) if frames is None else (r.frame >= frames[0]) & (r.frame <= frames[1])
        vehicle, frame, lane, y = r.vehicle_id[keep], r.frame[keep], r.lane_id[keep], r.y_m[keep]
        if len(frame) == 0:
            continue
        speed = _speeds(vehicle, frame, y)
        span = int(frame.max() - frame.min() + 1)
        minute = (frame - frame.min()) // FRAMES_PER_MINUTE
        whole_minutes = span // FRAMES_PER_MINUTE
        total_rows += len(frame)
        total_frames += span
        for k in LANES:
            here = lane == k
            rows[k] += int(here.sum())
            valid = here & np.isfinite(speed)
            speed_sum[k] += float(speed[valid].sum())
            speed_n[k] += int(valid.sum())
            if here.any():
                line = float(np.median(y[here]))
                step = (vehicle[1:] == vehicle[:-1]) & (frame[1:] == frame[:-1] + 1) & here[1:]
                crossings[k] += int((step & (y[:-1] < line) & (y[1:] >= line)).sum())
            if whole_minutes:
                counts = np.bincount(minute[here], minlength=whole_minutes)[:whole_minutes]
                least[k] = min(least[k], float(counts.min()))
    hours = total_frames / FRAME_RATE_HZ / 3600.0
    return {
        k: {
            "row_share": rows[k] / total_rows if total_rows else 0.0,
            "vehicles_per_frame": rows[k] / total_frames if total_frames else 0.0,
            "speed_mean_mps": speed_sum[k] / speed_n[k] if speed_n[k] else float("nan"),
            "flow_vph": crossings[k] / hours if hours else 0.0,
            "min_rows_per_minute": least[k] if np.isfinite(least[k]) else float("nan"),
        }
        for k in LANES
    }
