"""Self-describing checkpoints: state_dict + resolved config + version + commit, atomic, weights_only.

Nothing is ever unpickled from a file a user was handed: loading uses ``torch.load(weights_only=True)``,
which accepts tensors and plain Python values only, and anything else is refused with a clear error.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

from ded.errors import DedError
from ded.io import atomic_path
from ded.provenance import provenance

FORMAT = "ded-checkpoint"
FORMAT_VERSION = 1


def save_checkpoint(path: str | Path, model_name: str, model: torch.nn.Module, config: dict, extra: dict | None = None) -> None:
    """Write a checkpoint atomically (a temporary file renamed into place)."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model": model_name,
        "config": config,
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        **provenance(),
        **(extra or {}),
    }
    with atomic_path(path) as temporary:
        torch.save(payload, temporary)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; a file holding anything else is refused."""
    path = Path(path)
    if not path.is_file():
        raise DedError(f"{path}: no such checkpoint file.")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else "unsupported object"
        raise DedError(
            f"{path}: refused: the file holds objects other than tensors and plain values, and ded never "
            f"unpickles those ({first[:200]}). Only checkpoints written by `ded train` can be loaded."
        ) from None
    except (RuntimeError, EOFError, ValueError, OSError) as error:
        raise DedError(f"{path}: is not a readable checkpoint ({str(error).splitlines()[0][:200]}).") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise DedError(f"{path}: is not a ded checkpoint (no '{FORMAT}' header); write one with `ded train`.")
    if payload.get("format_version") != FORMAT_VERSION:
        raise DedError(
            f"{path}: checkpoint format {payload.get('format_version')} is not the format {FORMAT_VERSION} "
            "this version of ded reads."
        )
    return payload
