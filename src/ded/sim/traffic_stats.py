"""Traffic statistics of NGSIM recordings, real or simulated, by one rule computed from positions.

Models see positions only, so every statistic here comes from ``Local_X`` / ``Local_Y`` (metres)
and ``Lane_ID``; the files' own ``v_Vel``, ``v_Acc`` and headway columns are never read. The same
code measures a real NGSIM file and a simulated recording, which is what makes the numbers
comparable (`ded.sim.traffic_compare.compare` gives the distances and the calibration targets).

A track is a run of consecutive frames of one vehicle; a difference over frames ``f - k .. f`` is
only taken where all those frames are present (rows are sorted by vehicle, then frame).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np

from ded.data.readers import Recording
from ded.errors import DedError
from ded.units import (
    DOWNSAMPLE,
    FRAME_DT_S,
    FRAME_RATE_HZ,
    FUTURE_FRAMES,
    HISTORY_FRAMES,
    STEP_DT_S,
)

__all__ = ["PERCENTILES", "SAMPLE_KEYS", "traffic_statistics"]

PERCENTILES = (5, 25, 50, 75, 95)
MAIN_LANES = (1, 2, 3, 4, 5)  # US-101: 1 = median lane .. 5; 6 auxiliary, 7 on-ramp, 8 off-ramp
SAMPLE_SIZE = 200_000  # values kept per distribution for Wasserstein distances
SAMPLE_SEED = 0
MIN_SPEED_FOR_TIME_HEADWAY_MPS = 1.0
SLOW_MPS = 15.0
AUTOCORRELATION_LAGS_S = (1, 2, 3)
CV_HORIZONS_S = (1, 2, 3, 4, 5)
# the distributions kept as samples (stats["samples"][key]) and their percentiles' key
SAMPLE_KEYS = {
    "accel_long_mps2": "accel_long_percentiles_mps2",
    "jerk_long_mps3": "jerk_long_percentiles_mps3",
    "accel_lat_mps2": "accel_lat_percentiles_mps2",
    "lateral_offset_m": "lateral_offset_percentiles_m",
    "cv_residual_along_m": "cv_residual_along_percentiles_m",
    "cv_residual_across_m": "cv_residual_across_percentiles_m",
}


@dataclass
class _Measures:
    """The raw values of one recording (or several pooled); arrays are flat (n,) float64."""

    rows: int
    vehicles: int
    frames: int
    speed_mps: np.ndarray
    space_headway_m: np.ndarray
    time_headway_s: np.ndarray
    headway_frames_skipped: int  # frames with some unknown lane: their headways are not taken
    accel_long_mps2: np.ndarray
    jerk_long_mps3: np.ndarray
    accel_lat_mps2: np.ndarray
    lane_known_rows: int
    lane_changes: int
    vehicle_km: float
    lateral_offset_m: np.ndarray
    lag_moments: np.ndarray  # (lags, 6): n, sum a, sum b, sum a^2, sum b^2, sum a*b of (offset(f), offset(f+lag))
    cv_residual_along_m: np.ndarray
    cv_residual_across_m: np.ndarray
    cv_squared_error_m2: np.ndarray  # (5,) summed over anchors, at 1..5 s
    cv_targets: int


def traffic_statistics(
    recording: Recording | Sequence[Recording], frames: tuple[int, int] | None = None
) -> dict:
    """Statistics of one recording, or of several pooled (vehicles are counted per recording).

    Rules, all from positions at 10 Hz frames (``frames=(first, last)`` first drops every row
    outside that inclusive window, before anything is computed):

    - speed: longitudinal, central difference ``(Local_Y(f+1) - Local_Y(f-1)) / 0.2 s``;
    - space headway: ``Local_Y(leader) - Local_Y(follower)`` (front to front, as NGSIM defines it),
      leader = the next vehicle ahead in the same ``Lane_ID`` at the same frame; only frames where
      every row's lane is known (an unknown-lane vehicle could sit between the two); time headway =
      space headway / follower speed, where that speed is > 1 m/s;
    - acceleration and jerk at the models' 5 Hz: backward differences of every 2nd frame,
      ``(p(f) - 2 p(f-2) + p(f-4)) / 0.2^2`` and ``(p(f) - 3 p(f-2) + 3 p(f-4) - p(f-6)) / 0.2^3``,
      longitudinal (``Local_Y``), and the lateral acceleration from ``Local_X``;
    - lane changes per vehicle-km: ``Lane_ID`` changes between consecutive frames of a vehicle,
      over the longitudinal distance driven between those frames (pairs with an unknown lane are
      left out of both);
    - lateral offset: ``Local_X`` minus the lane centre (median ``Local_X`` of the lane's rows in
      the recording), main lanes 1-5; its autocorrelation at 1, 2, 3 s over pairs of frames of one
      vehicle that stays in its lane between them;
    - constant velocity from the last step, ``v = (p(f) - p(f-2)) / 0.2 s``, prediction
      ``p(f) + v t``, at anchors that have frames ``f-30`` and ``f+50`` (PROTOCOL section 2):
      RMSE at 1..5 s (PROTOCOL section 4) and the 5 s residual (truth - prediction) along and
      across the road.

    Returns a JSON-ready dict (NaN where a statistic has no values) plus ``"samples"``: for each key
    of `SAMPLE_KEYS`, at most 200,000 of the values (seeded), as numpy arrays, for distances.
    """
    recordings = [recording] if isinstance(recording, Recording) else list(recording)
    if not recordings:
        raise DedError("traffic_statistics needs at least one recording.")
    if frames is not None and frames[0] > frames[1]:
        raise DedError(f"frame window {frames} is empty: the first frame is after the last.")
    measures = _pool([_measure(r, frames) for r in recordings])
    return _summarise(measures, [r.name for r in recordings], frames)


def _present(vehicle: np.ndarray, frame: np.ndarray, k: int) -> np.ndarray:
    """(R,) bool: row i + k is the same vehicle at frame f + k, so frames f .. f + k all exist."""
    n = len(frame)
    index = np.arange(n) + k
    inside = (index >= 0) & (index < n)
    j = np.clip(index, 0, max(n - 1, 0))
    return inside & (vehicle[j] == vehicle) & (frame[j] == frame + k)


def _backward_difference(values: np.ndarray, rows: np.ndarray, order: int) -> np.ndarray:
    """``order``-th backward difference at the 5 Hz step of ``values`` at ``rows``, per STEP_DT_S^order."""
    coefficients = {2: (1.0, -2.0, 1.0), 3: (1.0, -3.0, 3.0, -1.0)}[order]
    total = sum(c * values[rows - DOWNSAMPLE * k] for k, c in enumerate(coefficients))
    return total / STEP_DT_S**order


def _measure(recording: Recording, window: tuple[int, int] | None) -> _Measures:
    vehicle, frame = recording.vehicle_id, recording.frame
    x, y, lane = recording.x_m, recording.y_m, recording.lane_id
    if window is not None:
        keep = (frame >= window[0]) & (frame <= window[1])
        vehicle, frame, x, y, lane = (a[keep] for a in (vehicle, frame, x, y, lane))
    n = len(frame)
    index = np.arange(n)

    def present(k: int) -> np.ndarray:
        return _present(vehicle, frame, k)

    speed = np.full(n, np.nan)
    central = present(-1) & present(1)
    speed[central] = (y[index[central] + 1] - y[index[central] - 1]) / (2 * FRAME_DT_S)

    space_headway, time_headway, skipped = _headways(frame, y, lane, speed)

    accel_rows = index[present(-2 * DOWNSAMPLE)]
    jerk_rows = index[present(-3 * DOWNSAMPLE)]

    known = lane >= 0
    step = index[present(1)]
    step = step[known[step] & known[step + 1]]
    changed = lane[step + 1] != lane[step]

    offset, lag_moments = _lateral_offsets(x, lane, present)

    anchors = index[present(-HISTORY_FRAMES) & present(FUTURE_FRAMES)]
    residual_x, residual_y = {}, {}
    for seconds in CV_HORIZONS_S:
        h = seconds * FRAME_RATE_HZ
        scale = h / DOWNSAMPLE  # v * t with v = (p(f) - p(f-2)) / 0.2 s and t = h frames
        residual_x[seconds] = x[anchors + h] - x[anchors] - scale * (x[anchors] - x[anchors - DOWNSAMPLE])
        residual_y[seconds] = y[anchors + h] - y[anchors] - scale * (y[anchors] - y[anchors - DOWNSAMPLE])
    squared = np.array([np.sum(residual_x[s] ** 2 + residual_y[s] ** 2) for s in CV_HORIZONS_S])
    last = CV_HORIZONS_S[-1]
    return _Measures(
        rows=n, vehicles=len(np.unique(vehicle)), frames=len(np.unique(frame)),
        speed_mps=speed[central], space_headway_m=space_headway, time_headway_s=time_headway,
        headway_frames_skipped=skipped,
        accel_long_mps2=_backward_difference(y, accel_rows, 2),
        jerk_long_mps3=_backward_difference(y, jerk_rows, 3),
        accel_lat_mps2=_backward_difference(x, accel_rows, 2),
        lane_known_rows=int(known.sum()), lane_changes=int(changed.sum()),
        vehicle_km=float(np.sum(y[step + 1] - y[step]) / 1000.0),
        lateral_offset_m=offset, lag_moments=lag_moments,
        cv_residual_along_m=residual_y[last], cv_residual_across_m=residual_x[last],
        cv_squared_error_m2=squared, cv_targets=len(anchors),
    )


def _headways(
    frame: np.ndarray, y: np.ndarray, lane: np.ndarray, speed: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Space headways (m), time headways (s), and the count of frames skipped for an unknown lane."""
    unique_frames, frame_index = np.unique(frame, return_inverse=True)
    unknown = lane < 0
    unknown_in_frame = np.bincount(frame_index, weights=unknown, minlength=len(unique_frames)) > 0
    known_in_frame = np.bincount(frame_index, weights=~unknown, minlength=len(unique_frames)) > 0
    skipped = int((unknown_in_frame & known_in_frame).sum())
    rows = np.flatnonzero(~unknown_in_frame[frame_index])
    rows = rows[np.lexsort((y[rows], lane[rows], frame[rows]))]
    pair = (frame[rows][1:] == frame[rows][:-1]) & (lane[rows][1:] == lane[rows][:-1])
    follower, leader = rows[:-1][pair], rows[1:][pair]
    space = y[leader] - y[follower]
    follower_speed = speed[follower]
    moving = follower_speed > MIN_SPEED_FOR_TIME_HEADWAY_MPS  # NaN (no speed) is not moving
    return space, space[moving] / follower_speed[moving], skipped


