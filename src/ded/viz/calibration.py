"""`ded plot calibration`: the paper's endpoint-calibration figure, from our model, for one agent.

ED's endpoint density (contours of the kernel density of its M samples, the very density the
calibration reads), EP's K candidates with their NLL under it and their calibrated probability, the
chosen endpoint (the most likely candidate), the true endpoint and constant velocity's, in the
agent's frame at 5 s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ded.data.cache import TrajectoryCache
from ded.errors import DedError
from ded.models.ded.model import DED, require_full_ded
from ded.units import STEP_DT_S
from ded.viz.common import STYLE, find_scene, new_figure, save_figure


def _pick_agent(batch, vehicle: int | None, partition: str) -> int:
    """The agent index: ``vehicle``, or the scored target whose true 5 s endpoint is farthest from constant
    velocity's (an illustrative case; the choice uses the truth, the figure's content does not)."""
    ids = batch.vehicle_id[0]
    if vehicle is not None:
        match = torch.nonzero((ids == vehicle) & batch.agent_valid[0]).flatten()
        if len(match) == 0:
            raise DedError(f"vehicle {vehicle} is not on the road at frame {int(batch.frame[0])}.")
        index = int(match[0])
        if not bool(batch.history_valid[0, index].all()):
            raise DedError(f"vehicle {vehicle} has less than 3 s of history at frame {int(batch.frame[0])}; "
                           "DED predicts agents with a full history.")
        return index
    targets = batch.target_mask(partition)[0]
    if not targets.any():
        raise DedError(f"no {partition} target (full history and future) at frame {int(batch.frame[0])}; "
                       "give --vehicle or another --frame.")
    history = batch.history[0]
    velocity = (history[:, -1] - history[:, -2]) / (2 * STEP_DT_S)
    cv_end = velocity * 5.0
    departure = (batch.future[0, :, -1] - cv_end).norm(dim=-1).masked_fill(~targets, -1.0)
    return int(departure.argmax())


def plot_calibration(
    model: DED,
    cache: TrajectoryCache,
    out: str | Path,
    recording: str | None = None,
    frame: int | None = None,
    vehicle: int | None = None,
    partition: str = "test",
    seed: int = 0,
    grid: int = 120,
) -> Path:
    """Write the calibration figure of one agent (a full DED: EP and ED) and return its path."""
    require_full_ded(model, "the calibration figure needs")
    batch = find_scene(cache, recording, frame, partition=partition if vehicle is None else "all")
    index = _pick_agent(batch, vehicle, partition)
    select = torch.zeros_like(batch.agent_valid)
    select[0, index] = True
    model.eval()
    with torch.inference_mode():
        inputs = model.encode(batch, select, noise_seed=seed)
        view = model.calibration_view(inputs).chosen(inputs)  # the selected agent's row
        cal = model.config.calibration
        probs = model.calibrated_probs(view.nll, view.logits)[0].numpy()
        endpoints, nll = view.endpoints[0].numpy(), view.nll[0].numpy()
        samples = view.samples[0].numpy()
        lows, highs = np.vstack([samples, endpoints]).min(0), np.vstack([samples, endpoints]).max(0)
        pad = np.maximum((highs - lows) * 0.25, [1.5, 3.0])
        xs = np.linspace(lows[0] - pad[0], highs[0] + pad[0], grid)
        ys = np.linspace(lows[1] - pad[1], highs[1] + pad[1], grid)
        gx, gy = np.meshgrid(xs, ys, indexing="xy")
        points = torch.from_numpy(np.stack([gx.ravel(), gy.ravel()], axis=-1)[None].astype(np.float32))
        density = view.density.log_prob(points)[0].exp().reshape(gx.shape).double().numpy()
    history = batch.history[0, index].numpy()
    truth = batch.future[0, index].numpy() if bool(batch.future_valid[0, index].all()) else None
    velocity = (history[-1] - history[-2]) / (2 * STEP_DT_S)
    chosen = int(np.argmax(probs))

    figure = new_figure(10.0, 4.6)
    ax = figure.subplots()
    levels = np.quantile(density[density > density.max() * 1e-4], [0.5, 0.75, 0.9, 0.97]) if (density > 0).any() else None
    if levels is not None and len(np.unique(levels)) == len(levels):
        ax.contourf(gy, gx, density, levels=[*levels, density.max()], cmap="Greens", alpha=0.55, zorder=1)
        ax.contour(gy, gx, density, levels=levels, colors="tab:green", linewidths=0.6, zorder=2)
    ax.scatter(samples[:, 1], samples[:, 0], s=6, color="tab:green", alpha=0.7, zorder=3,
               label=f"ED samples (M = {len(samples)}) and their density")
    ax.plot(history[:, 1], history[:, 0], color=STYLE["history"], lw=1.5, zorder=3, label="past 3 s")
    if truth is not None:
        ax.plot(truth[:, 1], truth[:, 0], color=STYLE["truth"], lw=1.0, ls=(0, (3, 2)), zorder=3)
        ax.scatter([truth[-1, 1]], [truth[-1, 0]], marker="X", s=70, color=STYLE["truth"], zorder=6,
                   label="true endpoint")
    ax.scatter([velocity[1] * 5.0], [velocity[0] * 5.0], marker="+", s=80, color="0.4", zorder=6,
               label="constant velocity")
    for k, point in enumerate(endpoints):
        best = k == chosen
        ax.scatter([point[1]], [point[0]], marker="*" if best else "o", s=160 if best else 40, zorder=7,
                   color=STYLE["best"] if best else STYLE["mode"], edgecolor="white", linewidth=0.6,
                   label="chosen endpoint (lowest NLL)" if best and cal.logit_weight == 0 else
                   ("chosen endpoint" if best else ("EP candidates" if k == (1 if chosen == 0 else 0) else None)))
        ax.annotate(str(k + 1), (point[1], point[0]), textcoords="offset points", xytext=(5, 4),
                    fontsize=7, color=STYLE["best"] if best else "0.2", zorder=8)
    rows = ["candidate   NLL      p"] + [
        f"{k + 1:>5}{'*' if k == chosen else ' '}   {'inf' if not np.isfinite(v) else f'{v:6.2f}':>6}   {p:.2f}"
        for k, (v, p) in enumerate(zip(nll, probs, strict=True))]
    ax.text(0.99, 0.98, "\n".join(rows), transform=ax.transAxes, ha="right", va="top", fontsize=7,
            family="monospace", bbox={"facecolor": "white", "edgecolor": "0.8", "alpha": 0.9}, zorder=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.set_xlabel("along the road from the vehicle's position now (m)", fontsize=8)
    ax.set_ylabel("across (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, loc="upper left", frameon=False)
    name = cache.recording_names[int(batch.recording[0])]
    how = "the agent's own choice" if vehicle is not None else "the target whose future departs most from constant velocity"
    figure.suptitle(f"Endpoint calibration at 5 s: {name}, frame {int(batch.frame[0])}, vehicle "
                    f"{int(batch.vehicle_id[0, index])} ({how}); T = {cal.temperature:g}", fontsize=9)
    return save_figure(figure, out)
