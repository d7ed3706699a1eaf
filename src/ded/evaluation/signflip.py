"""The paired sign-flip permutation test over vehicles that decides a verdict (PROTOCOL section 4).

Two rows scored on the same vehicles give each vehicle two sums of squared errors, a_v and b_v.
Under the null hypothesis that the two models are interchangeable, which row of a vehicle holds
which sum is a coin toss, independently per vehicle. A flip swaps a_v and b_v for a set of vehicles;
the statistic, the difference of the pooled RMSEs ``sqrt(sum a / N) - sqrt(sum b / N)``, is recomputed
for every flip, and the two-sided p-value is the share of flips whose statistic is at least as far
from zero as the observed one. With few units all 2^n flips are enumerated (the test is then exact:
its false-positive rate is at most its level under exchangeability, at any number of vehicles);
with more, a fixed-seed Monte Carlo sample of flips counts the observed assignment as one of them
(``(1 + hits) / (1 + flips)``, which keeps the test valid).

A unit can be a cluster of vehicles (``units_by_label``): the test and the bootstrap then flip and
resample whole clusters, for vehicles that are not independent of one another (the same time block,
the same traffic). ``holm`` adjusts a family of p-values (Holm's step-down, valid under any
dependence between them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_CHUNK_ELEMENTS = 1 << 22  # flips x batch x horizons per chunk


@dataclass(frozen=True)
class FlipSettings:
    """How the flips are drawn: every one of the 2^n flips of n units where there are no more of them
    than ``n_flips`` (13 units or fewer at the default 10,000), else ``n_flips`` Monte Carlo flips
    drawn with ``seed``."""

    n_flips: int = 10_000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_flips < 1:
            raise ValueError(f"n_flips must be at least 1, got {self.n_flips}")

    def exact(self, n_units: int) -> bool:
        return 2 ** n_units <= self.n_flips

    def count(self, n_units: int) -> int:
        """Flips the test uses for ``n_units`` units (all 2^n when exact)."""
        return 2 ** n_units if self.exact(n_units) else self.n_flips

    def smallest_p(self, n_units: int) -> float:
        """The smallest two-sided p-value the test can give on ``n_units`` units: an exact test's
        observed flip and its mirror image are both as extreme as itself."""
        return 2.0 / 2 ** n_units if self.exact(n_units) else 1.0 / (1 + self.n_flips)

    def flips(self, n_units: int) -> np.ndarray:
        """(F, n) 0/1 flips as float64: 1 swaps that unit's two rows."""
        if self.exact(n_units):
            codes = np.arange(2 ** n_units, dtype=np.int64)[:, None]
            return ((codes >> np.arange(n_units)) & 1).astype(np.float64)
        rng = np.random.default_rng(self.seed)
        return rng.integers(0, 2, size=(self.n_flips, n_units)).astype(np.float64)


def sign_flip_pvalues(sums_a: np.ndarray, sums_b: np.ndarray, counts: np.ndarray,
                      settings: FlipSettings | None = None) -> np.ndarray:
    """Two-sided p-values (..., H) of RMSE(a) - RMSE(b) from per-unit sums (..., n, H) of two rows and
    the units' target counts (..., n) or (n,); leading dimensions are independent problems (replicates
    of a simulation), all tested with the same flips."""
    settings = settings or FlipSettings()
    sums_a, sums_b = np.asarray(sums_a, dtype=np.float64), np.asarray(sums_b, dtype=np.float64)
    if sums_a.shape != sums_b.shape or sums_a.ndim < 2:
        raise ValueError(f"paired rows need sums of one shape (..., n, H); got {sums_a.shape} and {sums_b.shape}")
    n_units, n_h = sums_a.shape[-2:]
    total = np.asarray(counts, dtype=np.float64).sum(axis=-1)[..., None, None]  # (..., 1, 1) targets
    a, b = sums_a.sum(axis=-2)[..., None, :], sums_b.sum(axis=-2)[..., None, :]  # (..., 1, H)
    observed = np.sqrt(a / total) - np.sqrt(b / total)  # (..., 1, H)
    # relative rounding margin: a flip that reproduces the observed statistic counts as as extreme
    threshold = np.abs(observed) - 1e-9 * (np.sqrt(a / total) + np.sqrt(b / total)) - 1e-15
    difference = sums_a - sums_b  # (..., n, H): a flip of unit v moves difference_v from a to b
    flips = settings.flips(n_units)  # (F, n)
    batch = int(np.prod(sums_a.shape[:-2], dtype=np.int64))
    chunk = max(1, _CHUNK_ELEMENTS // max(1, batch * n_h))
    hits = np.zeros(observed.shape, dtype=np.int64)  # (..., 1, H)
    for start in range(0, len(flips), chunk):
        shift = np.matmul(flips[start:start + chunk], difference)  # (..., f, H)
        flipped = (np.sqrt(np.clip(a - shift, 0.0, None) / total)
                   - np.sqrt(np.clip(b + shift, 0.0, None) / total))
        hits += (np.abs(flipped) >= threshold).sum(axis=-2, keepdims=True)
    if settings.exact(n_units):
        p = hits / len(flips)  # the observed flip is among the 2^n
    else:
        p = (1 + hits) / (1 + len(flips))
    return np.minimum(p[..., 0, :], 1.0)


def holm(pvalues: np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values of one family (any shape; the family is every entry): reject
    where the adjusted value is below the level, which keeps the family-wise error at that level."""
    p = np.asarray(pvalues, dtype=np.float64)
    flat = p.ravel()
    m = flat.size
    if m == 0:
        return p.copy()
    order = np.argsort(flat, kind="stable")
    stepped = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * flat[order]))
    adjusted = np.empty_like(flat)
    adjusted[order] = stepped
    return adjusted.reshape(p.shape)


def units_by_label(labels: np.ndarray, *tables: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each table (V, ...) summed over the vehicles of one label: (n_units, ...) per table, units in
    sorted label order."""
    _, inverse = np.unique(np.asarray(labels), return_inverse=True)
    inverse = inverse.reshape(-1)
    n_units = int(inverse.max()) + 1 if inverse.size else 0
    summed = []
    for table in tables:
        table = np.asarray(table, dtype=np.float64)
        out = np.zeros((n_units, *table.shape[1:]), dtype=np.float64)
        np.add.at(out, inverse, table)
        summed.append(out)
    return tuple(summed)
