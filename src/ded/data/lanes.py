"""A recording's lanes across the road, from its own geometry: what a lane is where a row has no lane id.

A ``LaneModel`` is the road's lanes left to right: their numbers, lateral centres and widths, and the
edges between neighbours (recording frame, metres; x increasing to the right of travel). A lateral
position ``x`` is in the lane whose edges enclose it (the outermost lanes run on to the road's sides).
It comes from the recording itself, never from a constant of NGSIM's road:

- ``from_lane_ids``: where rows carry lane ids (NGSIM's ``Lane_ID``, a tracks csv's ``lane``), each
  lane with at least ``MIN_LANE_ROWS`` rows is centred at the median x of its rows; neighbours' edge is
  halfway between their centres; a lane's width is the distance between its edges (the outer lanes'
  the nearest inner width). Lanes that run one after another at the same lateral place (US-101's
  on-ramp 7 and off-ramp 8) are told apart by their lateral centres alone, so one of the two is
  derived where a row lacks its id;
- ``from_markings``: highD's lane lines (``upperLaneMarkings`` / ``lowerLaneMarkings``) as the reader
  turned them into the recording frame: the inner lines are the edges, lane 1 the median lane;
- ``from_density``: otherwise the lateral positions of all rows: their histogram (0.1 m bins, smoothed
  over 0.3 m) has a peak per lane and a trough between lanes; lanes are the peaks at least 2.5 m
  apart holding 5 % of the highest, numbered 1, 2, ... from the left, the edges at the troughs.

``lane_model_of(x_m, lane_id)`` picks the first that applies (lane ids, else density); a cache keeps
one per recording (``TrajectoryCache.lane_models``), the streaming Predictor takes one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ded.errors import DedError

MIN_LANE_ROWS = 20  # a lane id with fewer rows is not a lane of the model (a stray id)
DENSITY_BIN_M = 0.1
DENSITY_SMOOTH_M = 0.3
MIN_LANE_APART_M = 2.5
MIN_PEAK_SHARE = 0.05


@dataclass(frozen=True)
class LaneModel:
    """The lanes of one road, left to right (module docstring).

    ``numbers`` (L,) lane numbers; ``centres_m`` (L,) and ``widths_m`` (L,) lateral, m; ``edges_m`` (L - 1,)
    the edges between neighbours, increasing; ``source`` how it was made (lane_ids, markings, density).
    """

    numbers: tuple[int, ...]
    centres_m: tuple[float, ...]
    widths_m: tuple[float, ...]
    edges_m: tuple[float, ...]
    source: str

    def __post_init__(self) -> None:
        if not self.numbers or len(self.edges_m) != len(self.numbers) - 1:
            raise DedError(f"a lane model needs at least one lane and one edge fewer than lanes, got "
                           f"{len(self.numbers)} lane(s) and {len(self.edges_m)} edge(s).")
        if np.any(np.diff(self.edges_m) < 0) or not np.isfinite(self.edges_m).all():
            raise DedError(f"a lane model's edges must be finite and increasing, got {list(self.edges_m)}.")

    def lane_of(self, x_m: np.ndarray) -> np.ndarray:
        """(...) int64: the lane number at each lateral position ``x_m`` (...) m."""
        index = np.searchsorted(np.asarray(self.edges_m, np.float64), np.asarray(x_m, np.float64), side="right")
        return np.asarray(self.numbers, np.int64)[index]

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(edges (L - 1,) float64, numbers (L,) float64): the form a scene carries."""
        return np.asarray(self.edges_m, np.float64), np.asarray(self.numbers, np.float64)

    def shifted(self, dx_m: float) -> LaneModel:
        """The same lanes ``dx_m`` further to the right."""
        return LaneModel(self.numbers, tuple(c + dx_m for c in self.centres_m), self.widths_m,
                         tuple(e + dx_m for e in self.edges_m), self.source)

    def to_dict(self) -> dict:
        return {"numbers": list(self.numbers), "centres_m": list(self.centres_m), "widths_m": list(self.widths_m),
                "edges_m": list(self.edges_m), "source": self.source}

    @classmethod
    def from_dict(cls, value: dict) -> LaneModel:
        try:
            return cls(tuple(int(n) for n in value["numbers"]), tuple(float(c) for c in value["centres_m"]),
                       tuple(float(w) for w in value["widths_m"]), tuple(float(e) for e in value["edges_m"]),
                       str(value["source"]))
        except (KeyError, TypeError, ValueError) as error:
            raise DedError(f"a lane model {value!r} is not one ded wrote ({error}).") from None


