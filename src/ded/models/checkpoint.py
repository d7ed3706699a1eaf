"""The checkpoint format, owned here: self-describing, atomic, read with ``weights_only=True``.

A checkpoint is a dict of tensors and plain values (nothing is ever unpickled from a file a user was
handed: ``torch.load(weights_only=True)`` refuses anything else, and so do we):

- ``format`` = ``"ded-checkpoint"``, ``format_version`` (now 2) and ``architecture`` (a name of
  ``ded.models.registry``) at the top level;
- ``model``: the model's own name (``ded-variant1``, ``cslstm-m``, ...); ``config``: the resolved run
  config (``model`` and ``train`` blocks); ``state_dict``; ``ded_version`` and ``git_commit``;
- ``train``: what training recorded (data, cache key, val RMSE, endpoint statistics, ...).

Compatibility, in one place (``upgrade``): format 1 (written up to commit c8276d5) kept the
architecture in ``train.architecture`` (absent before the baselines came, meaning DED) and stored the
standardisers' statistics under per-model buffer names, and MID's denoiser outside its diffusion;
it is read by renaming those keys. A file of an unknown or newer format is refused with its version.
"""

from __future__ import annotations

import pickle
from dataclasses import fields
from pathlib import Path
from typing import Any

import torch

from ded.config import load_config
from ded.errors import DedError
from ded.io import atomic_path
from ded.models.base import TrajectoryModel
from ded.models.diffusion import SAMPLER_FIELDS
from ded.models.registry import architecture, build
from ded.provenance import provenance

FORMAT = "ded-checkpoint"
FORMAT_VERSION = 2
# format 1 -> 2: state_dict keys renamed per architecture (old prefix -> new prefix)
V1_RENAMES = {
    "ded": {"endpoint_mean": "standardiser.mean", "endpoint_std": "standardiser.std"},
    "pecnet": {"endpoint_mean": "standardiser.mean", "endpoint_std": "standardiser.std"},
    "mid": {"residual_mean": "standardiser.mean", "residual_std": "standardiser.std",
            "denoiser.": "diffusion.denoiser."},
}


def save_checkpoint(path: str | Path, architecture_name: str, model: torch.nn.Module, config: dict,
                    extra: dict | None = None) -> None:
    """Write a checkpoint atomically (a temporary file renamed into place)."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "architecture": architecture_name,
        "model": getattr(model, "name", architecture_name),
        "config": config,
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        **provenance(),
        **(extra or {}),
    }
    with atomic_path(path) as temporary:
        torch.save(payload, temporary)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True`` and bring it to the current format; a file
    holding anything but tensors and plain values, or of an unknown format, is refused."""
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
    return upgrade(payload, path)


def upgrade(payload: dict, path: str | Path = "checkpoint") -> dict:
    """The payload in the current format: format 1 is converted (see the module docstring), the current
    one is returned as it is, any other is refused with its version named."""
    version = payload.get("format_version")
    if version == FORMAT_VERSION:
        return payload
    if version != 1:
        newer = isinstance(version, int) and version > FORMAT_VERSION
        raise DedError(
            f"{path}: checkpoint format {version!r} is {'newer than' if newer else 'not'} the format "
            f"{FORMAT_VERSION} this version of ded reads" + ("; upgrade ded to read it." if newer else ".")
        )
    train = payload.get("train") if isinstance(payload.get("train"), dict) else {}
    name = train.get("architecture", "ded")
    renames = V1_RENAMES.get(name, {})
    state = {}
    for key, value in payload["state_dict"].items():
        for old, new in renames.items():
            if key == old or (old.endswith(".") and key.startswith(old)):
                key = new + key[len(old):]
                break
        state[key] = value
    return {**payload, "format_version": FORMAT_VERSION, "architecture": name, "state_dict": state,
            "upgraded_from_format": 1}


def load_model(path: str | Path, overrides: list[str] | None = None) -> tuple[TrajectoryModel, dict]:
    """Rebuild a trained model from a checkpoint; returns it (in eval mode) and the payload.

    ``overrides`` are ``KEY=VALUE`` changes of the model config's sampling fields
    (``diffusion.num_samples=8``), merged and validated like every other config; any other key is refused.
    """
    payload = load_checkpoint(path)
    arch = architecture(payload["architecture"])
    overrides = list(overrides or [])
    if overrides and "diffusion" not in {f.name for f in fields(arch.config)}:
        raise DedError(f"{path}: this {payload.get('model', arch.name)} model has no diffusion sampler; "
                       "drop --samples/--steps.")
    sampling = {f"diffusion.{name}" for name in SAMPLER_FIELDS}
    structural = [o for o in overrides if o.split("=", 1)[0] not in sampling]
    if structural:
        raise DedError(f"{path}: only sampling settings of a trained model may change "
                       f"(diffusion.{{{', '.join(SAMPLER_FIELDS)}}}), not {', '.join(structural)}.")
    config = load_config(arch.config, payload["config"]["model"], overrides=overrides)
    try:
        model = build(arch.name, config)
    except ValueError as error:
        raise DedError(f"{path}: {error}.") from None
    if overrides and model.diffusion_settings() is None:
        raise DedError(f"{path}: this {model.name} model has no diffusion sampler; drop --samples/--steps.")
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as error:
        raise DedError(f"{path}: its weights do not fit its config ({str(error).splitlines()[0]}).") from None
    model.eval()
    return model, payload
