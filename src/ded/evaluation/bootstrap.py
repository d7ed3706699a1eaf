"""Vehicle bootstrap of the pooled RMSE (PROTOCOL section 4): resample vehicles, not anchors."""

from __future__ import annotations

import numpy as np

_CHUNK_ELEMENTS = 1 << 22  # draws x vehicles per chunk (~32 MiB of float64 weights)


def bootstrap_rmse_ci(
    squared_errors: np.ndarray,
    vehicle_keys: np.ndarray,
    n_boot: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> np.ndarray:
    """(5, 2) percentile [low, high] of the pooled RMSE per horizon, resampling vehicles with replacement."""
    se = np.asarray(squared_errors, dtype=np.float64)  # (T, H)
    keys = np.asarray(vehicle_keys)  # (T,) or (T, m) for composite keys
    if se.ndim != 2 or se.shape[0] == 0:
        raise ValueError(f"squared_errors must be a non-empty (T, H) array, got shape {se.shape}")
    if keys.shape[:1] != se.shape[:1] or keys.ndim not in (1, 2):
        raise ValueError(
            f"vehicle_keys must be (T,) with T = {se.shape[0]}, got shape {keys.shape}"
        )
    if n_boot < 1:
        raise ValueError(f"n_boot must be at least 1, got {n_boot}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")

    _, inverse = np.unique(keys, axis=0 if keys.ndim == 2 else None, return_inverse=True)
    inverse = inverse.reshape(-1)  # (T,) vehicle index of each target
    n_veh = int(inverse.max()) + 1
    veh_sums = np.zeros(
        (n_veh, se.shape[1]), dtype=np.float64
    )  # (V, H) squared-error sum per vehicle
    np.add.at(veh_sums, inverse, se)
    veh_counts = np.bincount(inverse, minlength=n_veh).astype(
        np.float64
    )  # (V,) targets per vehicle
    table = np.concatenate([veh_sums, veh_counts[:, None]], axis=1)  # (V, H + 1)

    rng = np.random.default_rng(seed)
    chunk = max(1, min(n_boot, _CHUNK_ELEMENTS // n_veh))
    totals = np.empty((n_boot, table.shape[1]), dtype=np.float64)  # (n_boot, H + 1)
    for start in range(0, n_boot, chunk):
        b = min(chunk, n_boot - start)
        draws = rng.integers(0, n_veh, size=(b, n_veh))  # (b, V) vehicles drawn per replicate
        flat = (draws + (np.arange(b) * n_veh)[:, None]).ravel()
        weights = np.bincount(flat, minlength=b * n_veh).reshape(b, n_veh)  # (b, V) times drawn
        totals[start : start + b] = weights.astype(np.float64) @ table
    rmse = np.sqrt(totals[:, :-1] / totals[:, -1:])  # (n_boot, H)
    tail = 100.0 * (1.0 - level) / 2.0
    return np.percentile(rmse, [tail, 100.0 - tail], axis=0).T  # (H, 2)
