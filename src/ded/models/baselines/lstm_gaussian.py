"""What V-LSTM and CS-LSTM share: the history LSTM encoder and a Gaussian head around constant velocity."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ded.models.base import TrajectoryModel
from ded.models.features import last_step_velocity
from ded.models.gaussian import bivariate_normal_log_prob, gaussian_head
from ded.models.paths import path_prior
from ded.models.recurrent import LSTM


@dataclass
class LSTMBaselineConfig:
    """Sizes of the encoder / decoder LSTMs (CS-LSTM's: 64 / 128) and the output scales."""

    embedding: int = 32
    encoder_hidden: int = 64
    decoder_hidden: int = 128
    feature_scales: list[float] = field(default_factory=lambda: [1.0, 10.0, 1.0, 10.0, 1.0, 3.0])
    residual_scale_m: list[float] = field(default_factory=lambda: [0.5, 2.0])
    sigma_scale_m: list[float] = field(default_factory=lambda: [0.5, 2.0])
    min_sigma_m: float = 0.05
    max_abs_rho: float = 0.95
    mse_warmup_steps: int = 200  # optimiser steps of MSE before the exact Gaussian NLL


class LSTMGaussianBaseline(TrajectoryModel):
    """Embedding + LSTM encoder of the 16 history features; subclasses add their decoder, then call
    ``_init_output``. The means are residuals around constant velocity from the last step, so an
    untrained model is exactly CV; the loss is MSE during the warm-up, then the exact Gaussian NLL.

    Args:
        config: sizes and output scales.
    """

    def __init__(self, config: LSTMBaselineConfig) -> None:
        super().__init__()
        self.config = config
        self.embed = nn.Sequential(nn.Linear(7, config.embedding), nn.LeakyReLU(0.1))
        self.encoder = LSTM(config.embedding, config.encoder_hidden, batch_first=True)

    def _init_output(self) -> None:
        """The zero-initialised 5-parameter head and its scales."""
        cfg = self.config
        self.out = nn.Linear(cfg.decoder_hidden, 5)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("residual_scale", torch.tensor(cfg.residual_scale_m), persistent=False)
        self.register_buffer("sigma_scale", torch.tensor(cfg.sigma_scale_m), persistent=False)

    def final_regime(self) -> bool:
        return self.steps >= self.config.mse_warmup_steps

    def regime_change(self, step: int) -> str | None:
        if step == self.config.mse_warmup_steps and step > 0:
            return f"step {step}: loss switched from MSE warm-up to the exact Gaussian NLL"
        return None

    def encode_history(self, features: Tensor) -> Tensor:
        """features (A, 16, 7) -> (A, encoder_hidden), the encoder's last hidden state."""
        _, (encoding, _) = self.encoder(self.embed(features))
        return encoding[-1]

    def head(self, decoded: Tensor, history: Tensor, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """decoded (A, 25, decoder_hidden) -> mu (A, 25, 2) m, sigma (A, 25, 2) m, rho (A, 25)."""
        cfg = self.config
        prior = path_prior(last_step_velocity(history, valid), None)  # (A, 25, 2) constant velocity
        return gaussian_head(self.out(decoded), prior, self.residual_scale, self.sigma_scale, cfg.min_sigma_m,
                             cfg.max_abs_rho)

    def trajectory_loss(
        self, mu: Tensor, sigma: Tensor, rho: Tensor, future: Tensor
    ) -> tuple[Tensor, Tensor]:
        """(the loss to optimise, the exact NLL) of the true future (A, 25, 2): MSE for the first
        ``mse_warmup_steps`` optimiser steps of the weights, then the NLL."""
        nll = -bivariate_normal_log_prob(mu, sigma, rho, future).mean()
        return (nll if self.final_regime() else F.mse_loss(mu, future)), nll
