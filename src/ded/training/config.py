"""Training settings and the run config (model + training) that a YAML preset fills."""

from __future__ import annotations

from dataclasses import dataclass, field

from ded.models.ded_config import DEDConfig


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
    max_minutes: float = 0.0  # wall-clock budget (0: none)
    patience: int = 6  # early stopping on val RMSE at 5 s
    mirror_lateral: bool = True  # augment: flip the lateral axis of a random half of the training batches
    num_workers: int = 0
    threads: int = 0  # torch threads (0: torch's default)


@dataclass
class RunConfig:
    """Everything `ded train` needs: the model and how to train it."""

    model: DEDConfig = field(default_factory=DEDConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
