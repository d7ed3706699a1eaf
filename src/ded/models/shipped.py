"""The pretrained DED shipped inside the package (``ded/weights/``), used when no checkpoint is given.

Its card (``ded/weights/ded-us101.json``) says how it was made: the command, the commit, the data,
its selection on val, and its val and test figures (also in docs/results.md, "The shipped model").
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from ded.errors import DedError

SHIPPED_NAME = "ded-us101"


def shipped_checkpoint() -> Path:
    """The shipped checkpoint's path (a file of the installed package)."""
    path = Path(str(resources.files("ded") / "weights" / f"{SHIPPED_NAME}.pt"))
    if not path.is_file():
        raise DedError(f"the shipped model is missing from this installation ({path}); give --checkpoint.")
    return path


def shipped_card() -> dict:
    """How the shipped model was made and what it scores (the JSON beside it)."""
    path = Path(str(resources.files("ded") / "weights" / f"{SHIPPED_NAME}.json"))
    return json.loads(path.read_text()) if path.is_file() else {}


def checkpoint_or_shipped(path: str | Path | None) -> Path:
    """``path``, or the shipped checkpoint when None."""
    return Path(path) if path is not None else shipped_checkpoint()
