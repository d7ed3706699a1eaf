"""Every model by name: one entry each. The command line's ``--model`` choices, the bench's Table I and
its sampling comparison, and the shared tests (the contract, the keyed noise, mixed precision) are
all read from here, so adding a trained baseline means its model file, its preset
(``ded/configs/NAME-cpu.yaml``) and one entry below, its tiny model included."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from ded.config import load_config
from ded.errors import DedError
from ded.models.base import TrajectoryModel
from ded.models.baselines.cslstm import ConvSocialLSTM, CSLSTMConfig
from ded.models.baselines.cv import ConstantVelocity
from ded.models.baselines.cv_kalman import CVKalman
from ded.models.baselines.gbt import GBTConfig, GradientBoostedTrees
from ded.models.baselines.idm import IDMConfig, IDMRollout
from ded.models.baselines.mid import MIDConfig, MIDStyle
from ded.models.baselines.pecnet import PECNetConfig, PECNetStyle
from ded.models.baselines.vlstm import VanillaLSTM, VLSTMConfig
from ded.models.ded.config import DEDConfig
from ded.models.ded.model import DED


@dataclass(frozen=True)
class TinyModel:
    """The smallest model of an architecture that still exercises every part of it: what the shared tests
    build (the contract, the keyed noise, mixed precision), in seconds on a CPU."""

    config: dict  # the model block over the typed config's defaults, as in a preset
    output_layer: str | None = None  # a layer the tests draw at random (std 0.1): one that starts at zero or
    # near it would leave an untrained model's outputs at its prior alone


@dataclass(frozen=True)
class Architecture:
    """How to build one model.

    ``config`` is the typed model config of a trained model (None: an untrained baseline, built from
    the cache's train partition by ``ded.evaluation.untrained.build_untrained``); ``preset`` its default
    YAML in ``ded/configs``; ``tiny`` its smallest model, for the tests (``tiny_config``).
    """

    name: str
    label: str  # as printed in tables
    model: type[TrajectoryModel]
    config: type | None = None
    preset: str | None = None
    fits_on_train: bool = False  # an untrained baseline whose parameters are fitted on train (cv-kalman)
    draws_noise: bool = False  # predicts from random draws other than the diffusion sampler's (PECNet's latent)
    tiny: TinyModel | None = field(default=None, compare=False)  # a trained model's smallest config (None: defaults)

    @property
    def trained(self) -> bool:
        return self.config is not None

    @property
    def samples(self) -> bool:
        """Whether the model draws its futures through the shared diffusion sampler (its typed config has
        a ``diffusion`` block): such a model is scored with DDIM and, on a subsample, with DDPM."""
        return self.config is not None and any(f.name == "diffusion" for f in fields(self.config))

    @property
    def stochastic(self) -> bool:
        """Whether a prediction draws random noise (keyed per prediction by ``noise_seed``): a model that
        samples, or one that ``draws_noise``."""
        return self.samples or self.draws_noise


_CSLSTM_TINY = {"encoder_hidden": 16, "decoder_hidden": 32, "conv1": 8, "conv2": 4}  # shared by its entries
_DED_TINY = {"num_modes": 3, "guidance": {"hidden": 16, "heads": 2, "max_neighbours": 6},
             "diffusion": {"diffusion_steps": 40, "sample_steps": 4, "num_samples": 8, "hidden": 32, "depth": 1},
             "endpoint": {"d_model": 16, "heads": 2, "layers": 1, "feedforward": 32},
             "decoder": {"d_model": 16, "heads": 2, "layers": 1, "feedforward": 32}}
ARCHITECTURES: dict[str, Architecture] = {a.name: a for a in (
    Architecture("cv", "CV", ConstantVelocity),
    Architecture("cv-kalman", "CV-Kalman", CVKalman, fits_on_train=True),
    Architecture("vlstm", "V-LSTM", VanillaLSTM, VLSTMConfig, "vlstm-cpu",
                 tiny=TinyModel({"encoder_hidden": 16, "decoder_hidden": 32}, "out")),
    Architecture("cslstm", "CS-LSTM", ConvSocialLSTM, CSLSTMConfig, "cslstm-cpu", tiny=TinyModel(_CSLSTM_TINY, "out")),
    Architecture("cslstm-m", "CS-LSTM(M)", ConvSocialLSTM, CSLSTMConfig, "cslstm-m-cpu",
                 tiny=TinyModel({**_CSLSTM_TINY, "manoeuvres": True}, "out")),
    Architecture("cslstm-ahead", "CS-LSTM + road ahead", ConvSocialLSTM, CSLSTMConfig, "cslstm-ahead-cpu",
                 tiny=TinyModel({**_CSLSTM_TINY, "road_context": True}, "out")),
    Architecture("pecnet", "PECNet-style", PECNetStyle, PECNetConfig, "pecnet-cpu", draws_noise=True,
                 tiny=TinyModel({"num_modes": 3, "past_hidden": [32, 16], "decoder_hidden": [32],
                                 "predictor_hidden": [32], "latent_hidden": [32], "pooling_dim": 16,
                                 "pooling_rounds": 1}, "predictor.2")),
    Architecture("mid", "MID-style", MIDStyle, MIDConfig, "mid-cpu",
                 tiny=TinyModel({"guidance": {"hidden": 16, "heads": 2, "max_neighbours": 6},
                                 "diffusion": {"diffusion_steps": 40, "sample_steps": 4, "num_samples": 8},
                                 "denoiser": {"d_model": 16, "heads": 2, "layers": 1, "feedforward": 32}},
                                "diffusion.denoiser.out")),
    Architecture("gbt", "GBT (trees, ours)", GradientBoostedTrees, GBTConfig, "gbt-cpu",
                 tiny=TinyModel({"num_iterations": 20, "min_data_in_leaf": 5, "num_leaves": 7,
                                 "early_stopping_rounds": 5})),
    Architecture("idm", "IDM rollout (fitted, ours)", IDMRollout, IDMConfig, "idm-cpu",
                 tiny=TinyModel({"max_fit_rows": 5_000, "min_class_rows": 500, "front_rules": ["hold", "free"],
                                 "speed_windows": [2], "shrinks": [0.0, 1.0],
                                 "rollout_fit_scenes": 8})),
    Architecture("ded", "DED (ours)", DED, DEDConfig, "ded-cpu", tiny=TinyModel(_DED_TINY)),
    Architecture("ded-ahead", "DED + road ahead (ours)", DED, DEDConfig, "ded-ahead-cpu",
                 tiny=TinyModel({**_DED_TINY, "road_context": True})),
    # ded-ahead whose futures fit together: the neighbours' decoded futures refine each agent's, one
    # draw of ED is one future of the scene (issue 33); its refinement drawn at random in the tests
    Architecture("ded-joint", "DED + road ahead, joint (ours)", DED, DEDConfig, "ded-joint-cpu",
                 tiny=TinyModel({**_DED_TINY, "road_context": True,
                                 "joint": {"rounds": 1, "scene_sampling": True, "d_model": 16, "heads": 2,
                                           "feedforward": 32, "max_neighbours": 4}}, "joint.rounds.0.out")),
)}
TRAINED = tuple(name for name, a in ARCHITECTURES.items() if a.trained)
UNTRAINED = tuple(name for name, a in ARCHITECTURES.items() if not a.trained)
SAMPLING = tuple(name for name, a in ARCHITECTURES.items() if a.samples)
STOCHASTIC = tuple(name for name, a in ARCHITECTURES.items() if a.stochastic)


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


def tiny_config(name: str):
    """A trained architecture's tiny model config, typed (its ``TinyModel.config`` over the config's
    defaults; the defaults alone where it has none)."""
    arch = architecture(name)
    if not arch.trained:
        raise DedError(f"{name} is not trained; it has no model config.")
    return load_config(arch.config, arch.tiny.config if arch.tiny is not None else None)
