"""Paired verdicts between rows scored on the same targets (PROTOCOL section 4).

Two models scored on the same test vehicles make correlated errors: a vehicle that brakes hard is
hard for both. Their separate 95 % intervals therefore overlap far more often than their difference
is in doubt. The verdict between two rows resamples the vehicles once and recomputes both rows'
pooled RMSE on that resample, 1,000 times: a row is below another only where the 95 % interval of
the difference excludes zero. Verdicts are pairwise: a tie of A with B and of B with C says nothing
of A against C.

A row's ``VehicleErrors`` (each vehicle's sum of squared errors per horizon, its target count, and a
digest of the exact targets) travels in every result JSON as ``per_vehicle``, so that two JSONs can be
compared without their predictions.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from ded.errors import DedError
from ded.evaluation.bootstrap import paired_rmse_difference, vehicle_sums

HORIZONS_S = (1, 2, 3, 4, 5)


def targets_digest(vehicle_keys: np.ndarray, frames: np.ndarray) -> str:
    """sha256 of the scored targets, (vehicle key, anchor frame) pairs in sorted order: equal digests mean
    the same targets, whatever order they were scored in."""
    pairs = np.stack([np.asarray(vehicle_keys, dtype=np.int64), np.asarray(frames, dtype=np.int64)], axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return hashlib.sha256(np.ascontiguousarray(pairs[order]).tobytes()).hexdigest()


@dataclass(frozen=True)
class VehicleErrors:
    """One row's squared errors summed per test vehicle: what a paired bootstrap needs.

    keys: (V,) int64 vehicle keys (recording * 2^40 + Vehicle_ID), sorted.
    sums: (V, 5) float64 sum of squared errors of the most likely mode at 1..5 s.
    counts: (V,) int64 targets per vehicle.
    targets_sha256: digest of the (vehicle, frame) targets, or None where unknown.
    """

    keys: np.ndarray
    sums: np.ndarray
    counts: np.ndarray
    targets_sha256: str | None = None

    @classmethod
    def from_targets(cls, squared_errors: np.ndarray, vehicle_keys: np.ndarray,
                     frames: np.ndarray | None = None) -> VehicleErrors:
        """From each target's squared errors (T, 5), vehicle key (T,) and, if known, anchor frame (T,)."""
        keys, sums, counts = vehicle_sums(squared_errors, vehicle_keys)
        digest = None if frames is None else targets_digest(vehicle_keys, frames)
        return cls(keys.astype(np.int64), sums, counts, digest)

    @property
    def rmse(self) -> np.ndarray:
        """(5,) pooled RMSE at 1..5 s."""
        return np.sqrt(self.sums.sum(axis=0) / self.counts.sum())

    def to_json(self) -> dict[str, Any]:
        return {"keys": [int(k) for k in self.keys], "squared_error_sums": self.sums.tolist(),
                "targets": [int(c) for c in self.counts], "targets_sha256": self.targets_sha256}

    @classmethod
    def from_json(cls, payload: Any, source: str) -> VehicleErrors:
        """Read ``per_vehicle`` of a result JSON; ``source`` names the file in errors."""
        if not isinstance(payload, dict):
            raise DedError(f"{source}: has no per-vehicle errors (`per_vehicle`); results written before "
                           "paired comparisons lack them: score the row again (ded evaluate / ded score --json).")
        try:
            keys = np.asarray(payload["keys"], dtype=np.int64)
            sums = np.asarray(payload["squared_error_sums"], dtype=np.float64)
            counts = np.asarray(payload["targets"], dtype=np.int64)
        except (KeyError, TypeError, ValueError) as error:
            raise DedError(f"{source}: `per_vehicle` must hold keys, squared_error_sums and targets "
                           f"({error}).") from None
        if sums.ndim != 2 or sums.shape != (len(keys), len(HORIZONS_S)) or counts.shape != keys.shape:
            raise DedError(f"{source}: `per_vehicle` holds {len(keys)} keys, sums of shape {sums.shape} and "
                           f"{counts.size} counts; expected V keys, (V, 5) sums and V counts.")
        if len(keys) and (np.diff(keys) <= 0).any():
            raise DedError(f"{source}: `per_vehicle` keys must be sorted and unique (as ded writes them).")
        if len(keys) == 0 or (counts < 1).any() or not np.isfinite(sums).all() or (sums < 0).any():
            raise DedError(f"{source}: `per_vehicle` must hold at least one vehicle, positive target counts and "
                           "finite, non-negative squared-error sums.")
        digest = payload.get("targets_sha256")
        return cls(keys, sums, counts, digest if isinstance(digest, str) else None)


