"""Traffic statistics of real NGSIM and of simulated recordings, by one code path, with distances.

Usage:
  python benchmarks/traffic_stats.py [--real-head HEAD_TXT] [--real-csv PARTIAL_CSV]
      [--sim NAME=FILE[,FILE...] ...] [--out benchmarks/out/traffic-stats.json]
      [--markdown benchmarks/out/traffic-stats.md]

The reference is the head file's full-scene stretch (frames 300-577, see the data README); the
whole partial csv is shown beside it. Each simulated set is pooled over its files and compared
with the reference (`ded.sim.traffic_compare.compare`), target by target; a second table gives every
set lane by lane, ramps included (`ded.sim.lane_stats`).
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path

from ded.data.readers import read_ngsim
from ded.io import write_result_json
from ded.provenance import provenance
from ded.sim.lane_stats import LANES, lane_statistics
from ded.sim.traffic_compare import TARGETS, compare
from ded.sim.traffic_stats import traffic_statistics

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "ngsim"
FULL_SCENE_FRAMES = (300, 577)  # head file: scenes close to complete (data README)
REFERENCE = "real-head"


def _numbers(values, digits: int = 2) -> str:
    return " / ".join(f"{round(v, digits) + 0.0:.{digits}f}" for v in values)  # + 0.0: no "-0.00"


def _p(key: str, digits: int = 2) -> Callable[[dict], str]:
    return lambda s: _numbers(s[key].values(), digits)


# (label, target, values of one set, compare rows of the distance cell)
TABLE = [
    ("rows / vehicles / frames", "", lambda s: f"{s['rows']:,} / {s['vehicles']:,} / {s['frames']:,}", []),
    ("vehicles per frame", "", lambda s: f"{s['vehicles_per_frame']:.1f}", ["vehicles_per_frame"]),
    ("speed mean (m/s) / share below 15 m/s", "",
     lambda s: f"{s['speed_mean_mps']:.2f} / {s['share_below_15_mps']:.2f}", []),
    ("speed p5 / p25 / p50 / p75 / p95 (m/s)", "percentiles", _p("speed_percentiles_mps"),
     ["speed_percentiles_mps"]),
    ("space headway p5..p95 (m)", "percentiles", _p("space_headway_percentiles_m", 1),
     ["space_headway_percentiles_m"]),
    ("time headway p5..p95 (s)", "percentiles", _p("time_headway_percentiles_s"),
     ["time_headway_percentiles_s"]),
    ("headway pairs / frames skipped (unknown lane)", "",
     lambda s: f"{s['headway_pairs']:,} / {s['headway_frames_skipped_unknown_lane']:,}", []),
    ("longitudinal acceleration p5..p95 (m/s^2), 5 Hz", "wasserstein_iqr", _p("accel_long_percentiles_mps2"),
     ["accel_long_mps2"]),
    ("longitudinal jerk p5..p95 (m/s^3), 5 Hz", "wasserstein_iqr", _p("jerk_long_percentiles_mps3", 1),
     ["jerk_long_mps3"]),
    ("lateral acceleration p5..p95 (m/s^2), 5 Hz", "wasserstein_iqr", _p("accel_lat_percentiles_mps2"),
     ["accel_lat_mps2"]),
    ("lane changes per vehicle-km (changes / vehicle-km)", "lane_changes",
     lambda s: f"{s['lane_changes_per_vehicle_km']:.2f} ({s['lane_changes']:,} / {s['vehicle_km']:.1f})",
     ["lane_changes_per_vehicle_km"]),
    ("share of rows with a known lane", "", lambda s: f"{s['lane_known_share']:.2f}", []),
    ("lateral offset from lane centre p5..p95 (m), lanes 1-5", "wasserstein_iqr",
     _p("lateral_offset_percentiles_m"), ["lateral_offset_m"]),
    ("lateral offset autocorrelation 1 / 2 / 3 s", "", _p("lateral_offset_autocorrelation"),
     [f"lateral_offset_autocorrelation_{lag}s" for lag in (1, 2, 3)]),
    ("CV RMSE 1 / 2 / 3 / 4 / 5 s (m)", "cv_rmse",
     lambda s: _numbers(s["cv_rmse_m"]), [f"cv_rmse_{h}s" for h in range(1, 6)]),
    ("CV targets (anchors with f-30 and f+50)", "", lambda s: f"{s['cv_targets']:,}", []),
    ("CV 5 s residual along p5..p95 (m)", "wasserstein_iqr", _p("cv_residual_along_percentiles_m"),
     ["cv_residual_along_m"]),
    ("CV 5 s residual across p5..p95 (m)", "wasserstein_iqr", _p("cv_residual_across_percentiles_m"),
     ["cv_residual_across_m"]),
]
TARGET_TEXT = {
    "percentiles": f"max rel. diff <= {TARGETS['percentiles']}",
    "lane_changes": f"rel. diff <= {TARGETS['lane_changes']}",
    "cv_rmse": f"rel. diff <= {TARGETS['cv_rmse']} each",
    "wasserstein_iqr": f"W1/IQR <= {TARGETS['wasserstein_iqr']}",
}


def _sim_argument(text: str) -> tuple[str, list[Path]]:
    name, sep, files = text.partition("=")
    if not sep or not name or not files:
        raise argparse.ArgumentTypeError(f"expected NAME=FILE[,FILE...], got {text!r}")
    return name, [Path(f) for f in files.split(",") if f]


def _statistics(files: list[Path], frames: tuple[int, int] | None = None) -> tuple[dict, float]:
    started = time.perf_counter()
    recordings = [r for path in files for r in read_ngsim(path)]
    stats = traffic_statistics(recordings, frames=frames)
    stats["lanes"] = lane_statistics(recordings, frames=frames)
    stats["files"] = [str(path) for path in files]
    return stats, time.perf_counter() - started


def _distance_cell(distances: dict, keys: list[str]) -> str:
    if not keys:
        return ""
    rows = [distances["rows"][key] for key in keys]
    values = " / ".join(f"{row['distance']:.3f}" for row in rows)
    met = [row["met"] for row in rows if row["met"] is not None]
    return values + ("" if not met else " met" if all(met) else " **missed**")


def markdown(sets: dict[str, dict], distances: dict[str, dict]) -> str:
    """One table: statistics as rows; every set's values, then each sim's distance to the reference."""
    head = ["statistic", "target", *sets, *(f"{name} vs {REFERENCE}" for name in distances)]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for label, target, values, keys in TABLE:
        cells = [label, TARGET_TEXT.get(target, "")]
        cells += [values(stats) for stats in sets.values()]
        cells += [_distance_cell(d, keys) for d in distances.values()]
        lines.append("| " + " | ".join(cells) + " |")
    for name, d in distances.items():
        lines.append(f"\n{name}: {'all targets met' if d['all_met'] else 'targets missed'} against {REFERENCE} "
                     f"(frames {FULL_SCENE_FRAMES[0]}-{FULL_SCENE_FRAMES[1]} of the head file).")
    return "\n".join(lines) + "\n"


LANE_TABLE = [  # (label, key, format)
    ("share of rows", "row_share", "{:.3f}"),
    ("vehicles per frame", "vehicles_per_frame", "{:.1f}"),
    ("mean speed (m/s)", "speed_mean_mps", "{:.1f}"),
    ("flow (veh/h) at the lane's median Local_Y", "flow_vph", "{:.0f}"),
    ("fewest rows in a whole minute", "min_rows_per_minute", "{:.0f}"),
]


def lane_markdown(sets: dict[str, dict]) -> str:
    """Lane by lane (1-5 main, 6 auxiliary, 7 on-ramp, 8 off-ramp): a row per lane, a column per
    statistic, each cell every set's value in the order of the sets."""
    head = ["lane", *(label for label, _, _ in LANE_TABLE)]
    lines = [f"Each cell: {' / '.join(sets)}.", "", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for lane in LANES:
        cells = [str(lane)]
        for _, key, fmt in LANE_TABLE:
            values = [stats["lanes"][lane][key] for stats in sets.values()]
            cells.append(" / ".join("-" if isinstance(v, float) and not math.isfinite(v) else fmt.format(v)
                                    for v in values))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _json_ready(value):
    """NaN and infinity as null (strict JSON), numpy scalars as numbers."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real-head", type=Path, default=SHARED / "us101-0750am-0805am-head.txt")
    parser.add_argument("--real-csv", type=Path, default=SHARED / "us101-0750am-0805am-partial.csv")
    parser.add_argument("--sim", type=_sim_argument, action="append", default=[], metavar="NAME=FILE[,FILE...]")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "traffic-stats.json")
    parser.add_argument("--markdown", type=Path, default=REPO / "benchmarks" / "out" / "traffic-stats.md")
    args = parser.parse_args()
    names = [name for name, _ in args.sim]
    if len(set(names)) != len(names) or {REFERENCE, "real-csv"} & set(names):
        parser.error(f"--sim names must be unique and not {REFERENCE!r} or 'real-csv', got {names}")

    started = time.perf_counter()
    seconds = {}
    sets = {}
    sets[REFERENCE], seconds[REFERENCE] = _statistics([args.real_head], FULL_SCENE_FRAMES)
    sets["real-csv"], seconds["real-csv"] = _statistics([args.real_csv])
    for name, files in args.sim:
        sets[name], seconds[name] = _statistics(files)
    distances = {name: compare(sets[REFERENCE], sets[name]) for name in names}
    table = markdown(sets, distances) + "\nLane by lane:\n\n" + lane_markdown(sets)
    elapsed = time.perf_counter() - started

    report = {
        "command": shlex.join(sys.orig_argv),
        "reference": {"set": REFERENCE, "file": str(args.real_head), "frames": list(FULL_SCENE_FRAMES)},
        "targets": TARGETS,
        "sets": {name: {k: v for k, v in stats.items() if k != "samples"} for name, stats in sets.items()},
        "distances": distances,
        "seconds": {**{k: round(v, 3) for k, v in seconds.items()}, "total": round(elapsed, 3)},
        **provenance(),
    }
    for path in (args.out, args.markdown):
        path.parent.mkdir(parents=True, exist_ok=True)
    write_result_json(_json_ready(report), args.out)
    args.markdown.write_text(table)
    print(table)
    print(f"{elapsed:.1f} s; wrote {args.out} and {args.markdown}")


if __name__ == "__main__":
    main()
