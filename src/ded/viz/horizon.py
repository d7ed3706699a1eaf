"""`ded plot horizon`: RMSE against horizon with 95 % intervals for several results (Table I as a figure)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ded.errors import DedError
from ded.viz.common import new_figure, save_figure

HORIZONS_S = np.arange(1, 6)


def read_result(path: str | Path) -> tuple[str, dict]:
    """The label and metrics of a results JSON: from `ded evaluate --json`, `ded score --json` or a bench
    entry (``OUT/results/ENTRY.json``)."""
    path = Path(path)
    try:
        payload = json.loads(path.read_text())
    except FileNotFoundError:
        raise DedError(f"{path}: no such results file.") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DedError(f"{path}: not a JSON file ({error}).") from None
    if not isinstance(payload, dict):
        raise DedError(f"{path}: expected a JSON object from `ded evaluate --json`, `ded score --json` or a bench entry.")
    result = payload.get("result", payload) if isinstance(payload.get("result"), dict) else payload
    for key in ("rmse_m", "rmse_ci95_m"):
        value = np.asarray(result.get(key), dtype=object)
        if result.get(key) is None or value.shape[:1] != (5,):
            raise DedError(f"{path}: field {key} is missing or not 5 values (1..5 s); expected a results JSON "
                           "of `ded evaluate`, `ded score` or `ded bench`.")
    label = payload.get("label") or result.get("model") or path.stem
    return str(label), result


def plot_horizon(results: list[str | Path], out: str | Path, labels: list[str] | None = None,
                 title: str | None = None) -> Path:
    """One line per result (RMSE at 1..5 s) with its 95 % interval as a band; the data named in the title.
    When one result is constant velocity's (model ``cv``), a second panel shows every RMSE as a share of it."""
    if labels is not None and len(labels) != len(results):
        raise DedError(f"--label was given {len(labels)} times for {len(results)} results; give one per result or none.")
    entries = [read_result(path) for path in results]
    cv = next((np.asarray(result["rmse_m"], dtype=float) for _, result in entries if result.get("model") == "cv"), None)
    figure = new_figure(7.0 if cv is None else 12.0, 4.4)
    ax, relative = (figure.subplots(), None) if cv is None else figure.subplots(1, 2)
    described = set()
    order = np.argsort([-float(result["rmse_m"][-1]) for _, result in entries])  # worst first: the legend reads down
    for rank, i in enumerate(order):
        label, result = entries[i]
        label = labels[i] if labels else label
        rmse = np.asarray(result["rmse_m"], dtype=float)
        interval = np.asarray(result["rmse_ci95_m"], dtype=float)
        colour = f"C{rank % 10}"
        ax.fill_between(HORIZONS_S, interval[:, 0], interval[:, 1], color=colour, alpha=0.15, lw=0)
        ax.plot(HORIZONS_S, rmse, color=colour, marker="o", ms=4, lw=1.4, label=f"{label}: {rmse[-1]:.2f} m at 5 s")
        if relative is not None:
            relative.fill_between(HORIZONS_S, interval[:, 0] / cv, interval[:, 1] / cv, color=colour, alpha=0.12, lw=0)
            relative.plot(HORIZONS_S, rmse / cv, color=colour, marker="o", ms=4, lw=1.4,
                          label=f"{label}: {rmse[-1] / cv[-1]:.2f} x at 5 s")
        described.add((", ".join(result.get("recordings", [])), result.get("partition"), result.get("anchor_stride"),
                       result.get("n_targets")))
    for panel in (ax, relative):
        if panel is None:
            continue
        panel.set_xticks(HORIZONS_S, [f"{h} s" for h in HORIZONS_S])
        panel.set_xlabel("prediction horizon", fontsize=8)
        panel.tick_params(labelsize=7)
        panel.grid(alpha=0.3)
        panel.legend(fontsize=7, frameon=False, loc="upper left" if panel is ax else "lower left")
    ax.set_ylabel("RMSE of the most likely mode (m)", fontsize=8)
    if relative is not None:
        relative.set_ylabel("RMSE / constant velocity's RMSE", fontsize=8)
    if len(described) == 1:
        recordings, partition, stride, targets = next(iter(described))
        data = f"{recordings}, {partition} partition, anchor stride {stride}, {targets:,} targets" if targets else ""
    else:
        data = "results on different data: compare with care"
    figure.suptitle(title or f"RMSE against horizon, bands: 95 % intervals over vehicles\n{data}", fontsize=8)
    return save_figure(figure, out)
