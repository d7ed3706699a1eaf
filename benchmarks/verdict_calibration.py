"""How often a verdict says "lower" when the two rows are interchangeable: the old bootstrap verdict
against the paired sign-flip test (issue 31; docs/verdicts.md).

Usage:
  python benchmarks/verdict_calibration.py [--replicates 1000] [--seed 0]
      [--out benchmarks/out/verdict-calibration.json]

Each replicate draws V test vehicles with a heavy-tailed difficulty (log-normal, sigma 1: a few
vehicles carry most of the squared error, as on NGSIM), a target count per vehicle (100-1,500), and
two rows whose per-vehicle sums of squared errors at 1..5 s are that difficulty times an independent
log-normal factor per row and vehicle (sigma 0.3, most of it shared by the five horizons): the rows
are exchangeable, every "lower" is a false positive. Measured at V = 1, 5, 15 and 41 (41 and 15: the
partial csv's and the head file's test vehicles):

- ``bootstrap``: the old verdict, the paired percentile bootstrap interval (1,000 resamples of the
  vehicles) excluding zero;
- ``sign_flip``: the paired sign-flip test's raw p < 0.05 (no minimum of vehicles);
- ``verdict``: what ``ded compare`` says now (the sign-flip test, Holm over the five horizons, "too
  few vehicles" below 20), read at 5 s and at any of the five horizons.

Then the power at V = 41 where the second row is 10 % worse in RMSE (every sum x 1.21), with the
rows' per-vehicle factor at sigma 0.1, 0.2 and 0.3 (how much the two models disagree about which
vehicles are hard: the less, the easier a difference is to see), and a null
whose vehicles are correlated in time blocks (41 vehicles in 8 blocks of 30 s; each block favours
one row or the other by a shared log-normal factor, symmetric about none): there the vehicles are not
exchangeable one by one, only the blocks are, and the vehicle-level test's error rate is compared
with ``--cluster time:30``'s. Rates come with 95 % Clopper-Pearson intervals.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.stats import beta

from ded.evaluation.bootstrap import paired_rmse_difference
from ded.evaluation.paired import VehicleErrors, VerdictRule, paired_difference
from ded.evaluation.signflip import FlipSettings, sign_flip_pvalues
from ded.io import write_result_json
from ded.provenance import provenance

HORIZON_SQUARES = np.arange(1, 6, dtype=np.float64) ** 2  # squared errors grow about with h^2


def simulate(rng: np.random.Generator, replicates: int, vehicles: int, ratio: float = 1.0,
             blocks: int | None = None, block_sigma: float = 0.3, row_sigma: float = 0.3) -> tuple[np.ndarray, ...]:
    """Per-vehicle sums (R, V, 5) of two rows, target counts (R, V) and block labels (R, V); the second
    row's sums are multiplied by ``ratio`` (1: exchangeable rows). With ``blocks``, vehicles fall into
    that many time blocks and each block's rows are tilted by a shared factor exp(+-eta/2)."""
    counts = rng.integers(100, 1501, size=(replicates, vehicles)).astype(np.float64)
    difficulty = rng.lognormal(0.0, 1.0, size=(replicates, vehicles, 1)) * counts[..., None] * HORIZON_SQUARES

    def row_factor() -> np.ndarray:
        shared = rng.normal(0.0, row_sigma, size=(replicates, vehicles, 1))
        return np.exp(shared + rng.normal(0.0, 0.05, size=(replicates, vehicles, 5)))

    a, b = difficulty * row_factor(), difficulty * row_factor() * ratio
    labels = np.zeros((replicates, vehicles), dtype=np.int64)
    if blocks is not None:
        labels = np.sort(rng.integers(0, blocks, size=(replicates, vehicles)), axis=1)
        tilt = rng.normal(0.0, block_sigma, size=(replicates, blocks))
        shift = np.take_along_axis(tilt, labels, axis=1)[..., None] / 2  # (R, V, 1)
        a, b = a * np.exp(shift), b * np.exp(-shift)
    return a, b, counts, labels


def rate(hits: int, n: int) -> dict:
    """The share with its 95 % Clopper-Pearson interval."""
    low = 0.0 if hits == 0 else float(beta.ppf(0.025, hits, n - hits + 1))
    high = 1.0 if hits == n else float(beta.ppf(0.975, hits + 1, n - hits))
    return {"rate": hits / n, "hits": int(hits), "replicates": int(n), "ci95": [round(low, 4), round(high, 4)]}


