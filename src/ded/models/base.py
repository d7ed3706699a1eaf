"""The one interface every model answers: a Batch of scenes in, K modes with probabilities out."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ded.data.batch import Batch


@dataclass
class Prediction:
    """K predicted futures for every agent of every scene, relative to each agent's anchor position.

    ``sigma`` and ``rho`` are the per-step bivariate Gaussians of models that have them (None
    otherwise). The most likely mode is the one with the largest ``probs``, chosen without the
    ground truth (PROTOCOL section 4).
    """

    trajectories: Tensor  # (B, N, K, 25, 2) means, m
    probs: Tensor  # (B, N, K), sums to 1 over K
    sigma: Tensor | None = None  # (B, N, K, 25, 2) standard deviations (x, y), m
    rho: Tensor | None = None  # (B, N, K, 25) correlation in (-1, 1)

    @property
    def num_modes(self) -> int:
        return self.trajectories.shape[2]

    def most_likely_index(self) -> Tensor:
        """(B, N) int64 index of the mode with the largest probability."""
        return self.probs.argmax(dim=-1)

    def most_likely(self) -> Tensor:
        """(B, N, 25, 2) the trajectory of the most likely mode."""
        index = self.most_likely_index()[..., None, None, None].expand(
            *self.trajectories.shape[:2], 1, *self.trajectories.shape[3:]
        )
        return self.trajectories.gather(2, index).squeeze(2)

    def select(self, mask: Tensor) -> Prediction:
        """The agents where ``mask`` (B, N) is True, flattened to (T, ...)."""
        return Prediction(
            trajectories=self.trajectories[mask],
            probs=self.probs[mask],
            sigma=None if self.sigma is None else self.sigma[mask],
            rho=None if self.rho is None else self.rho[mask],
        )


def scatter_modes(agent_valid: Tensor, mu: Tensor, sigma: Tensor, rho: Tensor, probs: Tensor) -> Prediction:
    """The outputs of the A valid agents into a (B, N, ...) Prediction.

    mu, sigma (A, K, 25, 2), rho (A, K, 25), probs (A, K); padding gets zero means, unit sigma,
    zero rho and uniform probabilities.
    """
    b, n = agent_valid.shape
    k = probs.shape[-1]
    out_mu = mu.new_zeros(b, n, *mu.shape[1:])
    out_sigma = mu.new_ones(b, n, *mu.shape[1:])
    out_rho = mu.new_zeros(b, n, *rho.shape[1:])
    out_probs = mu.new_full((b, n, k), 1.0 / k)
    out_mu[agent_valid], out_sigma[agent_valid], out_rho[agent_valid] = mu, sigma, rho
    out_probs[agent_valid] = probs
    return Prediction(trajectories=out_mu, probs=out_probs, sigma=out_sigma, rho=out_rho)


@dataclass
class LossTerms:
    """A training loss: the total that is optimised, its parts (for logging) and how many targets."""

    total: Tensor
    parts: dict[str, Tensor]
    targets: int


class TrajectoryModel(nn.Module):
    """Base class of every model: ``forward(batch) -> Prediction`` for all agents of each scene."""

    name: str = "model"

    def forward(self, batch: Batch) -> Prediction:  # pragma: no cover - interface
        raise NotImplementedError

    def set_epoch(self, epoch: int) -> str | None:
        """Told at the start of every training epoch; returns a line to log when the regime changes."""
        return None

    @torch.no_grad()
    def predict(self, batch: Batch) -> Prediction:
        """Inference-mode forward pass."""
        was_training = self.training
        self.eval()
        try:
            return self(batch)
        finally:
            self.train(was_training)
