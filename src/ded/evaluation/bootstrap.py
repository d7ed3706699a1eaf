"""Vehicle bootstrap of the pooled RMSE (PROTOCOL section 4): resample vehicles, not anchors.

One resample is a draw of the vehicles with replacement; a vehicle drawn w times counts its targets'
squared errors w times. ``bootstrap_rmse_ci`` gives one row's interval; ``paired_rmse_difference``
applies the same draws to two rows scored on the same targets and gives the interval of their
difference, which is what decides between them (their errors on one vehicle are correlated).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

_CHUNK_ELEMENTS = 1 << 22  # draws x vehicles per chunk (~32 MiB of float64 weights)


def _check_settings(n_boot: int, level: float) -> None:
    if n_boot < 1:
        raise ValueError(f"n_boot must be at least 1, got {n_boot}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")


def vehicle_sums(squared_errors: np.ndarray, vehicle_keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each vehicle's sum of squared errors per horizon: (keys (V,) sorted, sums (V, H), target counts (V,))."""
    se = np.asarray(squared_errors, dtype=np.float64)  # (T, H)
    keys = np.asarray(vehicle_keys)  # (T,) or (T, m) for composite keys
    if se.ndim != 2 or se.shape[0] == 0:
        raise ValueError(f"squared_errors must be a non-empty (T, H) array, got shape {se.shape}")
    if keys.shape[:1] != se.shape[:1] or keys.ndim not in (1, 2):
        raise ValueError(f"vehicle_keys must be (T,) with T = {se.shape[0]}, got shape {keys.shape}")
    unique, inverse = np.unique(keys, axis=0 if keys.ndim == 2 else None, return_inverse=True)
    inverse = inverse.reshape(-1)  # (T,) vehicle index of each target
    sums = np.zeros((len(unique), se.shape[1]), dtype=np.float64)  # (V, H)
    np.add.at(sums, inverse, se)
    counts = np.bincount(inverse, minlength=len(unique)).astype(np.int64)  # (V,)
    return unique, sums, counts


def resampled_totals(table: np.ndarray, n_boot: int, seed: int) -> Iterator[np.ndarray]:
    """Column totals of ``table`` (V, C), one vehicle row per vehicle, over ``n_boot`` resamples of the
    vehicles with replacement, in chunks of (b, C). The draws depend on V, ``n_boot`` and ``seed`` only,
    so two tables of the same vehicles get the same resamples."""
    n_veh = table.shape[0]
    rng = np.random.default_rng(seed)
    chunk = max(1, min(n_boot, _CHUNK_ELEMENTS // n_veh))
    for start in range(0, n_boot, chunk):
        b = min(chunk, n_boot - start)
        draws = rng.integers(0, n_veh, size=(b, n_veh))  # (b, V) vehicles drawn per replicate
        flat = (draws + (np.arange(b) * n_veh)[:, None]).ravel()
        weights = np.bincount(flat, minlength=b * n_veh).reshape(b, n_veh)  # (b, V) times drawn
        yield weights.astype(np.float64) @ table


def _percentiles(values: np.ndarray, level: float) -> np.ndarray:
    tail = 100.0 * (1.0 - level) / 2.0
    return np.percentile(values, [tail, 100.0 - tail], axis=0).T  # (H, 2)


def bootstrap_rmse_ci(
    squared_errors: np.ndarray,
    vehicle_keys: np.ndarray,
    n_boot: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> np.ndarray:
    """(5, 2) percentile [low, high] of the pooled RMSE per horizon, resampling vehicles with replacement."""
    _, sums, counts = vehicle_sums(squared_errors, vehicle_keys)
    _check_settings(n_boot, level)
    return rmse_interval(sums, counts, n_boot=n_boot, seed=seed, level=level)


def rmse_interval(sums: np.ndarray, counts: np.ndarray, n_boot: int = 1000, seed: int = 0,
                  level: float = 0.95) -> np.ndarray:
    """The interval of ``bootstrap_rmse_ci`` from per-vehicle sums (V, H) and target counts (V,)."""
    _check_settings(n_boot, level)
    table = np.concatenate([sums, np.asarray(counts, dtype=np.float64)[:, None]], axis=1)  # (V, H + 1)
    totals = np.concatenate(list(resampled_totals(table, n_boot, seed)))  # (n_boot, H + 1)
    return _percentiles(np.sqrt(totals[:, :-1] / totals[:, -1:]), level)


def paired_rmse_difference(sums_a: np.ndarray, sums_b: np.ndarray, counts: np.ndarray, n_boot: int = 1000,
                           seed: int = 0, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """RMSE(a) - RMSE(b) per horizon (H,) and its paired percentile interval (H, 2), from the two rows'
    per-vehicle sums (V, H) over the same vehicles and targets (``counts`` (V,) targets per vehicle): each
    resample of the vehicles is applied to both rows."""
    sums_a, sums_b = np.asarray(sums_a, dtype=np.float64), np.asarray(sums_b, dtype=np.float64)
    if sums_a.shape != sums_b.shape or sums_a.ndim != 2 or sums_a.shape[0] != len(counts):
        raise ValueError(f"paired rows need sums of one shape (V, H) and V counts; got {sums_a.shape}, "
                         f"{sums_b.shape} and {len(counts)}")
    _check_settings(n_boot, level)
    n = np.asarray(counts, dtype=np.float64)
    h = sums_a.shape[1]
    table = np.concatenate([sums_a, sums_b, n[:, None]], axis=1)  # (V, 2H + 1)
    totals = np.concatenate(list(resampled_totals(table, n_boot, seed)))  # (n_boot, 2H + 1)
    diff = np.sqrt(totals[:, :h] / totals[:, -1:]) - np.sqrt(totals[:, h:2 * h] / totals[:, -1:])  # (n_boot, H)
    point = np.sqrt(sums_a.sum(0) / n.sum()) - np.sqrt(sums_b.sum(0) / n.sum())
    return point, _percentiles(diff, level)
