"""What a checkpoint's payload must be before anything in it is used: its structure, and (format 4 on)
a SHA-256 of every tensor and of every other field, written at save and checked at load.

The checksums are for damage (a flipped byte, a truncated copy, a hand-edited field), not a signature:
whoever can write the file can write its checksums. A file that passes is still only read as tensors
and plain values (``torch.load(weights_only=True)``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch

from ded.errors import DedError

CHECKSUMS = "checksums"  # the payload's field: {"state_dict": {key: hex}, "fields": {name: hex}}
SHOWN_KEYS = 5  # missing / unexpected state dict keys named in a mismatch message


def tensor_digest(tensor: torch.Tensor) -> str:
    """SHA-256 of a tensor's dtype, shape and bytes (in C order, on the CPU)."""
    flat = tensor.detach().cpu().contiguous().reshape(-1)
    digest = hashlib.sha256(f"{flat.dtype}|{tuple(tensor.shape)}|".encode())
    if flat.numel():
        digest.update(flat.view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _canonical(value: Any) -> Any:
    """A JSON-ready form of a plain value (tensors by their digest, floats by their exact repr)."""
    if isinstance(value, torch.Tensor):
        return {"tensor": tensor_digest(value)}
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, float):
        return {"float": repr(value)}
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return {"other": repr(value)}


def field_digest(value: Any) -> str:
    """SHA-256 of one non-tensor field of a checkpoint (its canonical JSON, keys sorted)."""
    return hashlib.sha256(json.dumps(_canonical(value), sort_keys=True).encode()).hexdigest()


def checksums_of(payload: dict) -> dict:
    """The checksum record of a payload: every state dict tensor and every other top-level field."""
    return {"state_dict": {key: tensor_digest(value) for key, value in payload["state_dict"].items()},
            "fields": {name: field_digest(value) for name, value in payload.items()
                       if name not in ("state_dict", CHECKSUMS)}}


def verify_checksums(payload: dict, path: Path) -> None:
    """Every tensor and field of ``payload`` against its checksum record; one error naming the file and
    the first field at fault (a missing record, a missing or extra entry, a digest that differs)."""
    record = payload.get(CHECKSUMS)
    advice = "the file was altered or damaged; use the file as `ded train` wrote it"
    if not isinstance(record, dict) or not isinstance(record.get("state_dict"), dict) \
            or not isinstance(record.get("fields"), dict):
        raise DedError(f"{path}: has no checksum record (a format {payload.get('format_version')} checkpoint "
                       f"carries one); {advice}.")
    state, expected_state = payload["state_dict"], record["state_dict"]
    if set(state) != set(expected_state):
        odd = sorted(set(state) ^ set(expected_state))[:SHOWN_KEYS]
        raise DedError(f"{path}: its tensors are not those its checksums list ({', '.join(odd)}); {advice}.")
    for key, tensor in state.items():
        if tensor_digest(tensor) != expected_state[key]:
            raise DedError(f"{path}: tensor {key} fails its checksum; {advice}.")
    fields = {name for name in payload if name not in ("state_dict", CHECKSUMS)}
    if fields != set(record["fields"]):
        odd = sorted(fields ^ set(record["fields"]))[:SHOWN_KEYS]
        raise DedError(f"{path}: its fields are not those its checksums list ({', '.join(odd)}); {advice}.")
    for name in sorted(fields):
        if field_digest(payload[name]) != record["fields"][name]:
            raise DedError(f"{path}: field {name} fails its checksum; {advice}.")


def check_structure(payload: dict, path: Path) -> None:
    """The fields every checkpoint has, of the right types, before any of them is used."""
    def refuse(what: str) -> DedError:
        return DedError(f"{path}: is not a usable ded checkpoint ({what}); write one with `ded train`.")

    state = payload.get("state_dict")
    if not isinstance(state, dict):
        raise refuse(f"its state_dict is {type(state).__name__ if state is not None else 'missing'}, not a dict of "
                     "tensors")
    for key, value in state.items():
        if not isinstance(key, str) or not isinstance(value, torch.Tensor):
            raise refuse(f"state_dict entry {key!r} is a {type(value).__name__}, not a tensor")
    version = payload.get("format_version")
    if version != 1 and not isinstance(payload.get("architecture"), str):
        raise refuse("no architecture name")
    config = payload.get("config")
    if version != 1 and (not isinstance(config, dict) or not isinstance(config.get("model"), dict)):
        raise refuse("no config with a model block" if not isinstance(config, dict) else "its config has no model block")
    train = payload.get("train")
    if train is not None and not isinstance(train, dict):
        raise refuse(f"its train record is a {type(train).__name__}, not a dict")


def check_finite(state: dict, path: Path) -> None:
    """Every floating-point tensor finite: a NaN or infinite weight would give NaN predictions (or a
    Cholesky error) far from its cause."""
    for key, value in state.items():
        if value.is_floating_point() and value.numel() and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise DedError(f"{path}: tensor {key} holds {bad} non-finite value(s) (NaN or infinity); a trained "
                           "model has none. Use another checkpoint.")


def mismatch_message(path: Path, model: torch.nn.Module, state: dict) -> str:
    """Why ``state`` does not fit ``model``: its first missing and unexpected keys, and shapes that differ."""
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k} {tuple(state[k].shape)} for {tuple(own[k].shape)}" for k in own
              if k in state and tuple(state[k].shape) != tuple(own[k].shape) and own[k].numel()]

    def listed(keys: list[str]) -> str:
        more = f" and {len(keys) - SHOWN_KEYS} more" if len(keys) > SHOWN_KEYS else ""
        return ", ".join(keys[:SHOWN_KEYS]) + more

    parts = [f"missing {listed(missing)}" if missing else "", f"unexpected {listed(unexpected)}" if unexpected else "",
             f"shapes {listed(shapes)}" if shapes else ""]
    detail = "; ".join(p for p in parts if p) or "the weights do not load"
    return f"{path}: its weights do not fit its config ({detail})."


__all__ = ["CHECKSUMS", "check_finite", "check_structure", "checksums_of", "field_digest", "mismatch_message",
           "tensor_digest", "verify_checksums"]
