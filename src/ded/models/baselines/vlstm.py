"""V-LSTM: an LSTM encoder (64) - decoder (128) over the agent's own history, Gaussian output (DESIGN, Baselines).

No neighbours. One mode. The decoder's means are residuals around constant velocity from the last
step (the same prior DED's decoder uses without an endpoint), so that a short CPU budget trains a
correction to CV rather than motion from scratch: stated here and in every result's model details.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ded.data.batch import Batch
from ded.models.base import LossTerms, Prediction, TrajectoryModel
from ded.models.decoder import path_prior
from ded.models.features import last_step_velocity, scaled_features
from ded.models.gaussian import bivariate_normal_log_prob, gaussian_head
from ded.units import FUTURE_POINTS


@dataclass
class VLSTMConfig:
    """Sizes follow CS-LSTM's V-LSTM: encoder 64, decoder 128."""

    embedding: int = 32
    encoder_hidden: int = 64
    decoder_hidden: int = 128
    feature_scales: list[float] = field(default_factory=lambda: [1.0, 10.0, 1.0, 10.0, 1.0, 3.0])
    residual_scale_m: list[float] = field(default_factory=lambda: [0.5, 2.0])
    sigma_scale_m: list[float] = field(default_factory=lambda: [0.5, 2.0])
    min_sigma_m: float = 0.05
    max_abs_rho: float = 0.95
    mse_warmup_epochs: int = 1


class VanillaLSTM(TrajectoryModel):
    """Encode the 16-point history with an LSTM, decode 25 Gaussians with another.

    Args:
        config: sizes and output scales.
    """

    name = "vlstm"

    def __init__(self, config: VLSTMConfig) -> None:
        super().__init__()
        self.config = config
        self.embed = nn.Sequential(nn.Linear(7, config.embedding), nn.LeakyReLU(0.1))
        self.encoder = nn.LSTM(config.embedding, config.encoder_hidden, batch_first=True)
        self.decoder = nn.LSTM(config.encoder_hidden, config.decoder_hidden, batch_first=True)
        self.out = nn.Linear(config.decoder_hidden, 5)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("residual_scale", torch.tensor(config.residual_scale_m), persistent=False)
        self.register_buffer("sigma_scale", torch.tensor(config.sigma_scale_m), persistent=False)
        self.register_buffer("epoch", torch.zeros((), dtype=torch.long))

    def set_epoch(self, epoch: int) -> str | None:
        self.epoch.fill_(epoch)
        if epoch == self.config.mse_warmup_epochs:
            return f"epoch {epoch}: loss switched from MSE warm-up to the exact Gaussian NLL"
        return None

    def decode(self, history: Tensor, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """history (A, 16, 2), valid (A, 16) -> mu (A, 25, 2) m, sigma (A, 25, 2) m, rho (A, 25)."""
        features = scaled_features(history, valid, tuple(self.config.feature_scales))  # (A, 16, 7)
        _, (encoding, _) = self.encoder(self.embed(features))  # (1, A, 64)
        steps = encoding[-1][:, None].expand(-1, FUTURE_POINTS, -1)  # (A, 25, 64)
        decoded, _ = self.decoder(steps)  # (A, 25, 128)
        prior = path_prior(last_step_velocity(history, valid), None)  # (A, 25, 2) constant velocity
        cfg = self.config
        return gaussian_head(self.out(decoded), prior, self.residual_scale, self.sigma_scale, cfg.min_sigma_m,
                             cfg.max_abs_rho)

    def forward(self, batch: Batch) -> Prediction:
        b, n = batch.agent_valid.shape
        select = batch.agent_valid
        mu, sigma, rho = self.decode(batch.history[select], batch.history_valid[select])
        out_mu = mu.new_zeros(b, n, 1, FUTURE_POINTS, 2)
        out_sigma = mu.new_ones(b, n, 1, FUTURE_POINTS, 2)
        out_rho = mu.new_zeros(b, n, 1, FUTURE_POINTS)
        out_mu[select], out_sigma[select], out_rho[select] = mu[:, None], sigma[:, None], rho[:, None]
        return Prediction(trajectories=out_mu, probs=mu.new_ones(b, n, 1), sigma=out_sigma, rho=out_rho)

    def loss(self, batch: Batch, partition: str = "train", epoch: int | None = None) -> LossTerms:
        """Exact Gaussian NLL of the 25 future points of the targets (MSE during the warm-up)."""
        epoch = int(self.epoch) if epoch is None else epoch
        mask = batch.target_mask(partition)
        future = batch.future[mask]
        if len(future) == 0:
            zero = batch.future.new_zeros((), requires_grad=True)
            return LossTerms(zero, {"nll": zero.detach()}, 0)
        mu, sigma, rho = self.decode(batch.history[mask], batch.history_valid[mask])
        nll = -bivariate_normal_log_prob(mu, sigma, rho, future).mean()
        total = F.mse_loss(mu, future) if epoch < self.config.mse_warmup_epochs else nll
        return LossTerms(total, {"nll": nll.detach()}, int(mask.sum()))

    def describe(self) -> dict:
        return {"model": "vlstm", "k": 1, "sampler": None,
                "most_likely": "the single mode (one Gaussian per step)",
                "prior": "constant velocity from the last step; the decoder predicts the residual"}