def _from_centres(numbers, centres, source: str, edges=None) -> LaneModel:
    centres = np.asarray(centres, np.float64)
    edges = (centres[1:] + centres[:-1]) / 2 if edges is None else np.asarray(edges, np.float64)
    inner = np.diff(edges)
    outer = float(np.median(inner)) if len(inner) else (float(centres[1] - centres[0]) if len(centres) > 1 else 3.5)
    widths = np.concatenate([[outer], inner, [outer]]) if len(edges) else np.asarray([outer])
    return LaneModel(tuple(int(n) for n in numbers), tuple(float(c) for c in centres), tuple(float(w) for w in widths),
                     tuple(float(e) for e in edges), source)


def from_lane_ids(x_m: np.ndarray, lane_id: np.ndarray, min_rows: int = MIN_LANE_ROWS) -> LaneModel | None:
    """The lanes of the rows' lane ids (module docstring); None where no lane has ``min_rows`` rows."""
    x_m, lane_id = np.asarray(x_m, np.float64), np.asarray(lane_id, np.int64)
    known = lane_id >= 0
    numbers, counts = np.unique(lane_id[known], return_counts=True)
    numbers = numbers[counts >= min_rows]
    if len(numbers) == 0:
        return None
    centres = np.array([np.median(x_m[lane_id == n]) for n in numbers])
    order = np.argsort(centres, kind="stable")
    return _from_centres(numbers[order], centres[order], "lane_ids")


def from_markings(lines_m) -> LaneModel:
    """The lanes between lane lines at lateral positions ``lines_m`` (recording frame, m): lane 1 the leftmost."""
    lines = np.sort(np.asarray(lines_m, np.float64))
    if len(lines) < 2 or not np.isfinite(lines).all():
        raise DedError(f"lane markings {list(lines_m)}: expected at least two finite lane lines.")
    centres = (lines[1:] + lines[:-1]) / 2
    model = _from_centres(np.arange(1, len(centres) + 1), centres, "markings", edges=lines[1:-1])
    return LaneModel(model.numbers, model.centres_m, tuple(float(w) for w in np.diff(lines)), model.edges_m, "markings")


def from_density(x_m: np.ndarray) -> LaneModel:
    """Lanes as the peaks of the lateral positions' density, edges at the troughs between (module docstring)."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.signal import find_peaks

    x = np.asarray(x_m, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        raise DedError("no lateral positions to estimate lanes from.")
    bins = x.min() - 1.0 + DENSITY_BIN_M * np.arange(int(np.ceil((x.max() - x.min() + 2.0) / DENSITY_BIN_M)) + 1)
    # (the grid starts at the data: a road shifted across gets the same bins, shifted)
    counts, _ = np.histogram(x, bins=bins)
    smooth = gaussian_filter1d(counts.astype(np.float64), sigma=DENSITY_SMOOTH_M / DENSITY_BIN_M)
    peaks, _ = find_peaks(smooth, distance=int(round(MIN_LANE_APART_M / DENSITY_BIN_M)),
                          height=smooth.max() * MIN_PEAK_SHARE)
    if len(peaks) == 0:
        peaks = np.asarray([int(np.argmax(smooth))])
    centre = (bins[:-1] + bins[1:]) / 2
    troughs = [_trough(centre[a:b + 1], smooth[a:b + 1]) for a, b in zip(peaks[:-1], peaks[1:], strict=True)]
    return _from_centres(np.arange(1, len(peaks) + 1), centre[peaks], "density", edges=troughs)


def _trough(x: np.ndarray, density: np.ndarray) -> float:
    """The middle of the lowest stretch of ``density`` (within 1e-6 of its peak above the minimum): an
    empty gap between two lanes gets its middle, the same from either side of the road."""
    low = np.flatnonzero(density <= density.min() + 1e-6 * density.max())
    return float((x[low[0]] + x[low[-1]]) / 2)


def lane_model_of(x_m: np.ndarray, lane_id: np.ndarray, markings_m=None) -> LaneModel:
    """A recording's lane model from its rows: its lane ids, else its markings, else the density (module docstring)."""
    model = from_lane_ids(x_m, lane_id)
    if model is not None:
        return model
    if markings_m is not None:
        return from_markings(markings_m)
    return from_density(x_m)


def markings_in_recording_frame(details: dict) -> list[float] | None:
    """highD's lane lines of one driving direction as lateral positions of its Recording (None: not highD)."""
    lines = details.get("lane_markings_m")
    if not lines or "lateral_origin_m" not in details:
        return None
    sign, origin = float(details.get("sign", 1.0)), float(details["lateral_origin_m"])
    return sorted(sign * (float(m) - origin) for m in lines)
