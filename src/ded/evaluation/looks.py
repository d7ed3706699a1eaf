"""How often a data set's test partition has been looked at (PROTOCOL section 3; docs/verdicts.md).

Every scoring of a test partition (``ded evaluate``, ``ded score``, ``ded compare`` of a predictions
file, every bench row) is one look. Looks are counted per data set, i.e. per cache key (the files,
split rule and sampling that shaped the cache, wherever the cache folder lies), over every model,
checkpoint and command, in one log per user: ``$DED_TEST_LOG``, else
``$XDG_STATE_HOME/ded/test-looks.json`` (``~/.local/state/ded/``). A result carries
``test_looks``: the data set's count including this look, this model's count on it, the key and the
log. The first look at a key that a cache folder's older per-folder log (``test-evaluations.json``)
already counted starts from that folder's counts.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ded.data.cache import TEST_LOG, TrajectoryCache
from ded.io import atomic_path


def log_path() -> Path:
    """The per-user log of test looks."""
    if os.environ.get("DED_TEST_LOG"):
        return Path(os.environ["DED_TEST_LOG"])
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "ded" / "test-looks.json"


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path.lock`` (processes that score at once do not lose each other's looks)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _read(path: Path) -> dict[str, Any]:
    try:
        payload = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, json.JSONDecodeError):
        payload = {}
    return payload if isinstance(payload, dict) else {}


def _folder_counts(cache: TrajectoryCache) -> dict[str, int]:
    """The cache folder's own per-model counts of before the per-data-set log (empty where none)."""
    try:
        counts = json.loads((cache.root / TEST_LOG).read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return {str(k): int(v) for k, v in counts.items() if isinstance(v, int)} if isinstance(counts, dict) else {}


def count_test_look(cache: TrajectoryCache, model: str, command: str) -> dict[str, Any] | None:
    """Record one look at ``cache``'s test partition by ``model`` (a checkpoint's resolved path, a
    predictions file's path or a model's name) from ``command``; returns the result's ``test_looks``
    (None where the log cannot be written)."""
    path = log_path()
    key = cache.meta["key"]
    try:
        with _locked(path):
            log = _read(path)
            entry = log.get(key)
            if not isinstance(entry, dict):
                earlier = _folder_counts(cache)
                entry = {"data_files": cache.meta["files"], "split_rule": cache.meta["split_rule"],
                         "looks": sum(earlier.values()), "by_model": earlier, "by_command": {},
                         "first_look": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            entry["looks"] = int(entry.get("looks", 0)) + 1
            entry.setdefault("by_model", {})[model] = int(entry["by_model"].get(model, 0)) + 1
            entry.setdefault("by_command", {})[command] = int(entry["by_command"].get(command, 0)) + 1
            entry["last_look"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
            log[key] = entry
            with atomic_path(path) as temporary:
                temporary.write_text(json.dumps(log, indent=2) + "\n")
    except OSError:
        return None
    return {"cache_key": key, "data_set": entry["looks"], "model": entry["by_model"][model], "log": str(path)}


def looks_so_far(cache_key: str) -> int | None:
    """The data set's count of test looks now (None where the log has none for the key)."""
    entry = _read(log_path()).get(cache_key)
    return int(entry["looks"]) if isinstance(entry, dict) and "looks" in entry else None


def format_looks(looks: dict[str, Any] | None) -> str:
    """The line printed beside a test figure."""
    if not looks:
        return "test looks at this data set: not counted (the log could not be written)"
    return (f"test looks at this data set (cache key {looks['cache_key']}): {looks['data_set']} in all, every model "
            f"and command, this one included; {looks['model']} of this model (log {looks['log']})")
