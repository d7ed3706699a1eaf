"""The checkpoint format, owned here: self-describing, atomic, read with ``weights_only=True``.

A checkpoint is a dict of tensors and plain values (nothing is ever unpickled from a file a user was
handed: ``torch.load(weights_only=True)`` refuses anything else, and so do we):

- ``format`` = ``"ded-checkpoint"``, ``format_version`` (now 4) and ``architecture`` (a name of
  ``ded.models.registry``) at the top level;
- ``model``: the model's own name (``ded-variant1``, ``cslstm-m``, ...); ``config``: the resolved run
  config (``model`` and ``train`` blocks); ``state_dict``; ``ded_version`` and ``git_commit``;
- ``train``: what training recorded (data, cache key, val RMSE, endpoint statistics, ...);
- ``checksums`` (format 4 on): a SHA-256 of every tensor of the state dict and of every other field
  (``ded.models.checkpoint_checks``), checked at load before anything is used: a flipped byte, a cut
  or a hand-edited field is refused naming the file and the field.

Before the checksums and after them, the structure is checked (a state dict of tensors, a config
with a model block, an architecture name) and every floating-point tensor must be finite: a file
that is not what ``save_checkpoint`` writes is one error naming it, never an IndexError or a
Cholesky error later.

Compatibility, in one place (``upgrade``), one step per format:

- format 1 (written up to commit c8276d5) kept the architecture in ``train.architecture`` (absent
  before the baselines came, meaning DED) and stored the standardisers' statistics under per-model
  buffer names, and MID's denoiser outside its diffusion; it is read by renaming those keys.
- format 2 (up to the step-counted regimes) counted regimes in epochs (an ``epoch`` buffer,
  ``mse_warmup_epochs``, DED's ``switch_epoch``) and had only DED's self-attention TP with the
  anchored prior. It is read with its decoder layout and prior written into the config (the
  layout the weights were trained for), the epoch settings dropped for the step-counted ones'
  defaults, ``trained_steps`` = 0 (not counted then) and DED's endpoint noise at its configured
  value. Inference is unchanged.
- format 3 (up to the checksums) is format 4 without the checksum record: read as it is, unverified
  (nothing can verify a file written before its checksums were), and marked ``checksums_verified``
  False. Re-saving it (``save_checkpoint`` of the loaded model) adds the record.

A file of an unknown or newer format is refused with its version.
"""

from __future__ import annotations

import copy
import pickle
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import torch

from ded.config import load_config
from ded.errors import DedError
from ded.io import atomic_path
from ded.models.base import TrajectoryModel
from ded.models.checkpoint_checks import (
    CHECKSUMS,
    check_finite,
    check_structure,
    checksums_of,
    mismatch_message,
    verify_checksums,
)
from ded.models.ded.config import CalibrationConfig
from ded.models.diffusion import SamplerChange
from ded.models.registry import architecture, build
from ded.provenance import provenance

FORMAT = "ded-checkpoint"
FORMAT_VERSION = 4
CHECKSUMMED_FROM = 4  # the first format that carries checksums
LOAD_ONLY_FIELDS = (CHECKSUMS, "checksums_verified", "upgraded_from_format")  # added at load, never saved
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
        **{k: v for k, v in (extra or {}).items() if k not in LOAD_ONLY_FIELDS},
    }
    payload[CHECKSUMS] = checksums_of(payload)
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
    except Exception as error:  # noqa: BLE001 - torch raises RuntimeError, EOFError, KeyError, ... on bad bytes
        first = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
        raise DedError(f"{path}: is not a readable checkpoint ({first}).") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise DedError(f"{path}: is not a ded checkpoint (no '{FORMAT}' header); write one with `ded train`.")
    version = payload.get("format_version")
    if isinstance(version, int) and not isinstance(version, bool) and 1 <= version <= FORMAT_VERSION:
        check_structure(payload, path)
        if version >= CHECKSUMMED_FROM:
            verify_checksums(payload, path)
        check_finite(payload["state_dict"], path)
    return upgrade(payload, path)


