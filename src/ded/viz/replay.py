"""`ded plot replay`: an animation of a stretch of a recording, every agent's predicted modes updating
frame by frame as in a running system (GIF; MP4 where ffmpeg is available)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ded.data.cache import TrajectoryCache
from ded.errors import DedError
from ded.io import atomic_path
from ded.models.base import TrajectoryModel
from ded.viz.common import SceneIndex, lanes_of, new_figure
from ded.viz.scene import KEY, SceneDrawing, draw_scene, lateral_limits

ANIMATION_SUFFIXES = (".gif", ".mp4")


def check_animation_path(path: str | Path) -> Path:
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise DedError(f"{path}: a replay is written as .gif or .mp4 (got {path.suffix or 'no suffix'}).")
    if suffix == ".mp4":
        from matplotlib import animation

        if not animation.writers.is_available("ffmpeg"):
            raise DedError(f"{path}: writing .mp4 needs ffmpeg on the PATH, which this machine lacks; write a .gif.")
    return path


def plot_replay(
    cache: TrajectoryCache,
    out: str | Path,
    model: TrajectoryModel | None,
    recording: str | None = None,
    start: int | None = None,
    seconds: float = 8.0,
    every: int = 2,
    vehicle: int | None = None,
    window_m: tuple[float, float] = (60.0, 140.0),
    fps: float | None = None,
    seed: int = 0,
) -> dict:
    """Animate ``seconds`` of a recording from frame ``start`` (the middle of the recording when None),
    one animation frame every ``every`` recording frames (each re-predicted from what is known then),
    over a window of road that follows ``vehicle`` (or stays where the traffic was at the start).
    Plays in real time by default. Returns the path, the frame count, the time between shown frames
    (and the playing rate) and the prediction time per frame."""
    out = check_animation_path(out)
    from matplotlib import animation

    index = SceneIndex(cache)
    rec = index.recording_index(recording)
    frames = index.frames(rec)
    if start is None:
        start = int(frames[len(frames) // 2])
    frame_dt_s = 1.0 / cache.frame_rates_hz[rec]  # the recording's own frames (0.1 s NGSIM, 0.04 s highD)
    wanted = np.arange(start, start + int(round(seconds / frame_dt_s)) + 1, every)
    shown = wanted[np.isin(wanted, frames)]
    if len(shown) == 0:
        raise DedError(f"{cache.root}: recording {cache.recording_names[rec]} has no anchor between frames "
                       f"{int(wanted[0])} and {int(wanted[-1])}; its anchors run from {int(frames.min())} to "
                       f"{int(frames.max())}.")
    # the frames actually shown are anchors (a 25 Hz recording keeps every 5th frame): time them by their spacing
    step_s = (int(np.diff(shown).min()) if len(shown) > 1 else every) * frame_dt_s
    name = cache.recording_names[rec]
    drawings, timings = [], []
    for frame in shown:
        batch = index.batch(rec, int(frame))
        begun = time.perf_counter()
        drawings.append(SceneDrawing.of(batch, model, name, seed))
        timings.append(time.perf_counter() - begun)
    first = drawings[0]
    tracks = np.unique(np.concatenate([index.batch(rec, int(f)).track[0].numpy() for f in shown[:: max(1, len(shown) // 4)]]))
    lanes = lanes_of(cache, tracks[tracks >= 0])
    lateral = lateral_limits(lanes, first)
    if vehicle is not None:
        first.index_of(vehicle)  # a clear error when the vehicle is not there at the start
    centre = float(np.median(first.anchor[:, 1]))
    span = window_m[0] + window_m[1]
    figure = new_figure(12.0, 0.9 + 0.92 * 12.0 * (lateral[1] - lateral[0]) / span + 0.5)
    ax = figure.subplots()
    figure.text(0.5, 0.0, KEY, ha="center", va="bottom", fontsize=7, color="0.3")

    def draw(i: int):
        drawing = drawings[i]
        ax.clear()
        highlight = None
        mid = centre
        if vehicle is not None and (drawing.vehicle_id == vehicle).any():
            highlight = drawing.index_of(vehicle)
            mid = float(drawing.anchor[highlight, 1]) + (window_m[1] - window_m[0]) / 2
        y_range = (mid - span / 2, mid + span / 2)
        draw_scene(ax, drawing, lanes, y_range, highlight, labels=vehicle is not None)
        ax.set_ylim(lateral[1], lateral[0])
        ax.set_ylabel("across (m)", fontsize=7)
        ax.set_xlabel("along the road (m); to scale", fontsize=7)
        model_name = model.name if model is not None else "no model"
        ax.set_title(f"{name}, frame {drawing.frame} (t = {(drawing.frame - shown[0]) * frame_dt_s:.1f} s); "
                     f"predictions: {model_name}, re-predicted every {step_s:.1f} s", fontsize=8)
        return []

    movie = animation.FuncAnimation(figure, draw, frames=len(drawings), blit=False)
    rate = fps or 1.0 / step_s
    suffix = out.suffix.lower()
    writer = animation.PillowWriter(fps=rate) if suffix == ".gif" else animation.FFMpegWriter(fps=rate)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, keep_suffix=True) as temporary:
        movie.save(temporary, writer=writer, dpi=100)
    per_frame = np.asarray(timings) * 1000.0
    return {"path": str(out), "frames": len(drawings), "first_frame": int(shown[0]), "last_frame": int(shown[-1]),
            "seconds_per_frame": float(step_s), "frames_per_second": float(rate),
            "predict_ms_median": float(np.median(per_frame)), "predict_ms_p95": float(np.percentile(per_frame, 95))}
