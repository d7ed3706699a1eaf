"""Typed configuration of the DED model (DESIGN, "The DED model"); YAML presets merge over these."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ded.data.road import check_road_context_switches
from ded.models.diffusion import DiffusionConfig
from ded.models.guidance import GuidanceConfig
from ded.models.overlaps import RESOLVE_MODES

VARIANTS = {  # paper table III: (use EP, use ED)
    "full": (True, True),
    "variant1": (False, True),  # without EP: endpoint = ED's highest-density sample
    "variant2": (True, False),  # without ED: endpoint = EP's most probable candidate
    "variant3": (False, False),  # without both: TP with no endpoint token
}


@dataclass
class EndpointConfig:
    """EP: a Transformer encoder over the agent's own history, K candidate endpoints with logits."""

    d_model: int = 64
    heads: int = 4
    layers: int = 2
    feedforward: int = 128
    dropout: float = 0.0
    ce_weight: float = 0.5  # weight of the logits' cross-entropy beside the winner-takes-all L2


ATTENTIONS = ("cross", "self")
PRIORS = ("cv", "anchored", "gated")
BASES = ("none", "idm", "gbt", "gbt-scene")  # the base model whose most likely path the network refines (issue 33)


@dataclass
class DecoderConfig:
    """TP: a Transformer decoder from history, guidance and endpoint to 25 bivariate Gaussians.

    ``attention: cross`` (default): the 16 history tokens and the guidance token are encoded once per
    agent (``context_layers``); each mode's ``queries`` query tokens (each reads out 25 / queries
    future points) carry the endpoint's embedding, attend to each other within the mode and
    cross-attend to the agent's context, for all K modes as one batch. ``attention: self`` is the
    design up to format-2 checkpoints: history, guidance, endpoint and 25 query tokens in one
    self-attention stack per mode.

    ``prior`` is the path the Gaussian means are residuals around: ``anchored`` (default), a
    constant-acceleration path through the endpoint that the decoder refines; ``cv``, constant
    velocity, with the endpoint entering only as a conditioning token, so that a wrong endpoint is
    not copied into the prediction; ``gated``, constant velocity plus a learned share g_t in (0, 1)
    per future point of the anchored path's bend, ``v t + g_t (e - v T)(t / T)^2``. Chosen on val
    (docs/results.md, "TP's prior": anchored 4.71 m, gated 4.76 m, cv 4.79 m at 5 s on simulated val).
    """

    d_model: int = 64
    heads: int = 4
    layers: int = 2  # query layers (cross) or self-attention layers (self)
    feedforward: int = 128
    dropout: float = 0.0
    attention: str = "cross"  # cross | self
    prior: str = "anchored"  # cv | anchored | gated
    context_layers: int = 1  # cross: encoder layers over the 17 context tokens, once per agent
    queries: int = 1  # cross: query tokens per mode (each reads out 25 / queries points); must divide 25
    endpoint_input_scale_m: list[float] = field(default_factory=lambda: [2.0, 10.0])  # cross: of e - v T
    residual_scale_m: list[float] = field(default_factory=lambda: [0.5, 2.0])  # (x, y)
    sigma_scale_m: list[float] = field(default_factory=lambda: [0.5, 2.0])
    min_sigma_m: float = 0.05
    max_abs_rho: float = 0.95

    def __post_init__(self) -> None:
        if self.attention not in ATTENTIONS:
            raise ValueError(f"unknown decoder attention {self.attention!r}; expected one of {', '.join(ATTENTIONS)}")
        if self.prior not in PRIORS:
            raise ValueError(f"unknown decoder prior {self.prior!r}; expected one of {', '.join(PRIORS)}")
        if self.queries < 1 or 25 % self.queries:
            raise ValueError(f"decoder queries must divide the 25 future points, got {self.queries}")


@dataclass
class CalibrationConfig:
    """How the K candidates get probabilities from the ED density (and optionally EP's logits)."""

    temperature: float = 1.0  # probs = softmax(-NLL / temperature + logit_weight * log_softmax(logits))
    logit_weight: float = 0.0  # 0: the density alone, so the most likely mode is ep* = argmin NLL

    def __post_init__(self) -> None:
        if not (math.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"calibration temperature must be positive, got {self.temperature}")
        if not math.isfinite(self.logit_weight):
            raise ValueError(f"calibration logit_weight must be finite, got {self.logit_weight}")




