"""A training run, resolved (``RunPlan``): what to train, with which config, from which weights, in which
folder; ``plan_run``, the one path from what a user asked for to a plan; the run's ``run.json``, written
when it starts and read to resume it."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

from ded.config import load_config, to_dict
from ded.data.cache import TrajectoryCache
from ded.errors import DedError
from ded.io import atomic_path
from ded.models.checkpoint import load_checkpoint
from ded.models.registry import TRAINED
from ded.training.config import RunConfig, TrainBudget, resolve_run_config

RUN_FILE = "run.json"  # the run's architecture and config, written when training starts (resumable before best.pt)


@dataclass(frozen=True)
class RunPlan:
    """A training run, resolved: what to train, with which config, from which weights."""

    data: Path
    out: Path
    architecture: str
    config: RunConfig
    resume: bool = False
    init_from: Path | None = None
    init_state: dict | None = None  # the weights a fine-tune starts from
    best_val_rmse_5s: float = float("inf")  # a resumed run's best so far, to beat

    @property
    def last_checkpoint(self) -> Path:
        """Lightning's resumable checkpoint of the run (``--resume`` continues from it)."""
        return self.out / "lightning" / "last.ckpt"


def plan_run(
    data: str | Path,
    out: str | Path,
    model: str | None = None,
    preset: str | None = None,
    train_block: str | None = None,
    overrides: list[str] | None = None,
    resume: bool = False,
    init_from: str | Path | None = None,
    budget: TrainBudget | None = None,
) -> RunPlan:
    """The one path from what a user asked for to a run config (`ded train`, `ded bench`, `ded demo`).

    A new run merges the train block (chosen by the cache's data, or named), the preset (default: the
    model's) and ``overrides``. ``resume`` continues ``out`` with the run's own config (or the named
    preset's, or the run's model with the named train block), plus overrides; ``init_from`` keeps
    that checkpoint's architecture and model config, and takes the training settings from the block
    and preset. ``budget`` (typed: steps, minutes, seed, caps) is applied last, in every case.
    """
    data, out = Path(data), Path(out)
    if resume and init_from is not None:
        raise DedError("--resume continues a run and --init-from starts one; give one of them.")
    recordings = TrajectoryCache.open(data).recording_names
    base, init_state, source, best = None, None, None, float("inf")
    if resume:
        if not (out / "best.pt").is_file() and (out / RUN_FILE).is_file() and (out / "lightning" / "last.ckpt").is_file():
            # killed before its first kept validation: the config it started with, nothing to beat yet
            try:
                payload = json.loads((out / RUN_FILE).read_text())
            except (OSError, json.JSONDecodeError):
                payload = None
            if not isinstance(payload, dict) or not {"architecture", "config"} <= set(payload):
                raise DedError(f"{out / RUN_FILE}: unreadable; the run cannot be resumed, start it again.")
            payload["train"] = {}
            source = out / RUN_FILE
        elif not (out / "best.pt").is_file():
            raise DedError(f"{out}: nothing to resume (no best.pt); start without --resume.")
        else:
            source = out / "best.pt"
            payload = load_checkpoint(source)
        if payload.get("upgraded_from_format"):  # Lightning's last.ckpt of such a run holds the old key names
            raise DedError(f"{out}: was written by an older ded (checkpoint format {payload['upgraded_from_format']}) "
                           f"and cannot be resumed; start a new run with --init-from {source}.")
        # the run's own config; a named preset replaces it (as for a new run), a named train block
        # replaces only its training settings
        base = None if preset else payload["config"] if train_block is None else {"model": payload["config"]["model"]}
        try:
            best = float(payload["train"]["val_rmse_m"][4])
        except (KeyError, IndexError, TypeError, ValueError):
            pass
    elif init_from is not None:
        source = Path(init_from)
        payload = load_checkpoint(source)
        base, init_state = {"model": payload["config"]["model"]}, payload["state_dict"]
    if source is not None:
        if model is not None and model != payload["architecture"]:
            raise DedError(f"{source}: holds a {payload['architecture']} model, not {model}; drop --model.")
        model = payload["architecture"]
    model = model or "ded"
    if model not in TRAINED:
        raise DedError(f"unknown trainable model {model!r}; trainable models are {', '.join(TRAINED)}.")
    config = resolve_run_config(model, preset=preset, train_block=train_block, recording_names=recordings,
                                base=base, overrides=overrides, budget=budget)
    return RunPlan(data, out, model, config, resume, Path(init_from) if init_from else None, init_state, best)


def load_init_weights(plan: RunPlan) -> RunPlan:
    """``plan`` with the weights of its ``init_from`` checkpoint, for a plan made before that checkpoint
    existed (``ded bench``'s fine-tune, planned before its pretraining ran). The checkpoint must hold
    the plan's architecture and model config: the plan is what trains, so its weights must fit it.
    Raises ``DedError`` where they do not."""
    source = plan.init_from
    payload = load_checkpoint(source)
    model_schema = type(plan.config.model)
    if payload["architecture"] != plan.architecture or load_config(model_schema, payload["config"]["model"]) != \
            plan.config.model:
        raise DedError(f"{source}: holds a {payload['architecture']} model of another config than this run's "
                       f"{plan.architecture}; it cannot start this run.")
    return replace(plan, init_state=payload["state_dict"])


def write_run_file(plan: RunPlan) -> None:
    """Write ``OUT/run.json``: the run's architecture and config (a run killed before its first
    ``best.pt`` resumes from it)."""
    plan.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(plan.out / RUN_FILE) as temporary:
        temporary.write_text(json.dumps({"architecture": plan.architecture, "config": to_dict(plan.config)},
                                        indent=2) + "\n")
