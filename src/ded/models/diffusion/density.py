"""``ed_n``: a Gaussian kernel density over each agent's M endpoint samples (DESIGN, item 2).

The kernel is ``scipy.stats.gaussian_kde``'s (Scott's rule, full covariance), batched over agents,
with a floor on the kernel's per-axis standard deviation so that near-identical samples cannot give
an infinite density.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
from torch import Tensor

DENSITY_DTYPE = torch.float64


def scott_factor(num_samples: int, dim: int) -> float:
    """Scott's bandwidth factor ``n^(-1 / (d + 4))`` (Scott 1992; scipy's default ``scotts_factor``)."""
    return num_samples ** (-1.0 / (dim + 4))


def sample_covariance(samples: Tensor) -> Tensor:
    """Unbiased (ddof = 1) covariance of samples (A, M, d) -> (A, d, d); zero when M = 1."""
    num = samples.shape[-2]
    centred = samples - samples.mean(dim=-2, keepdim=True)  # (A, M, d)
    return centred.transpose(-1, -2) @ centred / max(num - 1, 1)


def floor_covariance(covariance: Tensor, floor: Tensor, max_correlation: float) -> Tensor:
    """Raise each axis' standard deviation to at least ``floor``, keeping the correlations.

    covariance (A, d, d), floor (d,) -> (A, d, d). With ``s_i = sqrt(C_ii)`` and
    ``r_ij = C_ij / (s_i s_j)``, the result is ``s'_i s'_j r'_ij`` where ``s'_i = max(s_i, floor_i)``
    and ``r'_ij`` is ``r_ij`` clamped to ``[-max_correlation, max_correlation]`` (``r_ij = 0`` where
    an axis has zero spread). A covariance whose stds are all above the floor and whose
    correlations are within the bound comes back unchanged (up to rounding). In 2-D (the endpoint)
    the result has determinant at least ``floor_x^2 floor_y^2 (1 - max_correlation^2)`` > 0, so the
    density is finite even for M identical samples (then the kernel is ``diag(floor^2)``).
    """
    std = covariance.diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt()  # (A, d)
    outer = std[..., :, None] * std[..., None, :]  # (A, d, d)
    tiny = torch.finfo(outer.dtype).tiny
    correlation = torch.where(outer > 0, covariance / outer.clamp(min=tiny), 0.0)  # (A, d, d)
    correlation = correlation.clamp(-max_correlation, max_correlation)
    correlation.diagonal(dim1=-2, dim2=-1).fill_(1.0)
    floored_std = torch.maximum(std, floor)  # (A, d)
    return correlation * floored_std[..., :, None] * floored_std[..., None, :]


class GaussianKDE:
    """Per-agent Gaussian KDE of samples (A, M, d) with Scott's rule and a bandwidth floor.

    Where the floor is inactive (every kernel std at least ``floor`` and every correlation within
    ``max_correlation``) the density is ``scipy.stats.gaussian_kde(samples[a].T)``'s: kernel
    covariance = unbiased sample covariance * ``M^(-2 / (d + 4))``, the mean of the M kernels.
    Computed in float64; with M = 1 the data covariance is taken as zero (the floor alone remains).
    """

    def __init__(
        self,
        samples: Tensor,
        floor: float | Sequence[float] | Tensor = 0.1,
        max_correlation: float = 0.99,
    ) -> None:
        """Args:
        samples: (A, M, d) the M endpoint samples of each of A agents.
        floor: the smallest kernel standard deviation per axis, in the units of ``samples`` (a
            float for every axis or one per axis; the caller converts 0.1 m into its own space,
            e.g. ``0.1 / scale`` per axis for standardised samples). 0 disables the floor
            (then identical samples make the Cholesky factorisation raise).
        max_correlation: the largest kernel correlation magnitude kept (see ``floor_covariance``).
        """
        if samples.ndim != 3:
            raise ValueError(f"samples must be (A, M, d), got shape {tuple(samples.shape)}")
        if not 0 <= max_correlation < 1:
            raise ValueError(f"max_correlation must be in [0, 1), got {max_correlation}")
        self.dtype = samples.dtype
        self.samples = samples.detach().to(DENSITY_DTYPE)  # (A, M, d)
        num_samples, dim = self.samples.shape[-2:]
        floor_t = torch.as_tensor(floor, dtype=DENSITY_DTYPE, device=samples.device)
        self.floor = floor_t.expand(dim).clone()  # (d,)
        if bool((self.floor < 0).any()):
            raise ValueError("the bandwidth floor must be non-negative")
        self.factor = scott_factor(num_samples, dim)
        data_covariance = sample_covariance(self.samples)  # (A, d, d)
        self.covariance = floor_covariance(
            data_covariance * self.factor**2, self.floor, max_correlation
        )  # (A, d, d) kernel covariance
        self.cholesky = torch.linalg.cholesky(self.covariance)  # (A, d, d) lower
        # log of the kernel's normalising constant and of 1 / M: (A,)
        self.log_norm = (
            -0.5 * dim * math.log(2 * math.pi)
            - self.cholesky.diagonal(dim1=-2, dim2=-1).log().sum(dim=-1)
            - math.log(num_samples)
        )

    def select(self, rows: Tensor) -> GaussianKDE:
        """The densities of the agents at ``rows`` (indices or a bool mask over the A agents) alone."""
        kde = copy.copy(self)
        kde.samples, kde.covariance, kde.cholesky, kde.log_norm = (
            x[rows] for x in (self.samples, self.covariance, self.cholesky, self.log_norm))
        return kde

    @torch.no_grad()
    def log_prob(self, points: Tensor) -> Tensor:
        """Log-density of points (A, P, d) under each agent's KDE -> (A, P), in ``points``' dtype."""
        x = points.detach().to(DENSITY_DTYPE)
        diff = x[:, :, None, :] - self.samples[:, None, :, :]  # (A, P, M, d)
        num_agents, num_points, num_samples, dim = diff.shape
        # Whitened differences L^{-1} (x - x_i), solved for all points of an agent at once.
        white = torch.linalg.solve_triangular(
            self.cholesky, diff.reshape(num_agents, -1, dim).transpose(-1, -2), upper=False
        )  # (A, d, P * M)
        mahalanobis = white.square().sum(dim=-2).reshape(num_agents, num_points, num_samples)
        log_density = torch.logsumexp(-0.5 * mahalanobis, dim=-1) + self.log_norm[:, None]  # (A, P)
        return log_density.to(points.dtype)

    def nll(self, points: Tensor) -> Tensor:
        """``NLL(p | ed_n) = -log_prob``: points (A, P, d) -> (A, P)."""
        return -self.log_prob(points)

    def densest_sample(self) -> Tensor:
        """Each agent's sample of highest density (ablation variant 1's endpoint): (A, d)."""
        log_density = self.log_prob(self.samples)  # (A, M)
        index = log_density.argmax(dim=-1)  # (A,)
        best = self.samples[torch.arange(self.samples.shape[0], device=index.device), index]
        return best.to(self.dtype)