@dataclass
class JointConfig:
    """`ded-joint`: futures that fit together (issue 33). Both parts are off by default (``ded``, ``ded-ahead``).

    ``rounds`` > 0 adds a stage after TP: every agent's decoded modes are refined by attending to its
    neighbours' most likely decoded futures (the follower reads where its leader will be), each round
    on the previous round's paths, with a residual on the means and a log-scale on the spreads whose
    projections start at zero, so that a fresh stage returns TP's output unchanged. ``scene_sampling``
    makes ED's denoiser attend across the scene's agents at each step, so that draw m of every agent
    is one joint future of the scene. ``resolve_overlaps`` moves the scene's most likely futures apart where
    their footprints meet (``ded.models.overlaps``); with ``resolve_modes`` "all", every scene sample
    (mode k of every agent) as well, in the same projection. Any one makes the model decode every agent of the scene,
    whichever are selected: an agent's prediction then depends on its scene, never on the selection.
    Neighbours: the agents of the same scene inside the window around the agent's anchor position,
    nearest first.
    """

    rounds: int = 0  # refinement rounds of the decoded futures (0: none)
    scene_sampling: bool = False  # ED's denoiser attends across the scene's agents at each step
    scene_heads: int = 2  # that attention's heads
    scene_width: int = 16  # and its query / key / value width (narrow: it runs for every draw and step)
    d_model: int = 48
    heads: int = 4
    feedforward: int = 96
    window_longitudinal_m: float = 60.0  # +- along the road: a leader up to 60 m ahead (5 s of queue)
    window_lateral_m: float = 6.0  # +- across the road: the own and the adjacent lanes
    max_neighbours: int = 8  # nearest inside the window; 0 = all
    residual_scale_m: list[float] = field(default_factory=lambda: [0.25, 1.0])  # (x, y) of the mean's residual
    gap_scale_m: list[float] = field(default_factory=lambda: [4.0, 30.0])  # (x, y) of the paths' gaps
    # at inference, the scene's most likely futures pushed apart where their footprints meet
    # (ded.models.overlaps; NGSIM's front-bumper positions); changes no weights
    resolve_overlaps: bool = False
    # which futures it resolves: "most-likely" (each agent's most likely mode, against the others' most
    # likely) or "all" (that, and each scene sample k, mode k of every agent, against the others' mode k)
    resolve_modes: str = "most-likely"
    # in training, the weight of a penalty on the decoded futures' footprints meeting their neighbours'
    # (``ded.models.overlaps.overlap_depth``: how far each meeting pair would have to move apart, m, per
    # agent and step); 0: none. Needs the joint stage (every agent of the scene decoded)
    overlap_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.resolve_modes not in RESOLVE_MODES:
            raise ValueError(f"joint.resolve_modes must be one of {', '.join(RESOLVE_MODES)}, got {self.resolve_modes!r}")
        if self.overlap_weight < 0:
            raise ValueError(f"joint.overlap_weight must be >= 0, got {self.overlap_weight}")
        if self.overlap_weight > 0 and self.rounds == 0:
            raise ValueError("joint.overlap_weight needs joint.rounds >= 1: the penalty is on the scene's decoded "
                             "futures, which only the joint stage decodes for every agent of the scene")
        if self.rounds < 0:
            raise ValueError(f"joint.rounds must be >= 0, got {self.rounds}")
        if self.d_model % self.heads:
            raise ValueError(f"joint.d_model ({self.d_model}) must be divisible by joint.heads ({self.heads})")
        if self.scene_width % self.scene_heads:
            raise ValueError(f"joint.scene_width ({self.scene_width}) must be divisible by joint.scene_heads "
                             f"({self.scene_heads})")
        if self.max_neighbours < 0:
            raise ValueError(f"joint.max_neighbours must be >= 0, got {self.max_neighbours}")

    @property
    def reads_neighbours(self) -> bool:
        """Whether the network reads other agents' outputs (the `ded-joint` stages)."""
        return self.rounds > 0 or self.scene_sampling

    @property
    def scene_wide(self) -> bool:
        """Whether an agent's prediction depends on the others' (so every agent of each scene is decoded)."""
        return self.reads_neighbours or self.resolve_overlaps


