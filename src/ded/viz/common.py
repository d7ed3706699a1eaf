"""What every figure shares: the look, the atomic save, the road's lanes from the data, a scene by its frame."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, collate_scenes
from ded.errors import DedError
from ded.io import atomic_path

FIGURE_SUFFIXES = (".png", ".pdf")
STYLE = {  # one colour per role, the same in every figure
    "history": "0.55",
    "truth": "black",
    "best": "tab:red",
    "mode": "tab:blue",
    "road": "0.35",
    "lane": "0.75",
    "vehicle": "0.2",
}
CAR_LENGTH_M, CAR_WIDTH_M = 4.5, 1.8  # drawn size of a vehicle (the cache keeps no vehicle size)


def new_figure(width_in: float, height_in: float):
    """A matplotlib Figure not registered with pyplot (nothing global, safe without a display)."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in), layout="constrained")


def check_figure_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise DedError(f"{path}: a figure is written as .png or .pdf (got {path.suffix or 'no suffix'}).")
    return path


def save_figure(figure, path: str | Path, dpi: int = 150) -> Path:
    """Write ``figure`` to ``path`` (.png or .pdf), renamed into place only when complete."""
    path = check_figure_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, dpi=dpi, format=path.suffix.lower().lstrip("."))
    return path


@dataclass(frozen=True)
class Lane:
    """One lane as the data show it: its id, its centre and edges across (m), and where along the road it was used."""

    lane_id: int
    centre_x: float
    left_x: float
    right_x: float
    y_min: float
    y_max: float


def lanes_of(cache: TrajectoryCache, tracks: np.ndarray, min_rows: int = 50) -> list[Lane]:
    """The lanes of the road around ``tracks``, from every row of those tracks.

    Where the rows carry lane ids, each lane's centre is the median lateral position of its rows and its
    extent along the road is where its rows are (ramps and auxiliary lanes are drawn only where they
    exist). Where most rows have no lane id (part of the partial NGSIM file), the lanes are the peaks of
    the lateral distribution of the positions, numbered 1, 2, ... from the left. Edges lie halfway to the
    neighbouring lanes' centres.
    """
    arrays = cache.arrays
    start = np.asarray(arrays["track_row_start"])[tracks]
    length = np.asarray(arrays["track_length"])[tracks]
    rows = np.concatenate([np.arange(s, s + n) for s, n in zip(start, length, strict=True)]) if len(tracks) else \
        np.zeros(0, np.int64)
    positions = np.asarray(arrays["positions"][rows], dtype=np.float64)
    lane_ids = np.asarray(arrays["lane_id"][rows]).astype(np.int64)
    found = []
    if len(rows) and (lane_ids >= 0).mean() >= 0.8:
        for lane in np.unique(lane_ids[lane_ids >= 0]):
            here = positions[lane_ids == lane]
            if len(here) >= min_rows:
                found.append((int(lane), float(np.median(here[:, 0])), *np.percentile(here[:, 1], [0.5, 99.5])))
    elif len(rows) >= min_rows:
        found = _lanes_from_positions(positions, min_rows)
    return _with_edges(sorted(found, key=lambda lane: lane[1]))


def _with_edges(found: list[tuple], apart_m: float = 2.0) -> list[Lane]:
    """Each lane's edges: halfway to the nearest lane on that side that runs beside it (a lane at about the
    same lateral position but elsewhere along the road, an on-ramp after an off-ramp, is not beside it),
    half a typical lane width out where there is none."""
    centres = np.array([lane[1] for lane in found])
    gaps = np.diff(centres)
    typical = float(np.median(gaps[gaps > apart_m])) if (gaps > apart_m).any() else 3.7
    lanes = []
    for lane_id, centre, y_min, y_max in found:
        beside = [c for _, c, lo, hi in found if abs(c - centre) > apart_m and min(hi, y_max) - max(lo, y_min) > 10.0]
        left = max((c for c in beside if c < centre), default=centre - typical)
        right = min((c for c in beside if c > centre), default=centre + typical)
        lanes.append(Lane(lane_id, centre, float((centre + left) / 2), float((centre + right) / 2),
                          float(y_min), float(y_max)))
    return lanes


