"""V-LSTM: an LSTM encoder (64) - decoder (128) over the agent's own history, Gaussian output (DESIGN, Baselines).

No neighbours. One mode. The decoder's means are residuals around constant velocity from the last
step (the same prior DED's decoder uses without an endpoint), so that a short CPU budget trains a
correction to CV rather than motion from scratch: stated here and in every result's model details.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from ded.data.batch import Batch
from ded.models.base import LossTerms, Prediction, scatter_modes
from ded.models.baselines.lstm_gaussian import LSTMBaselineConfig, LSTMGaussianBaseline
from ded.models.features import scaled_features
from ded.models.recurrent import LSTM
from ded.units import FUTURE_POINTS


@dataclass
class VLSTMConfig(LSTMBaselineConfig):
    """Sizes follow CS-LSTM's V-LSTM: encoder 64, decoder 128."""


class VanillaLSTM(LSTMGaussianBaseline):
    """Encode the 16-point history with an LSTM, decode 25 Gaussians with another.

    Args:
        config: sizes and output scales.
    """

    name = "vlstm"
    most_likely = "one mode"

    def __init__(self, config: VLSTMConfig) -> None:
        super().__init__(config)
        self.decoder = LSTM(config.encoder_hidden, config.decoder_hidden, batch_first=True)
        self._init_output()

    def decode(self, history: Tensor, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """history (A, 16, 2), valid (A, 16) -> mu (A, 25, 2) m, sigma (A, 25, 2) m, rho (A, 25)."""
        encoding = self.encode_history(scaled_features(history, valid, tuple(self.config.feature_scales)))
        decoded, _ = self.decoder(encoding[:, None].expand(-1, FUTURE_POINTS, -1))  # (A, 25, 128)
        return self.head(decoded, history, valid)

    def forward(self, batch: Batch, select: Tensor | None = None, noise_seed: int | None = None) -> Prediction:
        select = batch.agent_valid if select is None else select & batch.agent_valid
        mu, sigma, rho = self.decode(batch.history[select], batch.history_valid[select])
        return scatter_modes(select, mu[:, None], sigma[:, None], rho[:, None], mu.new_ones(len(mu), 1))

    def loss(self, batch: Batch, partition: str = "train") -> LossTerms:
        """Exact Gaussian NLL of the 25 future points of the targets (MSE during the warm-up)."""
        mask = batch.target_mask(partition)
        future = batch.future[mask]
        if len(future) == 0:
            zero = batch.future.new_zeros((), requires_grad=True)
            return LossTerms(zero, {"nll": zero.detach()}, 0)
        mu, sigma, rho = self.decode(batch.history[mask], batch.history_valid[mask])
        total, nll = self.trajectory_loss(mu, sigma, rho, future)
        return LossTerms(total, {"nll": nll.detach()}, int(mask.sum()))

    def describe(self) -> dict:
        return {"model": "vlstm", "k": 1, "sampler": None,
                "most_likely": "the single mode (one Gaussian per step)",
                "prior": "constant velocity from the last step; the decoder predicts the residual"}
