"""The pretrained models shipped inside the package (``ded/weights/``), used when no checkpoint is given.

Two are shipped, each with its card (``ded/weights/NAME.json``):

- ``ded-ahead-us101`` (``SHIPPED_NAME``), the default of ``ded predict``, ``replay``, ``evaluate``
  and the streaming ``Predictor``: DED with the road context (``ded-ahead``), which won on the
  real val partition in the road-ahead round;
- ``ded-us101`` (``EXPORTABLE_NAME``), the paper's DED without the context, kept as the default of
  ``ded export-model``: the ONNX graph has no lane input, so a road-context model cannot be exported.

A card says how its model was made: the command, the commit, the data (files by name and sha256),
the simulated recordings it was pretrained on (``pretraining``), its selection on val, its val
and test figures, and the size and sha256 of its ``.pt`` (checked whenever the shipped file is used) (also in docs/results.md, "The shipped model"). Neither a card nor a checkpoint's
metadata holds a path of the machine that made them.
"""

from __future__ import annotations

import hashlib
import json
from importlib import resources
from pathlib import Path
from typing import Any

from ded.errors import DedError

SHIPPED_NAME = "ded-ahead-us101"  # the default model
EXPORTABLE_NAME = "ded-us101"  # the shipped DED without the road context: ONNX export's default
SHIPPED_NAMES = (SHIPPED_NAME, EXPORTABLE_NAME)


def shipped_checkpoint(name: str = SHIPPED_NAME) -> Path:
    """A shipped checkpoint's path (a file of the installed package); the default model's by default.
    The file is checked against its card (size and sha256) first: a damaged or swapped file is refused."""
    path = Path(str(resources.files("ded") / "weights" / f"{name}.pt"))
    if not path.is_file():
        raise DedError(f"the shipped model {name} is missing from this installation ({path}); give --checkpoint.")
    check_against_card(path, shipped_card(name))
    return path


def check_against_card(path: Path, card: dict) -> None:
    """``path`` is the file its card describes: the card's ``bytes`` and ``sha256``, both required."""
    expected, size = card.get("sha256"), card.get("bytes")
    if not isinstance(expected, str) or not isinstance(size, int):
        raise DedError(f"{path}: its card has no sha256 and size of the weights; the installation is damaged, "
                       "reinstall ded or give --checkpoint.")
    if path.stat().st_size != size or _sha256(path) != expected:
        raise DedError(f"{path}: is not the file its card describes ({size:,} bytes, sha256 {expected[:12]}...); "
                       "the installation is damaged or the file was replaced: reinstall ded or give --checkpoint.")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def shipped_card(name: str = SHIPPED_NAME) -> dict:
    """How a shipped model was made and what it scores (the JSON beside it; {} where it is absent)."""
    path = Path(str(resources.files("ded") / "weights" / f"{name}.json"))
    if not path.is_file():
        return {}
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DedError(f"{path}: the shipped model's card is unreadable ({error}); reinstall ded.") from None
    if not isinstance(card, dict):
        raise DedError(f"{path}: the shipped model's card is a {type(card).__name__}, not an object; reinstall ded.")
    return card


def checkpoint_or_shipped(path: str | Path | None, name: str = SHIPPED_NAME) -> Path:
    """``path``, or the shipped checkpoint ``name`` (the default model's) when None."""
    return Path(path) if path is not None else shipped_checkpoint(name)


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
