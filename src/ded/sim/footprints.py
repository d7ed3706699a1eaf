"""Vehicle footprints at one frame, NGSIM's convention: the recorded ``Local_Y`` is the front bumper, so
a vehicle covers ``[y - length, y]`` along the road and ``[x - width / 2, x + width / 2]`` across.

`near_pairs` lists, frame by frame, the pairs of vehicles close enough along the road to matter;
`pair_clearances` gives each pair's clearance on both axes (negative on an axis where the boxes
overlap on it; two boxes overlap when both are negative); `overlapping_agents` is the scene
consistency of PROTOCOL section 4 for recorded futures: the share of agents whose box meets another's
within the 5 s after an anchor.
"""

from __future__ import annotations

import numpy as np

from ded.units import FUTURE_FRAMES

__all__ = ["near_pairs", "overlapping_agents", "overlapping_rows", "pair_clearances"]


def near_pairs(frame: np.ndarray, y: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (behind, ahead) of rows at one frame with ``0 <= y[ahead] - y[behind] <= reach``.

    frame, y: (n,); returns two (pairs,) int arrays of row indexes, ``y[behind] <= y[ahead]``.
    """
    order = np.lexsort((y, frame))
    f, v = frame[order], y[order]
    behind, ahead = [], []
    offset = 1
    while offset < len(order):
        near = (f[offset:] == f[:-offset]) & (v[offset:] - v[:-offset] <= reach)
        if not near.any():
            break  # sorted by y inside a frame: a larger offset is further still
        rows = np.flatnonzero(near)
        behind.append(order[rows])
        ahead.append(order[rows + offset])
        offset += 1
    if not behind:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(behind), np.concatenate(ahead)


def pair_clearances(
    behind: np.ndarray, ahead: np.ndarray, x: np.ndarray, y: np.ndarray, length: np.ndarray, width: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(lateral, longitudinal) clearance of each pair's boxes, in the positions' units.

    lateral = ``|x_a - x_b| - (w_a + w_b) / 2``; longitudinal = ``(y_a - l_a) - y_b``: the gap from
    the rear of the one ahead to the front of the one behind (``y`` the front bumper)."""
    lateral = np.abs(x[ahead] - x[behind]) - 0.5 * (width[ahead] + width[behind])
    longitudinal = (y[ahead] - length[ahead]) - y[behind]
    return lateral, longitudinal


def overlapping_rows(
    frame: np.ndarray, x: np.ndarray, y: np.ndarray, length: np.ndarray, width: np.ndarray,
) -> np.ndarray:
    """(n,) bool: the row's box overlaps (with positive area) another row's box at its frame."""
    behind, ahead = near_pairs(frame, y, float(length.max(initial=0.0)))
    lateral, longitudinal = pair_clearances(behind, ahead, x, y, length, width)
    hit = (lateral < 0) & (longitudinal < 0)
    flags = np.zeros(len(frame), dtype=bool)
    flags[behind[hit]] = True
    flags[ahead[hit]] = True
    return flags


def overlapping_agents(
    vehicle: np.ndarray, frame: np.ndarray, x: np.ndarray, y: np.ndarray, length: np.ndarray,
    width: np.ndarray, horizon_frames: int = FUTURE_FRAMES, stride: int = 1,
) -> tuple[int, int]:
    """(agents whose box meets another's within ``horizon_frames`` after the anchor, agents).

    An agent is a vehicle at an anchor frame (every ``stride``-th of its frames) that has its whole
    future of ``horizon_frames`` frames; it overlaps when any of its rows at frames ``f + 1 ..
    f + horizon`` does. Rows are one recording's, sorted by vehicle, then frame, tracks contiguous.
    """
    flags = overlapping_rows(frame, x, y, length, width).astype(np.int64)
    n = len(frame)
    if n == 0:
        return 0, 0
    starts = np.r_[True, (vehicle[1:] != vehicle[:-1]) | (frame[1:] != frame[:-1] + 1)]
    track = np.cumsum(starts) - 1
    end = np.append(np.flatnonzero(starts)[1:], n)[track]  # one past each row's track
    has_future = np.arange(n) + horizon_frames < end
    anchors = np.flatnonzero(has_future & ((frame - frame.min()) % stride == 0))
    cumulative = np.r_[0, np.cumsum(flags)]
    hits = cumulative[anchors + horizon_frames + 1] - cumulative[anchors + 1]
    return int((hits > 0).sum()), len(anchors)
