"""Paired verdicts between rows scored on the same targets (PROTOCOL section 4; docs/verdicts.md).

Two models scored on the same test vehicles make correlated errors: a vehicle that brakes hard is
hard for both. Their separate 95 % intervals therefore overlap far more often than their difference
is in doubt. A comparison gives two things, each from the vehicles as the unit:

- the size of the difference: RMSE(a) - RMSE(b) with a paired bootstrap interval (the vehicles
  resampled once for both rows, 1,000 times, seeded);
- the verdict: a paired sign-flip permutation test over the vehicles (``ded.evaluation.signflip``),
  exact with few vehicles, its p-values adjusted by Holm over the family of verdicts made together
  (the five horizons of one comparison; the pairs of a table at each horizon). Below
  ``VerdictRule.min_vehicles`` vehicles (default 20) the verdict is "too few vehicles" whatever
  the p-value. The percentile bootstrap alone was over-confident at these counts (docs/verdicts.md).

With ``VerdictRule.cluster`` ``time:S`` the units are blocks of S seconds (each vehicle in the block
of the midpoint of its anchors), flipped and resampled whole. Verdicts are pairwise: a tie of A with
B and of B with C says nothing of A against C.

A row's ``VehicleErrors`` (each vehicle's sum of squared errors per horizon, its target count, the
time span of its anchors and a digest of the exact targets) travels in every result JSON as
``per_vehicle``, so that two JSONs can be compared without their predictions.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ded.errors import DedError
from ded.evaluation.bootstrap import paired_rmse_difference, vehicle_sums
from ded.evaluation.signflip import FlipSettings, holm, sign_flip_pvalues, units_by_label

HORIZONS_S = (1, 2, 3, 4, 5)
VERDICT_WORDS = ("first lower", "tied", "second lower", "too few vehicles", "too few blocks")
RECORDING_SHIFT = 40  # vehicle key = recording * 2^40 + Vehicle_ID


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
    anchor_s: (V, 2) float64 the first and last anchor time of each vehicle's targets, in seconds of
        its recording (frame / frame rate), or None where unknown (results written before it).
    """

    keys: np.ndarray
    sums: np.ndarray
    counts: np.ndarray
    targets_sha256: str | None = None
    anchor_s: np.ndarray | None = None

    @classmethod
    def from_targets(cls, squared_errors: np.ndarray, vehicle_keys: np.ndarray,
                     frames: np.ndarray | None = None, times_s: np.ndarray | None = None) -> VehicleErrors:
        """From each target's squared errors (T, 5), vehicle key (T,) and, if known, anchor frame (T,) and
        anchor time in seconds (T,)."""
        keys, sums, counts = vehicle_sums(squared_errors, vehicle_keys)
        digest = None if frames is None else targets_digest(vehicle_keys, frames)
        span = None
        if times_s is not None:
            inverse = np.searchsorted(keys, np.asarray(vehicle_keys))  # (T,) vehicle index of each target
            times = np.asarray(times_s, dtype=np.float64)
            span = np.stack([np.full(len(keys), np.inf), np.full(len(keys), -np.inf)], axis=1)  # (V, 2)
            np.minimum.at(span[:, 0], inverse, times)
            np.maximum.at(span[:, 1], inverse, times)
        return cls(keys.astype(np.int64), sums, counts, digest, span)

    @property
    def rmse(self) -> np.ndarray:
        """(5,) pooled RMSE at 1..5 s."""
        return np.sqrt(self.sums.sum(axis=0) / self.counts.sum())

    def to_json(self) -> dict[str, Any]:
        payload = {"keys": [int(k) for k in self.keys], "squared_error_sums": self.sums.tolist(),
                   "targets": [int(c) for c in self.counts], "targets_sha256": self.targets_sha256}
        if self.anchor_s is not None:
            payload["anchor_s"] = np.round(self.anchor_s, 3).tolist()
        return payload

    def time_blocks(self, seconds: float, source: str) -> np.ndarray:
        """(V,) a label per vehicle: its recording and the ``seconds``-long block of the midpoint of its
        anchors (blocks counted from time 0 of each recording)."""
        if self.anchor_s is None:
            raise DedError(f"{source}: its per-vehicle errors hold no anchor times (`per_vehicle.anchor_s`, "
                           "written since the time-block verdicts); score the row again to cluster by time.")
        block = np.floor(self.anchor_s.mean(axis=1) / seconds).astype(np.int64)
        return (self.keys >> RECORDING_SHIFT) * (1 << 30) + block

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
        span = payload.get("anchor_s")
        if span is not None:
            try:
                span = np.asarray(span, dtype=np.float64)
            except (TypeError, ValueError) as error:
                raise DedError(f"{source}: `per_vehicle.anchor_s` must be V [first, last] pairs ({error}).") from None
            if span.shape != (len(keys), 2) or not np.isfinite(span).all() or (span[:, 1] < span[:, 0]).any():
                raise DedError(f"{source}: `per_vehicle.anchor_s` must be {len(keys)} finite [first, last] pairs "
                               f"with first <= last; it has shape {span.shape}.")
        return cls(keys, sums, counts, digest if isinstance(digest, str) else None, span)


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
class VerdictRule:
    """How a verdict is decided: the paired sign-flip test at level ``alpha`` over ``n_flips`` Monte
    Carlo flips seeded by the comparison's seed (every flip where 2^units is no more than that); "too few vehicles"
    below ``min_vehicles``; ``cluster`` ``vehicle`` (each vehicle a unit) or ``time:S`` (blocks of S s)."""

    min_vehicles: int = 20
    alpha: float = 0.05
    n_flips: int = 10_000
    cluster: str = "vehicle"

    def __post_init__(self) -> None:
        if self.min_vehicles < 1:
            raise DedError(f"the minimum number of vehicles must be at least 1, got {self.min_vehicles}.")
        if not 0.0 < self.alpha < 1.0:
            raise DedError(f"the verdict's level must lie in (0, 1), got {self.alpha}.")
        if self.n_flips < 1:
            raise DedError(f"the number of flips must be at least 1, got {self.n_flips}.")
        parse_cluster(self.cluster)  # a DedError for a cluster text that is neither form

    @property
    def block_s(self) -> float | None:
        """The time block in seconds (None: each vehicle is a unit)."""
        return parse_cluster(self.cluster)

    def unit(self) -> str:
        return "vehicle" if self.block_s is None else f"time block of {self.block_s:g} s"


