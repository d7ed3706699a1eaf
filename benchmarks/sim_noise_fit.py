"""Fit the simulator's measurement noise to NGSIM's short-horizon statistics.

Usage:
  python benchmarks/sim_noise_fit.py --clean CLEAN_TXT [--scenario us101-like] [--real HEAD_TXT]
      [--frames 3000] [--out benchmarks/out/sim-noise-fit.json]

CLEAN_TXT is a recording of the scenario made with ``ded simulate --no-noise`` (SUMO's traffic and the
drivers' wander). The noise model of ``ded.sim.positions`` (smoothed errors along and across the
road, a second fast one along it, a white part, sparse jitter) is added to it for each candidate, bounded as the simulator bounds
it, and scored against the real file (the head file, the only complete real scenes) on: constant
velocity's RMSE at 1, 2 and 5 s, the share of 5 Hz rows with |a| > 3 m/s^2, and the spectrum of the
5 Hz longitudinal acceleration (`accel_spectrum`). A coarse grid, then a local refinement; the best
candidate and every score go to the JSON, the candidate's values into the scenario's ``noise:``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from ded.data.classic_txt import NGSIM_COLUMNS
from ded.data.readers import read_ngsim
from ded.io import write_result_json
from ded.provenance import provenance
from ded.sim.positions import bounded, displacements
from ded.sim.scenario import load_scenario
from ded.sim.traffic_stats import traffic_statistics
from ded.units import FEET_TO_METRES

REPO = Path(__file__).resolve().parents[1]
HEAD = REPO.parent / "shared" / "data" / "ngsim" / "us101-0750am-0805am-head.txt"
SEGMENT = 32  # 5 Hz samples per periodogram segment (6.4 s)
BANDS_HZ = ((0.0, 0.5), (0.5, 1.0), (1.0, 1.5), (1.5, 2.51))
# relative weight of each statistic's squared relative error in the fit
WEIGHTS = {"cv_1s": 20.0, "cv_2s": 2.0, "cv_5s": 1.0, "share_abs_a_above_3": 1.0, "spectrum": 1.0}


def accel_spectrum(recording) -> dict:
    """Power of the 5 Hz longitudinal acceleration ((p(f) - 2 p(f-2) + p(f-4)) / 0.2^2) in bands,
    Welch-style: segments of `SEGMENT` samples along each track, mean removed, Hann window."""
    vehicle, frame, y = recording.vehicle_id, recording.frame, recording.y_m
    starts = np.flatnonzero(np.r_[True, (vehicle[1:] != vehicle[:-1]) | (frame[1:] != frame[:-1] + 1)])
    ends = np.append(starts[1:], len(y))
    window = np.hanning(SEGMENT)
    power, segments = np.zeros(SEGMENT // 2 + 1), 0
    for start, end in zip(starts, ends, strict=True):
        p = y[start:end:2]
        a = (p[2:] - 2 * p[1:-1] + p[:-2]) / 0.04
        for k in range(len(a) // SEGMENT):
            chunk = a[k * SEGMENT:(k + 1) * SEGMENT]
            power += np.abs(np.fft.rfft((chunk - chunk.mean()) * window)) ** 2
            segments += 1
    freq = np.fft.rfftfreq(SEGMENT, d=0.2)
    power /= max(segments, 1) * np.sum(window**2) * 2.5  # one-sided density per Hz at 5 Hz sampling
    bands = [float(power[(freq >= lo) & (freq < hi)].sum() * (freq[1] - freq[0])) for lo, hi in BANDS_HZ]
    return {"band_power_m2s4": bands, "segments": segments}


def scores(recording) -> dict:
    stats = traffic_statistics(recording)
    accel = stats["samples"]["accel_long_mps2"]
    return {"cv_1s": stats["cv_rmse_m"][0], "cv_2s": stats["cv_rmse_m"][1], "cv_5s": stats["cv_rmse_m"][4],
            "cv_rmse_m": stats["cv_rmse_m"], "share_abs_a_above_3": float(np.mean(np.abs(accel) > 3.0)),
            "spectrum": accel_spectrum(recording)["band_power_m2s4"]}


def loss(sim: dict, real: dict) -> float:
    total = 0.0
    for key, weight in WEIGHTS.items():
        if key == "spectrum":  # log-ratio of each band's power, averaged
            ratios = [math.log(s / r) ** 2 for s, r in zip(sim[key], real[key], strict=True) if r > 0 and s > 0]
            total += weight * (sum(ratios) / max(len(ratios), 1))
        else:
            total += weight * (sim[key] / real[key] - 1) ** 2
    return total


def with_noise(clean, scenario, noise, seed: int = 0):
    """The clean recording plus the candidate noise, bounded as `ded simulate` bounds it."""
    config = replace(scenario, noise=noise, lane_keeping=replace(scenario.lane_keeping, wander_m=0.0))
    vehicle, frame = clean.vehicle_id, clean.frame
    first = np.flatnonzero(np.r_[True, vehicle[1:] != vehicle[:-1]])
    lane = np.where(clean.lane_id > 0, clean.lane_id, 1)
    x_parts, y_parts = displacements(config, first, clean.x_m, lane, np.zeros(len(frame), bool), 0, seed)
    dx, dy = sum(x_parts, np.zeros(len(frame))), sum(y_parts, np.zeros(len(frame)))
    if scenario.keep_footprints_apart:
        dx, dy = bounded(frame, clean.x_m, clean.y_m, clean.length_m, clean.width_m, dx, dy)
    return replace(clean, x_m=clean.x_m + dx, y_m=clean.y_m + dy)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clean", type=Path, required=True, help="a --no-noise recording of the scenario")
    parser.add_argument("--scenario", default="us101-like")
    parser.add_argument("--real", type=Path, default=HEAD)
    parser.add_argument("--frames", type=int, default=3000, help="use the clean recording's first frames")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of refinement after the grid")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "sim-noise-fit.json")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    scenario = load_scenario(args.scenario)
    (clean,) = read_ngsim(args.clean)
    sizes = pd.read_csv(args.clean, sep=r"\s+", header=None, names=NGSIM_COLUMNS,
                        usecols=["Vehicle_ID", "Frame_ID", "v_Length", "v_Width"])
    if not (np.array_equal(sizes["Vehicle_ID"], clean.vehicle_id) and np.array_equal(sizes["Frame_ID"], clean.frame)):
        raise SystemExit(f"{args.clean}: rows are not sorted by vehicle and frame (not a ded simulate recording?)")
    clean = replace(clean, length_m=sizes["v_Length"].to_numpy() * FEET_TO_METRES,
                    width_m=sizes["v_Width"].to_numpy() * FEET_TO_METRES)
    keep = clean.frame <= clean.frame.min() + args.frames - 1
    clean = replace(clean, **{k: getattr(clean, k)[keep] for k in ("vehicle_id", "frame", "x_m", "y_m", "lane_id",
                                                                    "length_m", "width_m")})
    (real_recording,) = read_ngsim(args.real)
    real = scores(real_recording)
    base = scenario.noise
    candidates = []

    def score(**values) -> dict:
        noise = replace(base, enabled=True, **values)
        sim = scores(with_noise(clean, scenario, noise))
        row = {"noise": values, "scores": sim, "loss": loss(sim, real)}
        candidates.append(row)
        print(f"{values} -> CV {sim['cv_1s']:.3f}/{sim['cv_2s']:.3f}/{sim['cv_5s']:.3f} "
              f"|a|>3 {sim['share_abs_a_above_3']:.3f} loss {row['loss']:.4f}", flush=True)
        return row

    score()  # the scenario's own noise
    fixed = {"white_longitudinal_m": 0.0, "jitter_share": 0.0}  # both add power above 1.5 Hz, which NGSIM lacks
    # a coarse grid (an earlier, wider one found a fast error of about 0.1 m over 0.2 s; 0.3 s is too slow)
    for slow, corr, fast in itertools.product((0.45, 0.55), (0.65, 0.8), (0.08, 0.11)):
        score(longitudinal_m=slow, correlation_s=corr, fast_longitudinal_m=fast, fast_correlation_s=0.2, **fixed)
    best = min(candidates, key=lambda row: row["loss"])
    steps = {"correlation_s": 0.05, "longitudinal_m": 0.05, "fast_longitudinal_m": 0.015, "fast_correlation_s": 0.02}
    for _ in range(args.rounds):  # refine around the best, one value at a time
        for key, step in steps.items():
            b = dict(best["noise"])
            for sign in (-1, 1):
                score(**{**b, key: round(max(b[key] + sign * step, 0.001), 4)})
            best = min(candidates, key=lambda row: row["loss"])
    result = {"real": {"file": str(args.real), **real}, "best": best, "candidates": candidates,
              "clean": str(args.clean), "frames": args.frames, "scenario": args.scenario,
              "seconds": round(time.perf_counter() - started, 1),
              "command": " ".join(shlex.quote(a) for a in [sys.executable, *sys.argv]), **provenance()}
    write_result_json(result, args.out)
    print(f"best {best['noise']} loss {best['loss']:.4f}; real CV {real['cv_1s']:.3f}/{real['cv_2s']:.3f}/"
          f"{real['cv_5s']:.3f} |a|>3 {real['share_abs_a_above_3']:.3f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