def check_same_targets(a: VehicleErrors, b: VehicleErrors, name_a: str, name_b: str) -> None:
    """A DedError naming both rows unless they were scored on the same vehicles and targets."""
    only_a, only_b = np.setdiff1d(a.keys, b.keys), np.setdiff1d(b.keys, a.keys)
    if len(only_a) or len(only_b):
        raise DedError(
            f"{name_a} and {name_b} were not scored on the same targets: {len(only_a)} vehicle(s) only in the "
            f"first, {len(only_b)} only in the second ({len(a.keys)} against {len(b.keys)} vehicles); a paired "
            "comparison needs both rows on one cache, partition and anchor stride.")
    if not np.array_equal(a.keys, b.keys):  # pragma: no cover - equal sets of sorted unique keys are equal
        raise DedError(f"{name_a} and {name_b}: their vehicles are not in one order.")
    if not np.array_equal(a.counts, b.counts):
        different = int((a.counts != b.counts).sum())
        raise DedError(
            f"{name_a} and {name_b} were not scored on the same targets: {different} vehicle(s) have a different "
            f"number of targets ({int(a.counts.sum()):,} against {int(b.counts.sum()):,} targets in all); a paired "
            "comparison needs both rows on one cache, partition and anchor stride.")
    if a.targets_sha256 and b.targets_sha256 and a.targets_sha256 != b.targets_sha256:
        raise DedError(
            f"{name_a} and {name_b} were not scored on the same targets: the same vehicles and counts, but other "
            "anchor frames (their targets' digests differ).")


@dataclass(frozen=True)
class PairedDifference:
    """RMSE(a) - RMSE(b) at 1..5 s with its paired 95 % interval; ``verdict`` per horizon: -1 where a is
    below b (the interval is below zero), +1 where above, 0 where tied."""

    difference: np.ndarray  # (5,)
    interval: np.ndarray  # (5, 2)
    n_boot: int
    seed: int
    level: float

    @property
    def verdict(self) -> np.ndarray:
        return np.where(self.interval[:, 1] < 0, -1, np.where(self.interval[:, 0] > 0, 1, 0))

    def cell(self, horizon: int = -1) -> str:
        """``+0.32 [0.12, 0.55]`` at one horizon (default 5 s)."""
        low, high = self.interval[horizon]
        return f"{self.difference[horizon]:+.2f} [{low:+.2f}, {high:+.2f}]"

    def to_json(self) -> dict[str, Any]:
        words = {-1: "first lower", 0: "tied", 1: "second lower"}
        return {"difference_m": self.difference.tolist(), "difference_ci95_m": self.interval.tolist(),
                "verdict": [words[int(v)] for v in self.verdict],
                "bootstrap": {"unit": "vehicle", "paired": True, "n_boot": self.n_boot, "seed": self.seed,
                              "level": self.level}}


def paired_difference(a: VehicleErrors, b: VehicleErrors, name_a: str = "the first row",
                      name_b: str = "the second row", n_boot: int = 1000, seed: int = 0,
                      level: float = 0.95) -> PairedDifference:
    """The paired bootstrap of RMSE(a) - RMSE(b) over the shared test vehicles."""
    check_same_targets(a, b, name_a, name_b)  # the same sorted vehicles, row for row
    point, interval = paired_rmse_difference(a.sums, b.sums, a.counts, n_boot=n_boot, seed=seed, level=level)
    return PairedDifference(point, interval, n_boot, seed, level)


def verdict_matrix(rows: dict[str, VehicleErrors], n_boot: int = 1000,
                   seed: int = 0) -> dict[tuple[str, str], PairedDifference]:
    """Every ordered pair of distinct rows' paired difference (computed once per unordered pair)."""
    names = list(rows)
    verdicts: dict[tuple[str, str], PairedDifference] = {}
    for i, first in enumerate(names):
        for second in names[i + 1:]:
            d = paired_difference(rows[first], rows[second], first, second, n_boot=n_boot, seed=seed)
            verdicts[first, second] = d
            verdicts[second, first] = PairedDifference(-d.difference, -d.interval[:, ::-1], d.n_boot, d.seed,
                                                       d.level)
    return verdicts


def paired_ranks(rows: dict[str, VehicleErrors], verdicts: dict[tuple[str, str], PairedDifference],
                 horizon: int = -1) -> dict[str, int]:
    """Each row's rank at one horizon: 1 + the number of rows that are below it by the paired test. Rows
    that no verdict separates share a rank; no tie is chained through a third row."""
    return {name: 1 + sum(int(verdicts[other, name].verdict[horizon] == -1) for other in rows if other != name)
            for name in rows}