def parse_cluster(text: str) -> float | None:
    """``vehicle`` -> None, ``time:30`` -> 30.0; a DedError for anything else."""
    if text == "vehicle":
        return None
    kind, _, value = str(text).partition(":")
    try:
        seconds = float(value)
    except ValueError:
        seconds = float("nan")
    if kind != "time" or not np.isfinite(seconds) or seconds <= 0:
        raise DedError(f"--cluster {text!r}: expected `vehicle` or `time:SECONDS` with SECONDS > 0 (e.g. time:30).")
    return seconds


DEFAULT_RULE = VerdictRule()


@dataclass(frozen=True)
class PairedDifference:
    """RMSE(a) - RMSE(b) at 1..5 s with its paired 95 % interval, and the sign-flip test's p-values (raw
    and adjusted for the family, ``correction``); ``verdict`` per horizon: -1 where a is below b, +1
    where above, 0 where tied or not decided (``words`` tells which)."""

    difference: np.ndarray  # (5,)
    interval: np.ndarray  # (5, 2)
    n_boot: int
    seed: int
    level: float
    p_value: np.ndarray  # (5,) two-sided, raw
    p_adjusted: np.ndarray  # (5,) after the family's correction
    correction: str
    n_vehicles: int
    n_units: int
    rule: VerdictRule
    flips: int
    exact: bool
    family: int  # the number of tests the correction adjusts for (Holm's first step is at alpha / family)

    @property
    def undecided(self) -> str | None:
        """Why no verdict can be given whatever the errors, or None: "too few vehicles" below the minimum
        of vehicles, or where the test's smallest possible p-value cannot pass Holm's first step
        (alpha / family), which with time blocks reads "too few blocks"."""
        if self.n_vehicles < self.rule.min_vehicles:
            return "too few vehicles"
        if FlipSettings(self.rule.n_flips, self.seed).smallest_p(self.n_units) >= self.rule.alpha / self.family:
            return "too few vehicles" if self.rule.block_s is None else "too few blocks"
        return None

    @property
    def verdict(self) -> np.ndarray:
        if self.undecided is not None:
            return np.zeros(len(self.difference), dtype=int)
        return np.where(self.p_adjusted < self.rule.alpha, np.sign(self.difference), 0).astype(int)

    @property
    def words(self) -> list[str]:
        if self.undecided is not None:
            return [self.undecided] * len(self.difference)
        names = {-1: "first lower", 0: "tied", 1: "second lower"}
        return [names[int(v)] for v in self.verdict]

    def reversed(self) -> PairedDifference:
        """The same comparison with the rows swapped."""
        return replace(self, difference=-self.difference, interval=-self.interval[:, ::-1])

    def cell(self, horizon: int = -1) -> str:
        """``+0.32 [+0.12, +0.55] p=0.004`` at one horizon (default 5 s; the adjusted p), or the interval
        with ``too few vehicles``."""
        low, high = self.interval[horizon]
        size = f"{self.difference[horizon]:+.2f} [{low:+.2f}, {high:+.2f}]"
        if self.undecided is not None:
            return f"{size} ({self.undecided})"
        p = self.p_adjusted[horizon]
        return f"{size} p={p:.3f}" if p >= 0.001 else f"{size} p<0.001"

    def to_json(self) -> dict[str, Any]:
        return {"difference_m": self.difference.tolist(), "difference_ci95_m": self.interval.tolist(),
                "verdict": self.words,
                "bootstrap": {"unit": self.rule.unit(), "paired": True, "n_boot": self.n_boot, "seed": self.seed,
                              "level": self.level},
                "test": {"name": "paired sign-flip permutation", "statistic": "RMSE(first) - RMSE(second), pooled",
                         "unit": self.rule.unit(), "cluster": self.rule.cluster, "units": self.n_units,
                         "n_vehicles": self.n_vehicles, "min_vehicles": self.rule.min_vehicles,
                         "alpha": self.rule.alpha, "exact": self.exact, "flips": self.flips, "seed": self.seed,
                         "p_value": self.p_value.tolist(), "p_adjusted": self.p_adjusted.tolist(),
                         "correction": self.correction, "family": self.family}}


