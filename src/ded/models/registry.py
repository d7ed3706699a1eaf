"""Every model by name: one line each. The command line's ``--model`` choices, the bench's Table I
and the contract test are all read from here, so adding a trained baseline means its model file,
its preset (``ded/configs/NAME-cpu.yaml``) and one line below."""

from __future__ import annotations

from dataclasses import dataclass, fields

from ded.errors import DedError
from ded.models.base import TrajectoryModel
from ded.models.baselines.cslstm import ConvSocialLSTM, CSLSTMConfig
from ded.models.baselines.cv import ConstantVelocity
from ded.models.baselines.cv_kalman import CVKalman
from ded.models.baselines.gbt import GBTConfig, GradientBoostedTrees
from ded.models.baselines.mid import MIDConfig, MIDStyle
from ded.models.baselines.pecnet import PECNetConfig, PECNetStyle
from ded.models.baselines.vlstm import VanillaLSTM, VLSTMConfig
from ded.models.ded.config import DEDConfig
from ded.models.ded.model import DED


@dataclass(frozen=True)
class Architecture:
    """How to build one model.

    ``config`` is the typed model config of a trained model (None: an untrained baseline, built from
    the cache's train partition by ``ded.evaluation.untrained.build_untrained``); ``preset`` its default YAML in ``ded/configs``.
    """

    name: str
    label: str  # as printed in tables
    model: type[TrajectoryModel]
    config: type | None = None
    preset: str | None = None
    fits_on_train: bool = False  # an untrained baseline whose parameters are fitted on train (cv-kalman)

    @property
    def trained(self) -> bool:
        return self.config is not None

    @property
    def samples(self) -> bool:
        """Whether the model draws its futures through the shared diffusion sampler (its typed config has
        a ``diffusion`` block): such a model is scored with DDIM and, on a subsample, with DDPM."""
        return self.config is not None and any(f.name == "diffusion" for f in fields(self.config))


ARCHITECTURES: dict[str, Architecture] = {a.name: a for a in (
    Architecture("cv", "CV", ConstantVelocity),
    Architecture("cv-kalman", "CV-Kalman", CVKalman, fits_on_train=True),
    Architecture("vlstm", "V-LSTM", VanillaLSTM, VLSTMConfig, "vlstm-cpu"),
    Architecture("cslstm", "CS-LSTM", ConvSocialLSTM, CSLSTMConfig, "cslstm-cpu"),
    Architecture("cslstm-m", "CS-LSTM(M)", ConvSocialLSTM, CSLSTMConfig, "cslstm-m-cpu"),
    Architecture("cslstm-ahead", "CS-LSTM + road ahead", ConvSocialLSTM, CSLSTMConfig, "cslstm-ahead-cpu"),
    Architecture("pecnet", "PECNet-style", PECNetStyle, PECNetConfig, "pecnet-cpu"),
    Architecture("mid", "MID-style", MIDStyle, MIDConfig, "mid-cpu"),
    Architecture("gbt", "GBT (trees, ours)", GradientBoostedTrees, GBTConfig, "gbt-cpu"),
    Architecture("ded", "DED (ours)", DED, DEDConfig, "ded-cpu"),
    Architecture("ded-ahead", "DED + road ahead (ours)", DED, DEDConfig, "ded-ahead-cpu"),
)}
TRAINED = tuple(name for name, a in ARCHITECTURES.items() if a.trained)
UNTRAINED = tuple(name for name, a in ARCHITECTURES.items() if not a.trained)
SAMPLING = tuple(name for name, a in ARCHITECTURES.items() if a.samples)


def architecture(name: str) -> Architecture:
    """The architecture called ``name``; unknown names are a user error."""
    if name not in ARCHITECTURES:
        raise DedError(f"unknown model {name!r}; models are {', '.join(ARCHITECTURES)}.")
    return ARCHITECTURES[name]


def build(name: str, config) -> TrajectoryModel:
    """A trained architecture's model, freshly initialised from its typed ``config``."""
    arch = architecture(name)
    if not arch.trained:
        raise DedError(f"{name} is not trained; build it with build_untrained.")
    return arch.model(config)
