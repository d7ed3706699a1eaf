"""The trainable models by name: each with its typed config, its run config and its default preset."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ded.errors import DedError
from ded.models.baselines.cslstm import ConvSocialLSTM, CSLSTMConfig
from ded.models.baselines.mid import MIDConfig, MIDStyle
from ded.models.baselines.pecnet import PECNetConfig, PECNetStyle
from ded.models.baselines.vlstm import VanillaLSTM, VLSTMConfig
from ded.models.ded import DED
from ded.models.ded_config import DEDConfig
from ded.training.config import RunConfig, TrainConfig


@dataclass
class VLSTMRunConfig:
    """`ded train --model vlstm`: the V-LSTM and how to train it."""

    model: VLSTMConfig = field(default_factory=VLSTMConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass
class CSLSTMRunConfig:
    """`ded train --model cslstm`: the CS-LSTM and how to train it."""

    model: CSLSTMConfig = field(default_factory=CSLSTMConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass
class PECNetRunConfig:
    """`ded train --model pecnet`: the PECNet-style model and how to train it."""

    model: PECNetConfig = field(default_factory=PECNetConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass
class MIDRunConfig:
    """`ded train --model mid`: the MID-style model and how to train it."""

    model: MIDConfig = field(default_factory=MIDConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass(frozen=True)
class Architecture:
    """How to build one trainable model."""

    run_config: type
    build: Any
    default_preset: str
    fits_statistics: bool  # whether the model fits data statistics on train before training


ARCHITECTURES = {
    "ded": Architecture(RunConfig, DED, "ded-cpu", True),
    "vlstm": Architecture(VLSTMRunConfig, VanillaLSTM, "vlstm-cpu", False),
    "cslstm": Architecture(CSLSTMRunConfig, ConvSocialLSTM, "cslstm-cpu", False),
    "cslstm-m": Architecture(CSLSTMRunConfig, ConvSocialLSTM, "cslstm-m-cpu", False),
    "pecnet": Architecture(PECNetRunConfig, PECNetStyle, "pecnet-cpu", True),
    "mid": Architecture(MIDRunConfig, MIDStyle, "mid-cpu", True),
}


def architecture(name: str) -> Architecture:
    """The architecture called ``name``; unknown names are a user error."""
    if name not in ARCHITECTURES:
        raise DedError(f"unknown model {name!r}; trainable models are {', '.join(ARCHITECTURES)}.")
    return ARCHITECTURES[name]


__all__ = ["ARCHITECTURES", "Architecture", "CSLSTMConfig", "CSLSTMRunConfig", "DEDConfig", "MIDConfig",
           "MIDRunConfig", "PECNetConfig", "PECNetRunConfig", "VLSTMConfig", "VLSTMRunConfig", "architecture"]