@dataclass
class RegimeConfig:
    """The training regime, counted in optimiser steps of the weights (``trained_steps``), so that it
    means the same under any budget and a fine-tune continues it instead of repeating it.

    From the first step TP is conditioned, for a share ``own_endpoint_share`` of each batch's targets,
    on its own calibrated endpoint (EP's candidates ranked by ED, computed in eval mode and detached:
    what TP receives at test time), and for the others on the true endpoint plus Gaussian noise. The
    noise starts at ``endpoint_noise_m`` and, with ``fit_noise``, follows the RMS error of the
    calibrated endpoints along each axis (a moving average), so the perturbed truth looks like what
    EP actually delivers. TP's loss is the mean squared error for ``mse_warmup_steps``, then the exact
    Gaussian NLL; only weights past the warm-up are selected as a run's best.
    """

    weight_ed: float = 1.0
    weight_ep: float = 1.0
    weight_tp: float = 1.0
    stop_gradient: list[str] = field(default_factory=list)  # heads ("ed", "ep", "tp") that do not train GE
    own_endpoint_share: float = 0.5  # share of targets conditioned on their own calibrated endpoint
    endpoint_noise_m: list[float] = field(default_factory=lambda: [0.2, 1.0])  # initial (x, y) std on the truth
    fit_noise: bool = True  # the noise follows the calibrated endpoints' RMS error
    noise_momentum: float = 0.98  # of that moving average, per optimiser step
    mse_warmup_steps: int = 200  # TP trained on the mean squared error first, then the exact NLL
    train_num_samples: int = 16  # ED samples per agent when calibrating during training
    train_sample_steps: int = 5  # DDIM steps when calibrating during training

    def __post_init__(self) -> None:
        if not 0.0 <= self.own_endpoint_share <= 1.0:
            raise ValueError(f"own_endpoint_share must be in [0, 1], got {self.own_endpoint_share}")
        if not 0.0 <= self.noise_momentum < 1.0:
            raise ValueError(f"noise_momentum must be in [0, 1), got {self.noise_momentum}")
        if self.mse_warmup_steps < 0:
            raise ValueError(f"mse_warmup_steps must be >= 0, got {self.mse_warmup_steps}")


@dataclass
class DEDConfig:
    """The whole model."""

    variant: str = "full"  # full | variant1 | variant2 | variant3 (paper table III)
    num_modes: int = 6  # K
    endpoint_representation: str = "cv_residual"  # cv_residual | absolute
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    endpoint: EndpointConfig = field(default_factory=EndpointConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    regime: RegimeConfig = field(default_factory=RegimeConfig)
    joint: JointConfig = field(default_factory=JointConfig)  # `ded-joint`: futures that fit together
    # the road ahead and behind each agent, lane by lane to 250 m (``ded.data.road``), read by GE (added
    # to its graph attention's output) and by EP (one more token): the `ded-ahead` entry; off is the paper's model
    road_context: bool = False
    # with the road context, also the context one second before the anchor (``ded.data.road``): tried on val
    road_context_last_second: bool = False
    # the base model whose most likely path the network learns the residual of: ``none`` (the paper's
    # constant velocity), ``idm`` (the whole scene rolled forward by the fitted IDM), ``gbt`` (the
    # trees) or ``gbt-scene`` (the trees reading the leader's features and, for two rounds, the leader's
    # predicted future: ``GBTConfig.leader_features``, ``scene_rounds``). The base is fitted on the train partition (its rules and spread on val) before training,
    # with its preset's settings, and travels in the checkpoint; EP's and ED's endpoints are then
    # residuals from the base's endpoint and TP's prior path is the base's path (``ded.models.ded.base``)
    base: str = "none"

    def __post_init__(self) -> None:
        if self.base not in BASES:
            raise ValueError(f"unknown base {self.base!r}; expected one of {', '.join(BASES)}")
        if self.base != "none" and self.endpoint_representation != "cv_residual":
            raise ValueError("a base model needs endpoint_representation cv_residual (the residual from the base)")
        check_road_context_switches(self.road_context, self.road_context_last_second)
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; expected one of {', '.join(VARIANTS)}")
        if self.endpoint_representation not in ("cv_residual", "absolute"):
            raise ValueError(
                f"unknown endpoint_representation {self.endpoint_representation!r}; expected cv_residual or absolute"
            )
        if self.num_modes < 1:
            raise ValueError(f"num_modes must be at least 1, got {self.num_modes}")
        if self.joint.reads_neighbours and self.variant != "full":
            raise ValueError(f"the joint stages (joint.rounds, joint.scene_sampling) are for the full DED, not {self.variant}")

    @property
    def use_ep(self) -> bool:
        return VARIANTS[self.variant][0]

    @property
    def use_ed(self) -> bool:
        return VARIANTS[self.variant][1]