def add_checksums(source: str | Path, target: str | Path) -> dict:
    """Re-write a format 3 checkpoint as format 4, its tensors and fields exactly as they are, with the
    checksum record; returns the written payload. (How the shipped weights got theirs.)"""
    payload = torch.load(Path(source), map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or payload.get("format_version") != 3:
        raise DedError(f"{source}: only a format 3 ded checkpoint gets checksums added.")
    check_structure(payload, Path(source))
    check_finite(payload["state_dict"], Path(source))
    payload = {**payload, "format_version": FORMAT_VERSION}
    payload[CHECKSUMS] = checksums_of(payload)
    with atomic_path(target) as temporary:
        torch.save(payload, temporary)
    return payload


def upgrade(payload: dict, path: str | Path = "checkpoint") -> dict:
    """The payload in the current format: older formats are converted step by step (see the module
    docstring), the current one is returned as it is, any other is refused with its version named."""
    version = payload.get("format_version")
    if version == FORMAT_VERSION:
        payload.setdefault("checksums_verified", CHECKSUMS in payload)
        return payload
    if version == 3:  # the same layout, written before the checksums (see the module docstring)
        return {**payload, "format_version": FORMAT_VERSION, "checksums_verified": False}
    if version not in (1, 2):
        newer = isinstance(version, int) and version > FORMAT_VERSION
        raise DedError(
            f"{path}: checkpoint format {version!r} is {'newer than' if newer else 'not'} the format "
            f"{FORMAT_VERSION} this version of ded reads" + ("; upgrade ded to read it." if newer else ".")
        )
    original = version
    if version == 1:
        payload, version = _upgrade_1_to_2(payload), 2
    payload = _upgrade_2_to_3(payload)
    return {**payload, "format_version": FORMAT_VERSION, "upgraded_from_format": original, "checksums_verified": False}


def _upgrade_1_to_2(payload: dict) -> dict:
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
    return {**payload, "format_version": 2, "architecture": name, "state_dict": state}


def _upgrade_2_to_3(payload: dict) -> dict:
    name = payload["architecture"]
    config = copy.deepcopy(payload.get("config") or {})
    model = config.setdefault("model", {}) or {}
    config["model"] = model
    model.pop("mse_warmup_epochs", None)  # the LSTM baselines
    state = {k: v for k, v in payload["state_dict"].items() if k != "epoch"}
    state["trained_steps"] = torch.zeros((), dtype=torch.long)
    if name == "ded":
        regime = model.setdefault("regime", {}) or {}
        model["regime"] = regime
        for key in ("switch_epoch", "mse_warmup_epochs"):
            regime.pop(key, None)
        decoder = model.setdefault("decoder", {}) or {}
        model["decoder"] = decoder
        decoder.setdefault("attention", "self")
        decoder.setdefault("prior", "anchored")
        noise = regime.get("endpoint_noise_m", [0.2, 1.0])
        state["endpoint_noise"] = torch.tensor(noise, dtype=torch.float32)
    return {**payload, "format_version": 3, "config": config, "state_dict": state}


def load_model(path: str | Path, sampler: SamplerChange | None = None,
               calibration: CalibrationConfig | None = None,
               resolve_overlaps: bool | None = None,
               resolve_modes: str | None = None) -> tuple[TrajectoryModel, dict]:
    """Rebuild a trained model from a checkpoint; returns it (in eval mode) and the payload.

    Typed changes of settings that change no weights may come with it: ``sampler``, applied by
    the model's own ``set_sampler`` (the one channel: the same as calling it on the loaded model),
    and, for DED, ``calibration``, which replaces the stored one, and ``resolve_overlaps``, which sets
    ``joint.resolve_overlaps`` (the scene's most likely futures pushed apart where they meet), and
    ``resolve_modes``, which sets ``joint.resolve_modes`` ("all": every scene sample resolved) and, unless
    ``resolve_overlaps`` is False, switches the resolving on. A model
    without a diffusion sampler (or a calibration, or the joint block) refuses the change, naming the file.
    """
    if sampler is not None and not isinstance(sampler, SamplerChange):
        raise TypeError(f"sampler must be a SamplerChange, got {type(sampler).__name__} (not key=value strings)")
    if calibration is not None and not isinstance(calibration, CalibrationConfig):
        raise TypeError(f"calibration must be a CalibrationConfig, got {type(calibration).__name__}")
    payload = load_checkpoint(path)
    try:
        arch = architecture(payload["architecture"])
        config = load_config(arch.config, payload["config"]["model"])
    except DedError as error:
        raise DedError(f"{path}: {error}") from None
    if calibration is not None:
        if "calibration" not in {f.name for f in fields(arch.config)}:
            raise DedError(f"{path}: this {payload.get('model', arch.name)} model has no calibration; only sampling "
                           "settings of a trained model may change (a SamplerChange).")
        config = replace(config, calibration=calibration)
    if resolve_overlaps is not None or resolve_modes is not None:
        if "joint" not in {f.name for f in fields(arch.config)}:
            raise DedError(f"{path}: this {payload.get('model', arch.name)} model cannot resolve its overlaps; "
                           "that is a setting of the DED family (ded, ded-ahead, ded-joint).")
        changes = {"resolve_overlaps": resolve_overlaps} if resolve_overlaps is not None else {}
        if resolve_modes is not None:  # which futures to resolve: the switch on, unless said off
            changes = {"resolve_overlaps": True} | changes | {"resolve_modes": resolve_modes}
        try:
            config = replace(config, joint=replace(config.joint, **changes))
        except ValueError as error:
            raise DedError(f"{path}: {error}.") from None
    try:
        model = build(arch.name, config)
    except ValueError as error:
        raise DedError(f"{path}: {error}.") from None
    if sampler is not None:
        if model.diffusion_settings() is None:
            raise DedError(f"{path}: this {model.name} model has no diffusion sampler; drop --samples/--steps.")
        try:
            model.set_sampler(sampler)
        except ValueError as error:
            raise DedError(f"{path}: {error}.") from None
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError:
        raise DedError(mismatch_message(path, model, payload["state_dict"])) from None
    model.eval()
    return model, payload
