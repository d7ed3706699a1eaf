"""Split rules: vehicles of each recording to train / val / test (PROTOCOL section 3)."""

from __future__ import annotations

import math
import re

import numpy as np

SPLIT_RULES = ("paper", "cslstm")
_FOLD_RULE = re.compile(r"folds(\d+)-(\d+)")


def fold_rule(folds: int, fold: int) -> str:
    """The split rule of cross-fitting fold ``fold`` of ``folds`` (``ded bench --folds``): ``foldsK-k``."""
    if not 2 <= folds or not 0 <= fold < folds:
        raise ValueError(f"fold {fold} of {folds}: expected 0 <= fold < folds and folds >= 2")
    return f"folds{folds}-{fold}"


def parse_fold_rule(rule: str) -> tuple[int, int] | None:
    """(folds, fold) of a ``foldsK-k`` rule, None for any other text."""
    match = _FOLD_RULE.fullmatch(str(rule))
    if match is None:
        return None
    folds, fold = int(match.group(1)), int(match.group(2))
    return (folds, fold) if folds >= 2 and 0 <= fold < folds else None


def is_split_rule(rule: str) -> bool:
    return rule in SPLIT_RULES or parse_fold_rule(rule) is not None


def _round_half_up(value: float) -> int:
    # Python's round() rounds half to even; the rule is stated as ordinary rounding.
    return int(math.floor(value + 0.5))


def cslstm_cut_off(largest_id: np.ndarray | float, share: float) -> np.ndarray:
    """``round(share * largest_id)`` as CS-LSTM's ``preprocess_data.m`` computes it, in single precision
    (float32, same shape as ``largest_id``).

    The script holds ``traj`` as ``single``, so ``0.7 * max(id)`` is MATLAB's mixed single * double: the
    double constant is converted to single and the product rounded to single; ``round`` then rounds half
    away from zero. In double the cut-off can differ by one: for a largest id of 45, single gives
    0.7f * 45 = 31.5 exactly (-> 32), double 31.499999999999996 (-> 31). (Multiplying in double and
    rounding the product to single gives the same cut-offs for every id up to 200,000.)
    """
    product = np.float32(share) * np.asarray(largest_id, dtype=np.float32)  # IEEE single product
    # half away from zero, exactly: a float32 plus 0.5 is exact in float64 (np.round rounds half to even)
    magnitude = np.floor(np.abs(product.astype(np.float64)) + 0.5)
    return (np.sign(product) * magnitude).astype(np.float32)


def split_vehicles(vehicle_ids: np.ndarray, rule: str) -> np.ndarray:
    """Partition code (0 train, 1 val, 2 test) for each entry of ``vehicle_ids`` (one recording).

    ``paper``: sort the n unique ids; the first round(0.7 n) are train, up to round(0.9 n) val,
    the rest test. ``cslstm``: ids <= round(0.7 max) train, <= round(0.8 max) val, the rest test, the
    cut-offs in single precision as CS-LSTM's script computes them (``cslstm_cut_off``).
    """
    vehicle_ids = np.asarray(vehicle_ids, dtype=np.int64)
    if rule == "paper":
        unique = np.unique(vehicle_ids)
        rank = np.searchsorted(unique, vehicle_ids)
        n = len(unique)
        train_end, val_end = _round_half_up(0.7 * n), _round_half_up(0.9 * n)
        return np.where(rank < train_end, 0, np.where(rank < val_end, 1, 2)).astype(np.int8)
    if rule == "cslstm":
        # the script compares single ids with single cut-offs; ids below 2**24 (all of NGSIM's) are exact in
        # single, so this is the integer comparison there
        ids_single = vehicle_ids.astype(np.float32)
        largest = ids_single.max() if len(ids_single) else np.float32(0)
        train_max, val_max = cslstm_cut_off(largest, 0.7), cslstm_cut_off(largest, 0.8)
        return np.where(
            ids_single <= train_max, 0, np.where(ids_single <= val_max, 1, 2)
        ).astype(np.int8)
    if (folded := parse_fold_rule(rule)) is not None:
        return _fold_partition(vehicle_ids, *folded)
    raise ValueError(f"unknown split rule {rule!r}; expected one of {', '.join(SPLIT_RULES)}")


def _fold_partition(vehicle_ids: np.ndarray, folds: int, fold: int) -> np.ndarray:
    """``foldsK-k``: the n unique ids, sorted, cut into K contiguous folds of (nearly) equal size in id
    (entry, so time) order; fold k is test; of the other vehicles, in id order, the last round(2/9 of
    them) are val (the paper rule's val share of train + val) and the rest train."""
    unique = np.unique(vehicle_ids)
    rank = np.searchsorted(unique, vehicle_ids)
    n = len(unique)
    fold_of = (np.arange(n) * folds) // max(n, 1)  # (n,) contiguous folds in id order
    rest = np.flatnonzero(fold_of != fold)  # ranks outside the test fold, in id order
    code = np.zeros(n, dtype=np.int8)
    code[fold_of == fold] = 2
    n_val = _round_half_up(2 / 9 * len(rest))
    if n_val:
        code[rest[len(rest) - n_val:]] = 1
    return code[rank]
