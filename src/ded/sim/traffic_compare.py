"""Distances between two sets of traffic statistics (`ded.sim.traffic_stats`), and the targets a
simulator calibration must meet against real NGSIM.

Measures: percentile statistics by the largest relative difference ``|sim - real| / |real|`` over
p5..p95; lane changes per vehicle-km and CV RMSE (per horizon) by their relative difference;
quantities centred on zero by the 1-Wasserstein distance between the samples, divided by the real
inter-quartile range (so that 0.15 means "15 % of the real spread"); autocorrelations by their
absolute difference (no target: shown to guide, not to pass).
"""

from __future__ import annotations

import math

from scipy.stats import wasserstein_distance

from ded.sim.traffic_stats import SAMPLE_KEYS

__all__ = ["TARGETS", "compare"]

TARGETS = {  # the largest distance a calibrated simulator may have, per kind of measure
    "percentiles": 0.15,
    "lane_changes": 0.20,
    "cv_rmse": 0.10,
    "wasserstein_iqr": 0.15,
}
PERCENTILE_KEYS = ("speed_percentiles_mps", "space_headway_percentiles_m", "time_headway_percentiles_s")


def _ratio(difference: float, scale: float) -> float:
    """``difference / |scale|``, 0 when the difference is 0 (even on a zero scale), NaN stays NaN."""
    if math.isnan(difference) or math.isnan(scale):
        return float("nan")
    if difference == 0:
        return 0.0
    return difference / abs(scale) if scale != 0 else float("inf")


def _row(distance: float, measure: str, target: float | None) -> dict:
    met = None if target is None else bool(distance <= target)  # NaN compares False: missed
    return {"distance": float(distance), "measure": measure, "target": target, "met": met}


def compare(real: dict, sim: dict) -> dict:
    """Distance of ``sim`` from ``real`` per statistic, each with its target and met / missed.

    Returns ``{"rows": {statistic: {"distance", "measure", "target", "met"}}, "all_met": bool}``;
    ``met`` is None for a row without a target, and ``all_met`` looks at rows with one.
    """
    rows: dict[str, dict] = {}
    for key in PERCENTILE_KEYS:
        distances = [_ratio(abs(sim[key][p] - value), value) for p, value in real[key].items()]
        rows[key] = _row(max(distances), "max relative difference over p5..p95", TARGETS["percentiles"])
    rows["lane_changes_per_vehicle_km"] = _row(
        _ratio(abs(sim["lane_changes_per_vehicle_km"] - real["lane_changes_per_vehicle_km"]),
               real["lane_changes_per_vehicle_km"]),
        "relative difference", TARGETS["lane_changes"])
    horizons = []
    for seconds, (r, s) in enumerate(zip(real["cv_rmse_m"], sim["cv_rmse_m"], strict=True), start=1):
        horizons.append(_ratio(abs(s - r), r))
        rows[f"cv_rmse_{seconds}s"] = _row(horizons[-1], "relative difference", TARGETS["cv_rmse"])
    rows["cv_rmse_max"] = _row(max(horizons), "max relative difference over 1..5 s", TARGETS["cv_rmse"])
    for sample_key, percentile_key in SAMPLE_KEYS.items():
        real_values, sim_values = real["samples"][sample_key], sim["samples"][sample_key]
        if len(real_values) == 0 or len(sim_values) == 0:
            distance = float("nan")
        else:
            distance = float(wasserstein_distance(real_values, sim_values))
        iqr = real[percentile_key]["p75"] - real[percentile_key]["p25"]
        rows[sample_key] = _row(_ratio(distance, iqr), "W1 / real IQR", TARGETS["wasserstein_iqr"])
    for lag, value in real["lateral_offset_autocorrelation"].items():
        rows[f"lateral_offset_autocorrelation_{lag}"] = _row(
            abs(sim["lateral_offset_autocorrelation"][lag] - value), "absolute difference", None)
    rows["vehicles_per_frame"] = _row(
        _ratio(abs(sim["vehicles_per_frame"] - real["vehicles_per_frame"]), real["vehicles_per_frame"]),
        "relative difference", None)
    return {"rows": rows, "all_met": all(row["met"] for row in rows.values() if row["met"] is not None)}
