"""Where a result came from: package version and git commit, stamped into every cache, checkpoint and result."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

from ded.version import __version__


@functools.lru_cache(maxsize=1)
def git_commit() -> str:
    """The commit of the source tree ded runs from (with ``-dirty`` if it has changes), or 'unknown'."""
    source = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=source, capture_output=True, text=True, timeout=5
        )
        if commit.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=source, capture_output=True, text=True, timeout=5,
        )
        suffix = "-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else ""
        return commit.stdout.strip() + suffix
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance() -> dict[str, str]:
    """``{"ded_version": ..., "git_commit": ...}``."""
    return {"ded_version": __version__, "git_commit": git_commit()}