def paired_difference(a: VehicleErrors, b: VehicleErrors, name_a: str = "the first row",
                      name_b: str = "the second row", n_boot: int = 1000, seed: int = 0,
                      level: float = 0.95, rule: VerdictRule = DEFAULT_RULE) -> PairedDifference:
    """The paired bootstrap interval and sign-flip test of RMSE(a) - RMSE(b) over the shared test
    vehicles (or time blocks), its p-values adjusted by Holm over the five horizons."""
    check_same_targets(a, b, name_a, name_b)  # the same sorted vehicles, row for row
    sums_a, sums_b, counts = a.sums, b.sums, a.counts.astype(np.float64)
    if rule.block_s is not None:
        labels = a.time_blocks(rule.block_s, name_a)
        if b.anchor_s is not None and not np.array_equal(labels, b.time_blocks(rule.block_s, name_b)):
            raise DedError(f"{name_a} and {name_b}: their vehicles' anchor times put them in other time blocks.")
        sums_a, sums_b, counts = units_by_label(labels, sums_a, sums_b, counts)
    point, interval = paired_rmse_difference(sums_a, sums_b, counts, n_boot=n_boot, seed=seed, level=level)
    settings = FlipSettings(rule.n_flips, seed)
    n_units = len(counts)
    p = sign_flip_pvalues(sums_a, sums_b, counts, settings)
    return PairedDifference(point, interval, n_boot, seed, level, p, holm(p),
                            f"holm over the {len(HORIZONS_S)} horizons", len(a.keys), n_units, rule,
                            settings.count(n_units), settings.exact(n_units), len(HORIZONS_S))


def verdict_matrix(rows: dict[str, VehicleErrors], n_boot: int = 1000, seed: int = 0,
                   rule: VerdictRule = DEFAULT_RULE) -> dict[tuple[str, str], PairedDifference]:
    """Every ordered pair of distinct rows' paired difference (computed once per unordered pair), the
    p-values adjusted by Holm over the table's pairs, one family per horizon."""
    names = list(rows)
    pairs = [(first, second) for i, first in enumerate(names) for second in names[i + 1:]]
    found = {pair: paired_difference(rows[pair[0]], rows[pair[1]], *pair, n_boot=n_boot, seed=seed, rule=rule)
             for pair in pairs}
    if not found:
        return {}
    adjusted = holm_columns(np.stack([d.p_value for d in found.values()]))  # (pairs, 5)
    correction = f"holm over the {len(pairs)} pair(s) of the table, at each horizon"
    verdicts: dict[tuple[str, str], PairedDifference] = {}
    for (first, second), d, p in zip(found, found.values(), adjusted, strict=True):
        d = replace(d, p_adjusted=p, correction=correction, family=len(pairs))
        verdicts[first, second] = d
        verdicts[second, first] = d.reversed()
    return verdicts


def holm_columns(pvalues: np.ndarray) -> np.ndarray:
    """Holm within each column of (m, H) p-values: each horizon its own family."""
    return np.stack([holm(column) for column in np.asarray(pvalues).T], axis=1)


def paired_ranks(rows: dict[str, VehicleErrors], verdicts: dict[tuple[str, str], PairedDifference],
                 horizon: int = -1) -> dict[str, int]:
    """Each row's rank at one horizon: 1 + the number of rows that are below it by the paired test. Rows
    that no verdict separates share a rank; no tie is chained through a third row."""
    return {name: 1 + sum(int(verdicts[other, name].verdict[horizon] == -1) for other in rows if other != name)
            for name in rows}