def _lateral_offsets(
    x: np.ndarray, lane: np.ndarray, present: Callable[[int], np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (m) from the lane centre of the main-lane rows, (m,), and their lag moments, (lags, 6)."""
    n = len(lane)
    offset = np.full(n, np.nan)
    main = np.isin(lane, MAIN_LANES)
    for lane_id in MAIN_LANES:
        rows = lane == lane_id
        if rows.any():
            offset[rows] = x[rows] - np.median(x[rows])
    # a stay: a run of consecutive frames of one vehicle in one lane
    new_stay = np.ones(n, dtype=bool)
    new_stay[1:] = ~present(1)[:-1] | (lane[1:] != lane[:-1])
    stay = np.cumsum(new_stay)
    index = np.arange(n)
    moments = np.zeros((len(AUTOCORRELATION_LAGS_S), 6))
    for i, lag_s in enumerate(AUTOCORRELATION_LAGS_S):
        k = lag_s * FRAME_RATE_HZ
        rows = index[present(k) & main]
        rows = rows[stay[rows + k] == stay[rows]]
        a, b = offset[rows], offset[rows + k]
        moments[i] = (len(rows), a.sum(), b.sum(), (a * a).sum(), (b * b).sum(), (a * b).sum())
    return offset[main], moments


def _pool(measures: list[_Measures]) -> _Measures:
    """One set of measures from several recordings: arrays concatenated, counts and sums added."""
    if len(measures) == 1:
        return measures[0]
    pooled = {}
    for field in fields(_Measures):
        values = [getattr(m, field.name) for m in measures]
        if field.name in ("lag_moments", "cv_squared_error_m2") or not isinstance(values[0], np.ndarray):
            pooled[field.name] = sum(values[1:], values[0])
        else:
            pooled[field.name] = np.concatenate(values)
    return _Measures(**pooled)


def _percentiles(values: np.ndarray) -> dict[str, float]:
    if len(values) == 0:
        return {f"p{p}": float("nan") for p in PERCENTILES}
    return {f"p{p}": float(v) for p, v in zip(PERCENTILES, np.percentile(values, PERCENTILES), strict=True)}


def _correlation(moments: np.ndarray) -> float:
    """Pearson correlation from (n, sum a, sum b, sum a^2, sum b^2, sum ab)."""
    n, sa, sb, saa, sbb, sab = moments
    if n < 2:
        return float("nan")
    covariance = sab / n - (sa / n) * (sb / n)
    variance_a, variance_b = saa / n - (sa / n) ** 2, sbb / n - (sb / n) ** 2
    if variance_a <= 0 or variance_b <= 0:
        return float("nan")
    return float(covariance / np.sqrt(variance_a * variance_b))


def _sample(values: np.ndarray) -> np.ndarray:
    if len(values) <= SAMPLE_SIZE:
        return values.copy()
    rng = np.random.default_rng(SAMPLE_SEED)
    return values[np.sort(rng.choice(len(values), SAMPLE_SIZE, replace=False))]


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if len(values) else float("nan")


def _summarise(m: _Measures, sources: list[str], window: tuple[int, int] | None) -> dict:
    speed = m.speed_mps
    km = m.vehicle_km
    return {
        "sources": sources,
        "frame_window": None if window is None else [int(window[0]), int(window[1])],
        "rows": m.rows, "vehicles": m.vehicles, "frames": m.frames,
        "vehicles_per_frame": m.rows / m.frames if m.frames else float("nan"),
        "speed_rule": "central difference of Local_Y over +-1 frame (0.2 s)",
        "speed_values": len(speed),
        "speed_mean_mps": _mean(speed),
        "speed_std_mps": float(speed.std()) if len(speed) else float("nan"),
        "share_below_15_mps": _mean(speed < SLOW_MPS),
        "speed_percentiles_mps": _percentiles(speed),
        "headway_pairs": len(m.space_headway_m),
        "headway_frames_skipped_unknown_lane": m.headway_frames_skipped,
        "space_headway_percentiles_m": _percentiles(m.space_headway_m),
        "time_headway_pairs": len(m.time_headway_s),
        "time_headway_percentiles_s": _percentiles(m.time_headway_s),
        "accel_long_percentiles_mps2": _percentiles(m.accel_long_mps2),
        "jerk_long_percentiles_mps3": _percentiles(m.jerk_long_mps3),
        "accel_lat_percentiles_mps2": _percentiles(m.accel_lat_mps2),
        "accel_values": len(m.accel_long_mps2), "jerk_values": len(m.jerk_long_mps3),
        "lane_known_share": m.lane_known_rows / m.rows if m.rows else float("nan"),
        "lane_changes": m.lane_changes, "vehicle_km": km,
        "lane_changes_per_vehicle_km": m.lane_changes / km if km > 0 else float("nan"),
        "lateral_offset_percentiles_m": _percentiles(m.lateral_offset_m),
        "lateral_offset_autocorrelation": {
            f"{lag}s": _correlation(row) for lag, row in zip(AUTOCORRELATION_LAGS_S, m.lag_moments, strict=True)},
        "cv_rmse_m": [float(np.sqrt(s / m.cv_targets)) if m.cv_targets else float("nan")
                      for s in m.cv_squared_error_m2],
        "cv_targets": m.cv_targets,
        "cv_residual_along_percentiles_m": _percentiles(m.cv_residual_along_m),
        "cv_residual_across_percentiles_m": _percentiles(m.cv_residual_across_m),
        "samples": {key: _sample(getattr(m, key)) for key in SAMPLE_KEYS},
    }