def _lanes_from_positions(positions: np.ndarray, min_rows: int, bin_m: float = 0.2) -> list[tuple]:
    """Lane centres as the peaks (at least 2.5 m apart) of the smoothed histogram of lateral positions."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.signal import find_peaks

    x = positions[:, 0]
    edges = np.arange(x.min() - 1.0, x.max() + 1.0 + bin_m, bin_m)
    counts, _ = np.histogram(x, bins=edges)
    smooth = gaussian_filter1d(counts.astype(np.float64), sigma=0.5 / bin_m)
    peaks, _ = find_peaks(smooth, distance=int(2.5 / bin_m), height=max(smooth.max() * 0.05, 1.0))
    centres = (edges[peaks] + edges[peaks + 1]) / 2
    found = []
    for number, centre in enumerate(sorted(centres), start=1):
        here = positions[np.abs(x - centre) < 1.2]
        if len(here) >= min_rows:
            found.append((number, float(np.median(here[:, 0])), *np.percentile(here[:, 1], [0.5, 99.5])))
    return found


def draw_lanes(ax, lanes: list[Lane], y_range: tuple[float, float]) -> None:
    """Lane edges as lines (the outermost solid, the rest dashed) and lane ids at the left edge of the view."""
    if not lanes:
        return
    inner = {round(edge, 1) for lane in lanes for edge in (lane.left_x, lane.right_x)
             if sum(other.left_x - 0.05 < edge < other.right_x + 0.05 for other in lanes) > 1}
    edges: dict[float, list[float]] = {}  # each edge once (two lanes share it), over where either lane runs
    for lane in lanes:
        for edge in (lane.left_x, lane.right_x):
            span = edges.setdefault(round(edge, 1), [lane.y_min, lane.y_max])
            span[0], span[1] = min(span[0], lane.y_min), max(span[1], lane.y_max)
    for edge, (low, high) in edges.items():
        y0, y1 = max(low, y_range[0]), min(high, y_range[1])
        if y1 > y0:
            solid = edge not in inner  # the road's edge: no other lane beyond it
            ax.plot([y0, y1], [edge, edge], color=STYLE["road"] if solid else STYLE["lane"],
                    lw=1.0 if solid else 0.7, ls="-" if solid else (0, (6, 6)), zorder=1)
    for lane in lanes:
        y0, y1 = max(lane.y_min, y_range[0]), min(lane.y_max, y_range[1])
        if y1 <= y0:
            continue
        ax.text(y0 + 1.0, lane.centre_x, f"{lane.lane_id}", fontsize=6, color="0.5", va="center", ha="left",
                zorder=1, clip_on=True)


class SceneIndex:
    """The scenes of a cache by (recording, frame): every anchor where some agent has a full 3 s history
    (``partition`` 'all'), or a partition's target anchors."""

    def __init__(self, cache: TrajectoryCache, partition: str = "all") -> None:
        self.cache = cache
        self.partition = partition
        self.dataset = SceneDataset(cache, partition=partition, stride=1, require_future=partition != "all")

    def recording_index(self, recording: str | None) -> int:
        names = self.cache.recording_names
        if recording is None:
            return 0
        if recording not in names:
            raise DedError(f"{self.cache.root}: no recording {recording!r}; it holds {', '.join(names)}.")
        return names.index(recording)

    def frames(self, recording: int) -> np.ndarray:
        """The anchor frames of recording index ``recording``, ascending."""
        return np.sort(self.dataset.anchor_frame[self.dataset.anchor_recording == recording])

    def batch(self, recording: int, frame: int | None):
        """The Batch of the scene at ``frame`` (the middle anchor when None); errors name the frames there are."""
        names = self.cache.recording_names
        here = np.flatnonzero(self.dataset.anchor_recording == recording)
        who = "no agent with a full 3 s history" if self.partition == "all" else f"no {self.partition} target"
        if len(here) == 0:
            raise DedError(f"{self.cache.root}: recording {names[recording]} has no anchor ({who} at any frame).")
        if frame is None:
            frames = self.dataset.anchor_frame[here]
            position = int(here[np.argsort(frames)[len(here) // 2]])
        else:
            match = here[self.dataset.anchor_frame[here] == frame]
            if len(match) == 0:
                frames = self.dataset.anchor_frame[here]
                raise DedError(
                    f"{self.cache.root}: recording {names[recording]} has no anchor at frame {frame} ({who} then); "
                    f"its {'' if self.partition == 'all' else self.partition + ' '}anchors run from frame "
                    f"{int(frames.min())} to {int(frames.max())}."
                )
            position = int(match[0])
        return collate_scenes([self.dataset[position]])


def find_scene(cache: TrajectoryCache, recording: str | None, frame: int | None, partition: str = "all"):
    """The Batch of one scene: recording ``recording`` (name; the first when None) at ``frame`` (the middle
    anchor of the partition when None), with every agent present then; errors name what exists."""
    index = SceneIndex(cache, partition)
    return index.batch(index.recording_index(recording), frame)
