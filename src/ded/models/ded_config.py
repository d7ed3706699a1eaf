"""Typed configuration of the DED model (DESIGN, "The DED model"); YAML presets merge over these."""

from __future__ import annotations

from dataclasses import dataclass, field

from ded.models.diffusion import DiffusionConfig

VARIANTS = {  # paper table III: (use EP, use ED)
    "full": (True, True),
    "variant1": (False, True),  # without EP: endpoint = ED's highest-density sample
    "variant2": (True, False),  # without ED: endpoint = EP's most probable candidate
    "variant3": (False, False),  # without both: TP with no endpoint token
}


@dataclass
class GuidanceConfig:
    """GE: LSTM over each agent's history, masked graph attention over the neighbours in a window."""

    hidden: int = 64
    heads: int = 4
    window_longitudinal_m: float = 30.0  # +- along the road; .inf for the paper's full graph
    window_lateral_m: float = 8.0  # +- across the road
    max_neighbours: int = 16  # nearest neighbours inside the window; 0 = all of them
    # fixed scales of (x, y) position (m), velocity (m/s) and acceleration (m/s^2)
    feature_scales: list[float] = field(default_factory=lambda: [1.0, 10.0, 1.0, 10.0, 1.0, 3.0])
    relative_position_scale_m: list[float] = field(default_factory=lambda: [4.0, 30.0])


@dataclass
class EndpointConfig:
    """EP: a Transformer encoder over the agent's own history, K candidate endpoints with logits."""

    d_model: int = 64
    heads: int = 4
    layers: int = 2
    feedforward: int = 128
    dropout: float = 0.0
    ce_weight: float = 0.5  # weight of the logits' cross-entropy beside the winner-takes-all L2


@dataclass
class DecoderConfig:
    """TP: a Transformer over history, guidance and endpoint tokens, 25 bivariate Gaussians out."""

    d_model: int = 64
    heads: int = 4
    layers: int = 2
    feedforward: int = 128
    dropout: float = 0.0
    residual_scale_m: list[float] = field(default_factory=lambda: [0.5, 2.0])  # (x, y)
    sigma_scale_m: list[float] = field(default_factory=lambda: [0.5, 2.0])
    min_sigma_m: float = 0.05
    max_abs_rho: float = 0.95


@dataclass
class CalibrationConfig:
    """How the K candidates get probabilities from the ED density (and optionally EP's logits)."""

    temperature: float = 1.0  # probs = softmax(-NLL / temperature + logit_weight * log_softmax(logits))
    logit_weight: float = 0.0  # 0: the density alone, so the most likely mode is ep* = argmin NLL


@dataclass
class RegimeConfig:
    """The training regime: loss weights, TP conditioning, the cheaper sampler used during training."""

    weight_ed: float = 1.0
    weight_ep: float = 1.0
    weight_tp: float = 1.0
    stop_gradient: list[str] = field(default_factory=list)  # heads ("ed", "ep", "tp") that do not train GE
    endpoint_noise_m: list[float] = field(default_factory=lambda: [0.2, 1.0])  # (x, y) std on the true endpoint
    switch_epoch: int = 4  # from this epoch TP is conditioned on its own calibrated endpoints
    mse_warmup_epochs: int = 1  # TP trained on the mean squared error first, then the exact NLL
    train_num_samples: int = 16  # ED samples per agent when calibrating during training
    train_sample_steps: int = 5  # DDIM steps when calibrating during training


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

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; expected one of {', '.join(VARIANTS)}")
        if self.endpoint_representation not in ("cv_residual", "absolute"):
            raise ValueError(
                f"unknown endpoint_representation {self.endpoint_representation!r}; expected cv_residual or absolute"
            )
        if self.num_modes < 1:
            raise ValueError(f"num_modes must be at least 1, got {self.num_modes}")

    @property
    def use_ep(self) -> bool:
        return VARIANTS[self.variant][0]

    @property
    def use_ed(self) -> bool:
        return VARIANTS[self.variant][1]