def bootstrap_says_lower(a: np.ndarray, b: np.ndarray, counts: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    """(R, 5) True where the paired percentile interval excludes zero (the verdict before issue 31)."""
    out = np.zeros(a.shape[0:1] + a.shape[2:], dtype=bool)
    for r in range(a.shape[0]):
        _, interval = paired_rmse_difference(a[r], b[r], counts[r], n_boot=n_boot, seed=seed + r)
        out[r] = (interval[:, 1] < 0) | (interval[:, 0] > 0)
    return out


def verdicts_now(a, b, counts, labels, rule: VerdictRule, seed: int) -> np.ndarray:
    """(R, 5) True where ``ded compare``'s verdict is not tied (nor undecided), one comparison per replicate."""
    out = np.zeros(a.shape[0:1] + a.shape[2:], dtype=bool)
    keys = np.arange(a.shape[1], dtype=np.int64)
    for r in range(a.shape[0]):
        span = np.repeat(labels[r][:, None] * 30.0 + 15.0, 2, axis=1)  # (V, 2) each vehicle in its block's middle
        rows = [VehicleErrors(keys, sums[r], counts[r].astype(np.int64), None, span) for sums in (a, b)]
        d = paired_difference(*rows, n_boot=200, seed=seed + r, rule=rule)
        out[r] = d.verdict != 0
    return out


def null_rates(rng, vehicles: int, replicates: int, n_boot: int, seed: int) -> dict:
    a, b, counts, labels = simulate(rng, replicates, vehicles)
    flips = FlipSettings(10_000, seed)
    p = sign_flip_pvalues(a[..., -1:], b[..., -1:], counts, flips)[:, 0]  # (R,) at 5 s
    old = bootstrap_says_lower(a, b, counts, n_boot, seed)
    now = verdicts_now(a, b, counts, labels, VerdictRule(), seed)
    return {"vehicles": vehicles, "exact_test": flips.exact(vehicles),
            "bootstrap_5s": rate(int(old[:, -1].sum()), replicates),
            "bootstrap_any_horizon": rate(int(old.any(axis=1).sum()), replicates),
            "sign_flip_5s": rate(int((p < 0.05).sum()), replicates),
            "verdict_now_5s": rate(int(now[:, -1].sum()), replicates),
            "verdict_now_any_horizon": rate(int(now.any(axis=1).sum()), replicates)}


def power(rng, replicates: int, n_boot: int, seed: int, row_sigma: float) -> dict:
    a, b, counts, labels = simulate(rng, replicates, 41, ratio=1.1 ** 2, row_sigma=row_sigma)
    old = bootstrap_says_lower(a, b, counts, n_boot, seed)
    now = verdicts_now(a, b, counts, labels, VerdictRule(), seed)
    return {"vehicles": 41, "second_row_rmse_ratio": 1.1, "row_sigma": row_sigma,
            "bootstrap_5s": rate(int(old[:, -1].sum()), replicates), "verdict_now_5s": rate(int(now[:, -1].sum()), replicates)}


def blocked_null(rng, replicates: int, seed: int) -> dict:
    a, b, counts, labels = simulate(rng, replicates, 41, blocks=8)
    by_vehicle = verdicts_now(a, b, counts, labels, VerdictRule(), seed)
    by_block = verdicts_now(a, b, counts, labels, VerdictRule(cluster="time:30"), seed)
    return {"vehicles": 41, "blocks": 8, "block_tilt_sigma": 0.3,
            "verdict_by_vehicle_5s": rate(int(by_vehicle[:, -1].sum()), replicates),
            "verdict_by_time_block_5s": rate(int(by_block[:, -1].sum()), replicates)}


def run(replicates: int = 1000, seed: int = 0, n_boot: int = 1000, vehicles=(1, 5, 15, 41)) -> dict:
    rng = np.random.default_rng(seed)
    started = time.perf_counter()
    result = {
        "null": [null_rates(rng, v, replicates, n_boot, seed) for v in vehicles],
        "power_10_percent": [power(rng, replicates, n_boot, seed, sigma) for sigma in (0.1, 0.2, 0.3)],
        "time_blocked_null": blocked_null(rng, replicates, seed),
        "settings": {"replicates": replicates, "seed": seed, "bootstrap_resamples": n_boot, "flips": 10_000,
                     "alpha": 0.05, "min_vehicles": 20, "difficulty": "log-normal sigma 1",
                     "row_factor": "log-normal sigma 0.3 per vehicle (+0.05 per horizon)",
                     "targets_per_vehicle": [100, 1500]},
        "elapsed_s": None,
    }
    result["elapsed_s"] = round(time.perf_counter() - started, 1)
    return {**result, **provenance()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--replicates", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/verdict-calibration.json"))
    args = parser.parse_args()
    result = run(args.replicates, args.seed)
    write_result_json(result, args.out)
    for row in result["null"]:
        print(f"null, {row['vehicles']:>2} vehicles: bootstrap {row['bootstrap_5s']['rate']:.3f} "
              f"(any horizon {row['bootstrap_any_horizon']['rate']:.3f}), sign-flip {row['sign_flip_5s']['rate']:.3f}, "
              f"verdict now {row['verdict_now_5s']['rate']:.3f} (any horizon {row['verdict_now_any_horizon']['rate']:.3f})")
    for pw in result["power_10_percent"]:
        print(f"power at 41 vehicles, 10 %, row sigma {pw['row_sigma']}: bootstrap {pw['bootstrap_5s']['rate']:.3f}, "
              f"verdict now {pw['verdict_now_5s']['rate']:.3f}")
    bl = result["time_blocked_null"]
    print(f"time-blocked null: by vehicle {bl['verdict_by_vehicle_5s']['rate']:.3f}, by 30 s block "
          f"{bl['verdict_by_time_block_5s']['rate']:.3f}; {result['elapsed_s']} s; written {args.out}")


if __name__ == "__main__":
    main()
