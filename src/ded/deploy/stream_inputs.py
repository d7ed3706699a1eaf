"""What the streaming Predictor accepts, checked where it enters: frame numbers, time stamps and rows.

Every check raises a ``DedError`` of one line that names the frame and, for a bad row, the vehicle; a
caller's feed never reaches the model with a value the batch path would not have read from a file.
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np

from ded.data.ranges import (
    MAX_FRAME,
    MAX_FRAME_RATE_HZ,
    MAX_ID,
    MAX_LENGTH_M,
    MAX_POSITION_M,
    MAX_WIDTH_M,
)
from ded.errors import DedError
from ded.units import PROTOCOL_RATE_HZ

UNITS = {"ft": 0.3048, "m": 1.0}  # metres per unit of the caller's lengths
# The bounds are the readers' own (ded.data.ranges: what the cache's types hold), so that a feed is refused
# exactly where the same rows in a file would be: frames 0 .. 2^27 - 1, vehicle ids 0 .. 2^24 - 1, positions
# within 2^14 m (float32 keeps 1 mm there), frame rates whole multiples of 5 Hz up to 1000 Hz.
TIME_TOLERANCE = 0.25  # a frame's time stamp may be off the stated rate's grid by a quarter of a frame


def check_units(units: str) -> float:
    """Metres per unit of ``units`` (``"ft"`` or ``"m"``)."""
    if units not in UNITS:
        raise DedError(f"units {units!r}: expected one of {', '.join(UNITS)}.")
    return UNITS[units]


def check_rate(frame_rate_hz) -> int:
    """A feed's frame rate: a whole multiple of the protocol's 5 Hz, at most 1000 Hz."""
    ok = isinstance(frame_rate_hz, Real) and not isinstance(frame_rate_hz, bool) and math.isfinite(frame_rate_hz)
    if not (ok and frame_rate_hz == round(frame_rate_hz) and PROTOCOL_RATE_HZ <= frame_rate_hz <= MAX_FRAME_RATE_HZ
            and round(frame_rate_hz) % PROTOCOL_RATE_HZ == 0):
        raise DedError(f"frame_rate_hz {frame_rate_hz!r}: expected a whole multiple of the protocol's {PROTOCOL_RATE_HZ} Hz "
                       f"(5, 10, 15, 20, 25, ...) up to {MAX_FRAME_RATE_HZ} Hz.")
    return int(round(frame_rate_hz))


def check_frame(frame) -> int:
    """A frame number as an int: a whole number (an int, or a float with no fraction) in 0 .. ``MAX_FRAME``."""
    if isinstance(frame, bool) or not isinstance(frame, Real):
        raise DedError(f"frame {frame!r}: a frame number must be a whole number, got {type(frame).__name__}.")
    if isinstance(frame, Integral):
        value = int(frame)
    elif math.isfinite(frame) and float(frame).is_integer():
        value = int(frame)
    else:
        raise DedError(f"frame {frame!r}: a frame number must be a whole number.")
    if not 0 <= value <= MAX_FRAME:
        raise DedError(f"frame {value}: frame numbers run from 0 to {MAX_FRAME}.")
    return value


def check_time(time_s, frame: int) -> float | None:
    """A frame's time stamp in seconds (None: not given), finite."""
    if time_s is None:
        return None
    if isinstance(time_s, bool) or not isinstance(time_s, Real) or not math.isfinite(time_s):
        raise DedError(f"frame {frame}: time_s {time_s!r} is not a finite number of seconds.")
    return float(time_s)


def check_spacing(frame: int, time_s: float, previous_frame: int, previous_time_s: float, rate_hz: int) -> None:
    """Frames ``previous_frame`` and ``frame`` must lie as far apart in time as the stated rate says."""
    frames = frame - previous_frame
    expected = frames / rate_hz
    elapsed = time_s - previous_time_s
    if abs(elapsed - expected) > TIME_TOLERANCE / rate_hz:
        seen = f", {frames / elapsed:.4g} Hz" if elapsed > 0 else ""
        raise DedError(f"frame {frame}: {elapsed:.4g} s after frame {previous_frame} ({frames} frame(s){seen}), where the "
                       f"stated frame_rate_hz={rate_hz} means {expected:.4g} s; build the Predictor with the feed's rate.")


ROW_COLUMNS = ("vehicle_id", "x", "y")
DIMENSION_COLUMNS = ("length", "width", "vehicle_class")  # optional: the vehicle's size (caller's units) and class
ROW_FORMS = "(vehicle_id, x, y) or (vehicle_id, x, y, lane[, length, width, vehicle_class])"


