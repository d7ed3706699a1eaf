"""The run config of every trained model, and the one path that resolves it.

A run config is a model block (the architecture's typed config, from its preset in ``ded/configs``)
and a train block (``TrainConfig``). The train block is written once per kind of data in
``ded/configs/train/NAME.yaml`` and merged under every preset, so every model trains with the same
block on the same data: ``real`` for real NGSIM, ``sim`` for ``ded simulate`` recordings (chosen
from the cache's recordings), or the one a preset names (``train_block: demo``), or ``--train-block``.

``resolve_run_config`` is the one merge: dataclass defaults <- train block <- preset <- a base
(a run's own config on resume, a checkpoint's model on init-from) <- ``key=value`` overrides (what a
user types after ``--set``), every step validated by OmegaConf against the typed schema <- a typed
``TrainBudget`` (what code sets: ``ded bench``'s budget and seed, ``ded train``'s ``--max-steps``),
applied with ``dataclasses.replace``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields, make_dataclass, replace
from typing import Any

from omegaconf import OmegaConf

from ded.config import PACKAGE_CONFIGS, load_config, load_preset
from ded.data.seeds import is_simulated
from ded.errors import DedError
from ded.models.registry import architecture

TRAIN_BLOCKS = PACKAGE_CONFIGS / "train"


@dataclass
class TrainConfig:
    """Optimisation, data sampling and stopping."""

    seed: int = 0
    batch_size: int = 8  # scenes per batch
    train_stride: int = 1  # anchor stride of the training scenes
    val_stride: int = 10  # anchor stride of the validation subset used each epoch
    val_max_scenes: int = 0  # cap on validation scenes each epoch (0: no cap)
    max_train_scenes: int = 0  # cap on training scenes per epoch, evenly spaced (0: all)
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    lr_decay_epochs: int = 0  # StepLR step (0: constant learning rate)
    lr_decay: float = 0.5
    gradient_clip: float = 1.0
    max_epochs: int = 30
    max_steps: int = 0  # > 0: stop after this many optimiser steps (or at max_epochs, whichever comes first)
    val_every_steps: int = 0  # > 0: validate every this many optimiser steps (else once per epoch)
    lr_schedule: str = "step"  # step: StepLR every lr_decay_epochs; cosine: warm-up, then cosine to the end of max_steps
    lr_warmup_steps: int = 100  # cosine: linear warm-up of the learning rate
    lr_final_ratio: float = 0.05  # cosine: final learning rate / learning_rate
    max_minutes: float = 0.0  # wall-clock budget (0: none)
    checkpoint_minutes: float = 5.0  # write the resumable lightning/last.ckpt at least this often (0: at validations only)
    patience: int = 6  # early stopping on val RMSE at 5 s
    nll_rule: bool = True  # never select a checkpoint whose val NLL is worse than CV-Kalman's on the same subset
    mirror_lateral: bool = True  # augment: flip the lateral axis of a random half of the training batches
    num_workers: int = -1  # loader worker processes; -1: ded.data.scenes.default_workers (none on a CPU run)
    threads: int = 0  # torch threads (0: torch's default)

    def __post_init__(self) -> None:
        at_least = {"batch_size": 1, "train_stride": 1, "val_stride": 1, "max_epochs": 1, "patience": 1,
                    "val_max_scenes": 0, "max_train_scenes": 0, "lr_decay_epochs": 0, "max_steps": 0,
                    "val_every_steps": 0, "lr_warmup_steps": 0, "threads": 0}
        for name, low in at_least.items():
            value = getattr(self, name)
            if value < low:
                raise ValueError(f"train.{name} must be an integer >= {low}, got {value}")
        positive = ("learning_rate", "lr_decay")
        non_negative = ("weight_decay", "gradient_clip", "max_minutes", "checkpoint_minutes", "lr_final_ratio")
        for name in (*positive, *non_negative):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0 or (name in positive and value == 0):
                kind = "a finite number > 0" if name in positive else "a finite number >= 0"
                raise ValueError(f"train.{name} must be {kind}, got {value}")
        if not 0 <= self.seed < 2**32:  # numpy's and LightGBM's seeds are unsigned 32-bit
            raise ValueError(f"train.seed must be an integer in 0 .. {2**32 - 1}, got {self.seed}")
        if self.lr_schedule not in ("step", "cosine"):
            raise ValueError(f"unknown lr_schedule {self.lr_schedule!r}; expected step or cosine")
        if self.num_workers < -1:
            raise ValueError(f"num_workers must be -1 (auto) or >= 0, got {self.num_workers}")
        if self.lr_schedule == "cosine" and self.max_steps <= 0:
            raise ValueError("lr_schedule cosine needs train.max_steps > 0 (the schedule ends there)")


@dataclass(frozen=True)
class TrainBudget:
    """What a command sets on a run's train block beside its YAML, typed: the budgets, the seed and the
    data caps; None keeps the block's value.

    Made where a command turns its arguments into settings (``ded train``'s ``--max-steps``, ``ded
    bench``'s ``--steps-per-model`` and ``--quick``) and validated there, by ``TrainConfig``'s own rules;
    ``applied_to`` replaces those fields of a resolved ``TrainConfig``.
    """

    seed: int | None = None
    max_epochs: int | None = None
    max_steps: int | None = None  # optimiser steps
    max_minutes: float | None = None  # wall clock (min)
    max_train_scenes: int | None = None  # training scenes per epoch, evenly spaced
    val_max_scenes: int | None = None  # validation scenes each validation
    val_every_steps: int | None = None  # 0: validate once per epoch
    lr_warmup_steps: int | None = None  # cosine schedule's linear warm-up (optimiser steps)

    def __post_init__(self) -> None:
        for name, value in self.changes().items():
            kinds = (int, float) if name == "max_minutes" else (int,)
            if isinstance(value, bool) or not isinstance(value, kinds):
                raise DedError(f"the training budget: train.{name} must be a number, got {value!r}.")
        try:
            TrainConfig(**self.changes())  # each value checked by the train block's own rules
        except ValueError as error:
            raise DedError(f"the training budget: {error}.") from None

    def changes(self) -> dict[str, int | float]:
        """The fields this budget sets, by ``TrainConfig`` field name."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def applied_to(self, train: TrainConfig) -> TrainConfig:
        """``train`` with this budget's fields replaced (checked again together: a cosine schedule needs steps)."""
        try:
            return replace(train, **self.changes())
        except ValueError as error:
            raise DedError(f"the training budget: {error}.") from None


@dataclass
class RunConfig:
    """Everything `ded train` needs: the model (its architecture's typed config) and how to train it."""

    model: Any = None
    train: TrainConfig = field(default_factory=TrainConfig)


@functools.cache
def run_config_schema(architecture_name: str) -> type[RunConfig]:
    """``RunConfig`` with its model block typed by the architecture's config, so that OmegaConf checks it."""
    model_config = architecture(architecture_name).config
    if model_config is None:
        raise DedError(f"{architecture_name} is not a trained model; it has no run config.")
    return make_dataclass(
        f"RunConfig_{architecture_name.replace('-', '_')}", [("model", model_config, field(default_factory=model_config))],
        bases=(RunConfig,),
    )


def train_block_names() -> list[str]:
    return sorted(path.stem for path in TRAIN_BLOCKS.glob("*.yaml"))


def default_train_block(recording_names: list[str]) -> str:
    """``sim`` for a cache whose recordings all come from `ded simulate`, else ``real``."""
    return "sim" if recording_names and all(is_simulated(name) for name in recording_names) else "real"


def _train_block(name: str) -> dict:
    path = TRAIN_BLOCKS / f"{name}.yaml"
    if not path.is_file():
        raise DedError(f"unknown train block {name!r}; the train blocks are {', '.join(train_block_names())}.")
    return {"train": OmegaConf.to_container(OmegaConf.load(path))}


def resolve_run_config(
    architecture_name: str,
    preset: str | None = None,
    train_block: str | None = None,
    recording_names: list[str] | None = None,
    base: dict | None = None,
    overrides: list[str] | None = None,
    budget: TrainBudget | None = None,
) -> RunConfig:
    """The run config of ``architecture_name``: see the module docstring for the order of the merge.

    Args:
        preset: a preset name or YAML file (default: the architecture's); None with a ``base`` that
            holds a whole run config (resume) uses no preset.
        train_block: a name in ``ded/configs/train`` (default: the preset's ``train_block``, else by data).
        recording_names: the cache's recordings, to choose the train block by data.
        base: a run config (or part of one) as plain dicts, merged over the preset.
        overrides: ``section.key=value`` strings as a user typed them (``--set model.num_modes=3``).
        budget: the typed budget, seed and data caps a command sets, applied last.
    """
    sources: list[dict | str] = []
    preset_config: dict = {}
    if preset is not None or base is None:
        preset_config = load_preset(preset or architecture(architecture_name).preset)  # ``inherits`` resolved
        named_block = preset_config.pop("train_block", None)
        train_block = train_block or named_block
    if base is None or "train" not in base:
        sources.append(_train_block(train_block or default_train_block(recording_names or [])))
    sources.append(preset_config)
    if base is not None:
        sources.append(base)
    config = load_config(run_config_schema(architecture_name), sources, overrides=overrides)
    return config if budget is None else replace(config, train=budget.applied_to(config.train))


__all__ = ["RunConfig", "TrainBudget", "TrainConfig", "default_train_block", "resolve_run_config", "run_config_schema",
           "train_block_names"]
