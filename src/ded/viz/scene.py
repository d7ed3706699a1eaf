"""`ded plot scene`: one anchor frame of a recording, to scale, with every agent's past, truth and predicted modes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ded.data.batch import Batch
from ded.data.cache import TrajectoryCache
from ded.errors import DedError
from ded.models.base import TrajectoryModel
from ded.viz.common import (
    CAR_LENGTH_M,
    CAR_WIDTH_M,
    STYLE,
    Lane,
    draw_lanes,
    find_scene,
    lanes_of,
    new_figure,
    save_figure,
)

KEY = ("grey: the past 3 s · black dashed: what happened · red: the most likely prediction · "
       "blue: the other modes, opacity = probability")


@dataclass
class SceneDrawing:
    """One scene in the recording's frame (metres, x lateral, y along the road), ready to draw."""

    vehicle_id: np.ndarray  # (N,)
    anchor: np.ndarray  # (N, 2)
    history: np.ndarray  # (N, 16, 2), NaN where not observed
    truth: np.ndarray  # (N, 25, 2), NaN where unknown
    modes: np.ndarray | None  # (N, K, 25, 2), NaN rows for agents not predicted
    probs: np.ndarray | None  # (N, K)
    predicted: np.ndarray  # (N,) bool: full history, so predicted
    frame: int
    recording: str

    @classmethod
    def of(cls, batch: Batch, model: TrajectoryModel | None, recording: str, seed: int = 0) -> SceneDrawing:
        """Scene 0 of ``batch``, predicted by ``model`` (every agent with a full history) when given."""
        valid = batch.agent_valid[0]
        origin = (batch.scene_origin[0] + batch.position[0].double()).numpy()[valid.numpy()]  # (N, 2)
        full = (batch.agent_valid & batch.history_valid.all(dim=-1))  # (1, N)

        def absolute(relative, observed):
            points = origin[:, None, :] + relative[0][valid].double().numpy()
            points[~observed[0][valid].numpy()] = np.nan
            return points

        modes = probs = None
        if model is not None:
            prediction = model.predict(batch, full, noise_seed=seed)
            modes = origin[:, None, None, :] + prediction.trajectories[0][valid].double().numpy()
            probs = prediction.probs[0][valid].double().numpy()
            modes[~full[0][valid].numpy()] = np.nan
        return cls(
            vehicle_id=batch.vehicle_id[0][valid].numpy(), anchor=origin,
            history=absolute(batch.history, batch.history_valid), truth=absolute(batch.future, batch.future_valid),
            modes=modes, probs=probs, predicted=full[0][valid].numpy(), frame=int(batch.frame[0]), recording=recording,
        )

    def y_extent(self) -> tuple[float, float]:
        """Along the road: from the rearmost vehicle's past to the frontmost vehicle (its future runs on)."""
        y = np.concatenate([self.history[..., 1].ravel(), self.anchor[:, 1]])
        return float(np.nanmin(y)) - CAR_LENGTH_M, float(np.nanmax(self.anchor[:, 1])) + 20.0

    def index_of(self, vehicle: int) -> int:
        match = np.flatnonzero(self.vehicle_id == vehicle)
        if len(match) == 0:
            raise DedError(f"vehicle {vehicle} is not on the road at frame {self.frame} of {self.recording}; "
                           f"there are {', '.join(map(str, sorted(self.vehicle_id.tolist())[:20]))}"
                           + (" ..." if len(self.vehicle_id) > 20 else "") + ".")
        return int(match[0])