def parse_rows(rows, frame: int, scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``rows`` of (vehicle_id, x, y), (vehicle_id, x, y, lane) or (vehicle_id, x, y, lane, length, width,
    vehicle_class): an (n, 3, 4 or 7) array, a sequence of them, or a DataFrame with columns vehicle_id,
    x, y and optional lane, length, width, vehicle_class; in the caller's units (``scale`` metres per unit).
    Returns ids (n,) int64, positions (n, 2) float32 m (as the cache stores them), lanes (n,) int64 (-1 where
    not given: an empty or NaN lane, or -1) and sizes (n, 3) float64: length m, width m (NaN unknown: not
    given, NaN or 0, as the cache reads a size of 0) and NGSIM's v_Class (NaN unknown: not given, NaN or -1)."""
    if hasattr(rows, "columns"):  # a DataFrame
        missing = [c for c in ROW_COLUMNS if c not in rows.columns]
        if missing:
            raise DedError(f"frame {frame}: missing column(s) {', '.join(missing)}; expected vehicle_id, x, y "
                           "and optional lane, length, width, vehicle_class.")
        if any(c in rows.columns for c in DIMENSION_COLUMNS):
            rows = rows.reindex(columns=[*ROW_COLUMNS, "lane", *DIMENSION_COLUMNS]).to_numpy()
        else:
            rows = rows[[*ROW_COLUMNS, *(["lane"] if "lane" in rows.columns else [])]].to_numpy()
    try:
        array = np.asarray(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise DedError(f"frame {frame}: rows must be numbers (vehicle_id, x, y[, lane[, length, width, "
                       "vehicle_class]]).") from None
    if array.size == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2), np.float32), np.zeros(0, np.int64), np.zeros((0, 3))
    if array.ndim != 2 or array.shape[1] not in (3, 4, 7):
        raise DedError(f"frame {frame}: rows must be {ROW_FORMS}, got shape {array.shape}.")
    ids = array[:, 0]
    bad = ~np.isfinite(ids) | (ids != np.round(ids)) | (ids < 0) | (ids > MAX_ID)
    if bad.any():
        raise DedError(f"frame {frame}: row {int(np.argmax(bad)) + 1} has vehicle id {float(ids[bad][0])!r}; vehicle ids must "
                       f"be whole numbers from 0 to {MAX_ID:,}.")
    ids = ids.astype(np.int64)
    unique, first = np.unique(ids, return_index=True)
    if len(unique) != len(ids):
        dup = int(ids[np.setdiff1d(np.arange(len(ids)), first)[0]])
        raise DedError(f"frame {frame}: vehicle {dup} appears twice in one frame.")
    metres = array[:, 1:3] * scale
    bad = ~np.isfinite(metres).all(axis=1) | (np.abs(metres) >= MAX_POSITION_M).any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        what = "is not finite" if not np.isfinite(metres[i]).all() else \
            f"is beyond +-{MAX_POSITION_M:,.0f} m (positions are kept to 1 mm; subtract an origin of your road)"
        raise DedError(f"frame {frame}: vehicle {ids[i]}: position ({float(array[i, 1])!r}, {float(array[i, 2])!r}) {what}.")
    lanes = np.full(len(ids), -1, np.int64)
    if array.shape[1] >= 4:
        given = array[:, 3]
        known = np.isfinite(given) & (given != -1)
        bad = known & ((given != np.round(given)) | (given < 0) | (given > 10_000))
        if bad.any():
            i = int(np.argmax(bad))
            raise DedError(f"frame {frame}: vehicle {ids[i]}: lane {float(given[i])!r}; a lane is a whole number from 0 to "
                           "10000 (-1 or NaN: not known).")
        lanes[known] = given[known].astype(np.int64)
    sizes = np.full((len(ids), 3), np.nan)
    if array.shape[1] == 7:
        sizes = _checked_sizes(array[:, 4:7], ids, frame, scale)
    return ids, metres.astype(np.float32), lanes, sizes


def _checked_sizes(given: np.ndarray, ids: np.ndarray, frame: int, scale: float) -> np.ndarray:
    """(n, 3) length m, width m, class, NaN unknown, from the caller's (n, 3); a bad value is an error naming the
    vehicle (the readers' limits, ``ded.data.ranges``)."""
    sizes = given * np.array([scale, scale, 1.0])
    sizes[:, :2][sizes[:, :2] == 0] = np.nan  # a size of 0 is unknown, as the cache reads it
    sizes[sizes[:, 2] == -1, 2] = np.nan
    for k, (name, largest) in enumerate((("length", MAX_LENGTH_M), ("width", MAX_WIDTH_M))):
        with np.errstate(invalid="ignore"):
            bad = ~np.isnan(sizes[:, k]) & ~((sizes[:, k] > 0) & (sizes[:, k] <= largest))
        if bad.any():
            i = int(np.argmax(bad))
            raise DedError(f"frame {frame}: vehicle {ids[i]}: {name} {float(given[i, k])!r}; a vehicle's {name} is > 0 "
                           f"and at most {largest:g} m (0 or NaN: not known).")
    cls = sizes[:, 2]
    with np.errstate(invalid="ignore"):
        bad = ~np.isnan(cls) & ~((cls == np.round(cls)) & (cls >= 0) & (cls <= 127))
    if bad.any():
        i = int(np.argmax(bad))
        raise DedError(f"frame {frame}: vehicle {ids[i]}: vehicle_class {float(cls[i])!r}; a class is a whole number "
                       "from 0 to 127 (NGSIM's v_Class: 1 motorcycle, 2 auto, 3 truck; -1 or NaN: not known).")
    return sizes
