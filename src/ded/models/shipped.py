"""The pretrained DED shipped inside the package (``ded/weights/``), used when no checkpoint is given.

Its card (``ded/weights/ded-us101.json``) says how it was made: the command, the commit, the data
(files by name and sha256), the simulated recordings it was pretrained on (``pretraining``), its
selection on val, and its val and test figures (also in docs/results.md, "The shipped model").
Neither the card nor the checkpoint's metadata holds a path of the machine that made them.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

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


def pretraining_seeds(card: dict | None = None) -> set[int]:
    """The simulator seeds of every recording the shipped model was pretrained on (from its card)."""
    card = shipped_card() if card is None else card
    return {int(r["seed"]) for r in (card.get("pretraining") or {}).get("recordings", [])}


def path_like_strings(value: Any) -> list[str]:
    """Every string inside ``value`` (dict keys and values, lists, nested) that holds a path with a folder
    component or an absolute path (a ``/`` or ``\\`` anywhere, or a leading ``~``): what a
    shipped card or checkpoint must not hold, since it names the machine that made it."""
    if isinstance(value, dict):
        return [s for item in (*value.keys(), *value.values()) for s in path_like_strings(item)]
    if isinstance(value, (list, tuple)):
        return [s for item in value for s in path_like_strings(item)]
    if isinstance(value, str) and ("/" in value or "\\" in value or value.startswith("~")):
        return [value]
    return []