def draw_scene(ax, drawing: SceneDrawing, lanes: list[Lane], y_range: tuple[float, float],
               highlight: int | None = None, labels: bool = False) -> None:
    """Draw ``drawing`` on ``ax`` between ``y_range`` (along the road, to scale: 1 m is 1 m both ways)."""
    from matplotlib.patches import Rectangle

    draw_lanes(ax, lanes, y_range)
    in_view = (drawing.anchor[:, 1] > y_range[0] - 40) & (drawing.anchor[:, 1] < y_range[1] + 40)
    for i in np.flatnonzero(in_view):
        hist, truth = drawing.history[i], drawing.truth[i]
        focus = highlight is None or i == highlight
        ax.plot(hist[:, 1], hist[:, 0], color=STYLE["history"], lw=1.0, zorder=2)
        ax.plot(truth[:, 1], truth[:, 0], color=STYLE["truth"], lw=0.9, ls=(0, (3, 2)), zorder=3,
                alpha=1.0 if focus else 0.4)
        if drawing.modes is not None and drawing.predicted[i]:
            probs = drawing.probs[i]
            best = int(np.argmax(probs))
            for k in np.argsort(probs):
                path = drawing.modes[i, k]
                if k == best:
                    ax.plot(path[:, 1], path[:, 0], color=STYLE["best"], lw=1.6 if focus else 1.0, zorder=5,
                            alpha=1.0 if focus else 0.5)
                else:
                    ax.plot(path[:, 1], path[:, 0], color=STYLE["mode"], lw=1.0, zorder=4,
                            alpha=float(np.clip(0.15 + 0.85 * probs[k] / max(probs.max(), 1e-9), 0.15, 1.0))
                            * (1.0 if focus else 0.5))
        x, y = drawing.anchor[i]
        ax.add_patch(Rectangle((y - CAR_LENGTH_M, x - CAR_WIDTH_M / 2), CAR_LENGTH_M, CAR_WIDTH_M, zorder=6,
                               facecolor=STYLE["best"] if i == highlight else "white",
                               edgecolor=STYLE["vehicle"], lw=0.6))
        if (labels or i == highlight) and y_range[0] < y < y_range[1]:
            ax.text(y - CAR_LENGTH_M / 2, x - CAR_WIDTH_M / 2 - 0.3, str(int(drawing.vehicle_id[i])), fontsize=5,
                    ha="center", va="bottom", color="0.25", zorder=7, clip_on=True)
    ax.set_xlim(*y_range)
    ax.set_aspect("equal")
    ax.invert_yaxis()  # lane 1 (the left lane, smallest x) on top, traffic driving to the right
    ax.tick_params(labelsize=7)


def lateral_limits(lanes: list[Lane], drawing: SceneDrawing) -> tuple[float, float]:
    if lanes:
        low = min(lane.left_x for lane in lanes)
        high = max(lane.right_x for lane in lanes)
    else:
        low, high = float(np.nanmin(drawing.anchor[:, 0])), float(np.nanmax(drawing.anchor[:, 0]))
    return low - 1.5, high + 1.5


def plot_scene(
    cache: TrajectoryCache,
    out: str | Path,
    model: TrajectoryModel | None = None,
    recording: str | None = None,
    frame: int | None = None,
    vehicle: int | None = None,
    panel_m: float = 160.0,
    window_m: tuple[float, float] = (40.0, 100.0),
    seed: int = 0,
    title: str | None = None,
) -> Path:
    """Write the figure of one scene: the whole stretch of road in panels of ``panel_m`` metres, or, with
    ``vehicle``, one panel from ``window_m[0]`` behind it to ``window_m[1]`` ahead, that vehicle in red."""
    batch = find_scene(cache, recording, frame)
    name = cache.recording_names[int(batch.recording[0])]
    drawing = SceneDrawing.of(batch, model, name, seed)
    lanes = lanes_of(cache, batch.track[0][batch.agent_valid[0]].numpy())
    lateral = lateral_limits(lanes, drawing)
    if vehicle is not None:
        highlight = drawing.index_of(vehicle)
        y = drawing.anchor[highlight, 1]
        ranges = [(y - window_m[0], y + window_m[1])]
    else:
        highlight = None
        low, high = drawing.y_extent()
        count = max(1, math.ceil((high - low) / panel_m))
        ranges = [(low + i * panel_m, low + (i + 1) * panel_m) for i in range(count)]
    span = ranges[0][1] - ranges[0][0]
    width = 12.0
    height = 0.7 + len(ranges) * (0.92 * width * (lateral[1] - lateral[0]) / span + 0.5)
    figure = new_figure(width, height)
    axes = figure.subplots(len(ranges), 1, squeeze=False)[:, 0]
    for ax, y_range in zip(axes, ranges, strict=True):
        draw_scene(ax, drawing, lanes, y_range, highlight, labels=vehicle is not None)
        ax.set_ylim(lateral[1], lateral[0])
        ax.set_ylabel("across (m)", fontsize=7)
    axes[-1].set_xlabel("along the road (m, recording frame); to scale", fontsize=7)
    who = f", vehicle {vehicle}" if vehicle is not None else f", {len(drawing.vehicle_id)} vehicles"
    model_name = model.name if model is not None else "no model"
    figure.suptitle(title or f"{name}, frame {drawing.frame}{who}; predictions: {model_name}", fontsize=9)
    figure.text(0.5, 0.0, KEY, ha="center", va="bottom", fontsize=7, color="0.3")
    return save_figure(figure, out)
