"""Split rules: vehicles of each recording to train / val / test (PROTOCOL section 3)."""

from __future__ import annotations

import math

import numpy as np

SPLIT_RULES = ("paper", "cslstm")


def _round_half_up(value: float) -> int:
    # Python's round() rounds half to even; the rule is stated as ordinary rounding.
    return int(math.floor(value + 0.5))


def split_vehicles(vehicle_ids: np.ndarray, rule: str) -> np.ndarray:
    """Partition code (0 train, 1 val, 2 test) for each entry of ``vehicle_ids`` (one recording).

    ``paper``: sort the n unique ids; the first round(0.7 n) are train, up to round(0.9 n) val,
    the rest test. ``cslstm``: ids <= round(0.7 max) train, <= round(0.8 max) val, the rest test.
    """
    vehicle_ids = np.asarray(vehicle_ids, dtype=np.int64)
    if rule == "paper":
        unique = np.unique(vehicle_ids)
        rank = np.searchsorted(unique, vehicle_ids)
        n = len(unique)
        train_end, val_end = _round_half_up(0.7 * n), _round_half_up(0.9 * n)
        return np.where(rank < train_end, 0, np.where(rank < val_end, 1, 2)).astype(np.int8)
    if rule == "cslstm":
        largest = int(vehicle_ids.max()) if len(vehicle_ids) else 0
        train_max, val_max = _round_half_up(0.7 * largest), _round_half_up(0.8 * largest)
        return np.where(
            vehicle_ids <= train_max, 0, np.where(vehicle_ids <= val_max, 1, 2)
        ).astype(np.int8)
    raise ValueError(f"unknown split rule {rule!r}; expected one of {', '.join(SPLIT_RULES)}")
