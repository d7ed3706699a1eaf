"""The bivariate Gaussian of one predicted point: its exact log density, shared by losses and metrics."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

LOG_2PI = math.log(2.0 * math.pi)


def bivariate_normal_log_prob(mu: Tensor, sigma: Tensor, rho: Tensor, y: Tensor) -> Tensor:
    """log N(y; mu, Sigma) with Sigma = [[sx^2, rho sx sy], [rho sx sy, sy^2]], exactly.

    mu, sigma, y: (..., 2) in metres (sigma > 0); rho: (...) in (-1, 1). Returns (...).
    log N = -log(2 pi) - log sx - log sy - 0.5 log(1 - rho^2) - q / 2, with
    q = (zx^2 - 2 rho zx zy + zy^2) / (1 - rho^2) and z = (y - mu) / sigma.
    """
    z = (y - mu) / sigma  # (..., 2) standardised errors
    one_minus_r2 = 1.0 - rho.square()
    quad = (z[..., 0].square() - 2.0 * rho * z[..., 0] * z[..., 1] + z[..., 1].square()) / one_minus_r2
    return -LOG_2PI - sigma.log().sum(dim=-1) - 0.5 * one_minus_r2.log() - 0.5 * quad


def gaussian_head(
    out: Tensor, prior: Tensor, residual_scale: Tensor, sigma_scale: Tensor, min_sigma_m: float, max_abs_rho: float
) -> tuple[Tensor, Tensor, Tensor]:
    """Raw outputs (..., 5) -> mu (..., 2) = prior + scaled residual, sigma (..., 2) > min_sigma_m, rho (...).

    A zero output gives the prior as the mean and sigma = sigma_scale + min_sigma_m
    (softplus(0.5413) = 1), so a freshly initialised head predicts its prior.
    """
    mu = prior + out[..., :2] * residual_scale
    sigma = F.softplus(out[..., 2:4] + 0.5413) * sigma_scale + min_sigma_m
    rho = max_abs_rho * torch.tanh(out[..., 4])
    return mu, sigma, rho
