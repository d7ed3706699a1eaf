"""A cache's ``meta.json`` read and checked against its own schema before any field of it is used.

A meta.json that is not UTF-8, not JSON, not an object, lacks a field, holds a field of the wrong
type, or lacks the integrity record (``manifest``: the size and SHA-256 of every array) is refused
with one error naming the file and the field: a cache whose manifest is gone cannot be trusted (its
arrays could be anything), so it is refused, never opened unchecked.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from ded.data.ranges import check_frame_rate
from ded.errors import DedError
from ded.units import DOWNSAMPLE, FUTURE_POINTS, HISTORY_POINTS

_HEX64 = re.compile(r"[0-9a-f]{64}")
# field -> (type(s), what it is): the top level every cache of a readable format has
TOP_LEVEL = {
    "format_version": (int, "an integer"),
    "key": (str, "a string"),
    "split_rule": (str, "a string"),
    "recordings": (list, "a list of recordings"),
    "counts": (dict, "an object"),
    "manifest": (dict, "the arrays' sizes and SHA-256 (the cache's integrity record)"),
}
FIXED = {"history_points": HISTORY_POINTS, "future_points": FUTURE_POINTS, "downsample": DOWNSAMPLE}


def read_meta(path: Path) -> dict:
    """``path`` (a cache's meta.json) parsed; refused unless it is UTF-8 JSON holding an object."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise DedError(f"{path}: is not UTF-8 text (byte {error.start}); the cache is damaged, re-run "
                       "`ded prepare`.") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as error:
        raise DedError(f"{path}: is not valid JSON ({error}); re-run `ded prepare`.") from None
    if not isinstance(meta, dict):
        raise DedError(f"{path}: holds a JSON {type(meta).__name__}, not an object; the cache is damaged, re-run "
                       "`ded prepare`.")
    return meta


def check_meta(meta: dict, path: Path, arrays: tuple[str, ...]) -> None:
    """Every field the cache's readers use, present and of its type; the manifest lists every array."""
    def refuse(field: str, what: str) -> DedError:
        return DedError(f"{path}: field {field} {what}; the cache is damaged or not ded's, re-run `ded prepare`.")

    for field, (kind, what) in TOP_LEVEL.items():
        if field not in meta:
            raise refuse(field, "is missing" + (" (a cache without its integrity record is not trusted)"
                                                if field == "manifest" else ""))
        value = meta[field]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise refuse(field, f"is a {type(value).__name__}; expected {what}")
    for field, expected in FIXED.items():
        if field in meta and meta[field] != expected:
            raise refuse(field, f"is {meta[field]!r}; this version of ded samples {expected}")
    if not meta["recordings"]:
        raise refuse("recordings", "is empty")
    for i, recording in enumerate(meta["recordings"]):
        where = f"recordings[{i}]"
        if not isinstance(recording, dict) or not isinstance(recording.get("name"), str):
            raise refuse(where, "is not a recording with a name")
        rate, step = recording.get("frame_rate_hz", 10), recording.get("frame_step", 1)
        if not isinstance(rate, int) or isinstance(rate, bool):
            raise refuse(f"{where}.frame_rate_hz", f"is {rate!r}; expected an integer in Hz")
        try:
            check_frame_rate(rate, f"{path}: {where}.frame_rate_hz")
        except DedError as error:
            raise DedError(f"{error} The cache is damaged; re-run `ded prepare`.") from None
        if not isinstance(step, int) or isinstance(step, bool) or step < 1 or rate % step:
            raise refuse(f"{where}.frame_step", f"is {step!r}; expected a whole divisor of its frame rate")
    manifest = meta["manifest"]
    for name in arrays:
        entry = manifest.get(name)
        if not isinstance(entry, dict) or not isinstance(entry.get("bytes"), int) \
                or not isinstance(entry.get("sha256"), str) or not _HEX64.fullmatch(entry["sha256"]):
            raise refuse(f"manifest.{name}", "is missing or is not a size and a SHA-256")
