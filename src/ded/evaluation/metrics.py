"""Trajectory metrics of PROTOCOL section 4: pooled RMSE at 1..5 s, ADE/FDE, minADE/minFDE@K, MR@2m, NLL,
and the coverage of the most likely mode's 95 % ellipse at 1..5 s (calibrated Gaussians give 0.95).

All inputs are the already-flattened scored targets (T of them), in metres relative to each
agent's anchor position. The most likely mode is ``argmax(probs)`` (first maximum on ties, as
``Prediction.most_likely_index``), chosen without the ground truth. Every state is a sum (or a max
for ``k``), so the metric is exact across DDP processes and under ``merge_state``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from ded.models.gaussian import bivariate_normal_log_prob
from ded.units import FUTURE_POINTS, HORIZON_STEPS

HORIZON_INDEX = tuple(step - 1 for step in HORIZON_STEPS)  # 0-based: (4, 9, 14, 19, 24)
MISS_THRESHOLD_M = 2.0  # MR@2m: best-of-K FDE above this is a miss
COVERAGE_LEVEL = 0.95
# chi2 quantile with 2 degrees of freedom: P(d^2 <= c) = 1 - exp(-c / 2), so c = -2 ln(1 - level) = 5.991
CHI2_2DOF_95 = -2.0 * math.log(1.0 - COVERAGE_LEVEL)


def _check_shapes(trajectories: Tensor, probs: Tensor, future: Tensor) -> None:
    """Raise ValueError unless trajectories (T, K, 25, 2), probs (T, K), future (T, 25, 2) agree."""
    if trajectories.ndim != 4 or trajectories.shape[2:] != (FUTURE_POINTS, 2):
        raise ValueError(
            f"trajectories must be (T, K, {FUTURE_POINTS}, 2), got {tuple(trajectories.shape)}"
        )
    t, k = trajectories.shape[:2]
    if k < 1:
        raise ValueError("trajectories must have at least one mode (K >= 1)")
    if probs.shape != (t, k):
        raise ValueError(f"probs must be (T, K) = {(t, k)}, got {tuple(probs.shape)}")
    if future.shape != (t, FUTURE_POINTS, 2):
        raise ValueError(
            f"future must be (T, {FUTURE_POINTS}, 2) = {(t, FUTURE_POINTS, 2)}, got {tuple(future.shape)}"
        )


def most_likely_trajectory(trajectories: Tensor, probs: Tensor) -> Tensor:
    """(T, 25, 2) the mode with the largest probability of each target (no ground truth used)."""
    index = probs.argmax(dim=-1)  # (T,)
    return trajectories[torch.arange(trajectories.shape[0], device=trajectories.device), index]


def horizon_squared_errors(trajectories: Tensor, probs: Tensor, future: Tensor) -> Tensor:
    """(T, 5) float64 squared 2-D error of the most likely mode at 1, 2, 3, 4, 5 s."""
    _check_shapes(trajectories, probs, future)
    best = most_likely_trajectory(trajectories, probs).to(torch.float64)  # (T, 25, 2)
    diff = best[:, HORIZON_INDEX] - future[:, HORIZON_INDEX].to(torch.float64)  # (T, 5, 2)
    return diff.square().sum(dim=-1)  # (T, 5)


def _check_gaussians(trajectories: Tensor, sigma: Tensor, rho: Tensor) -> None:
    """Raise ValueError unless sigma (T, K, 25, 2) > 0 and rho (T, K, 25) in (-1, 1) at the scored horizons."""
    if sigma.shape != trajectories.shape:
        raise ValueError(
            f"sigma must be (T, K, 25, 2) = {tuple(trajectories.shape)}, got {tuple(sigma.shape)}"
        )
    if rho.shape != trajectories.shape[:3]:
        raise ValueError(
            f"rho must be (T, K, 25) = {tuple(trajectories.shape[:3])}, got {tuple(rho.shape)}"
        )
    idx = list(HORIZON_INDEX)
    sd, r = sigma[:, :, idx], rho[:, :, idx]
    if sd.numel() and not bool((sd > 0).all()):
        raise ValueError("sigma must be strictly positive at the scored horizons")
    if r.numel() and not bool((r.abs() < 1).all()):
        raise ValueError("rho must lie strictly inside (-1, 1) at the scored horizons")


def mixture_log_likelihood(
    trajectories: Tensor, probs: Tensor, sigma: Tensor, rho: Tensor, future: Tensor
) -> Tensor:
    """(T, 5) float64 log density of the ground truth under the K-mode bivariate Gaussian mixture at 1..5 s."""
    _check_shapes(trajectories, probs, future)
    _check_gaussians(trajectories, sigma, rho)
    idx = list(HORIZON_INDEX)
    mu = trajectories[:, :, idx].to(torch.float64)  # (T, K, 5, 2)
    sd = sigma[:, :, idx].to(torch.float64)  # (T, K, 5, 2)
    r = rho[:, :, idx].to(torch.float64)  # (T, K, 5)
    y = future[:, None, idx].to(torch.float64)  # (T, 1, 5, 2)
    log_normal = bivariate_normal_log_prob(mu, sd, r, y)  # (T, K, 5)
    log_p = probs.to(torch.float64).log()[:, :, None]  # (T, K, 1); log 0 = -inf drops a mode
    return torch.logsumexp(log_p + log_normal, dim=1)  # (T, 5)


def horizon_mahalanobis_squared(
    trajectories: Tensor, probs: Tensor, sigma: Tensor, rho: Tensor, future: Tensor
) -> Tensor:
    """(T, 5) float64 squared Mahalanobis distance of the ground truth from the most likely mode's Gaussian at 1..5 s.

    d^2 = (zx^2 - 2 rho zx zy + zy^2) / (1 - rho^2) with z = (y - mu) / sigma; the 95 % ellipse is
    d^2 <= CHI2_2DOF_95. The mode is the one of largest probability, as for RMSE (no ground truth).
    """
    _check_shapes(trajectories, probs, future)
    _check_gaussians(trajectories, sigma, rho)
    rows = torch.arange(trajectories.shape[0], device=trajectories.device)
    index = probs.argmax(dim=-1)  # (T,)
    idx = list(HORIZON_INDEX)
    mu = trajectories[rows, index][:, idx].to(torch.float64)  # (T, 5, 2)
    sd = sigma[rows, index][:, idx].to(torch.float64)  # (T, 5, 2)
    r = rho[rows, index][:, idx].to(torch.float64)  # (T, 5)
    z = (future[:, idx].to(torch.float64) - mu) / sd  # (T, 5, 2) standardised errors
    return (z[..., 0].square() - 2.0 * r * z[..., 0] * z[..., 1] + z[..., 1].square()) / (1.0 - r.square())


class TrajectoryMetrics(Metric):
    """PROTOCOL section 4 metrics over the scored targets; ``compute()`` returns the JSON fields."""

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        f64 = torch.float64
        self.add_state(
            "sq_err_sum", torch.zeros(len(HORIZON_INDEX), dtype=f64), dist_reduce_fx="sum"
        )  # (5,)
        self.add_state("ade_sum", torch.zeros((), dtype=f64), dist_reduce_fx="sum")
        self.add_state("fde_sum", torch.zeros((), dtype=f64), dist_reduce_fx="sum")
        self.add_state("min_ade_sum", torch.zeros((), dtype=f64), dist_reduce_fx="sum")
        self.add_state("min_fde_sum", torch.zeros((), dtype=f64), dist_reduce_fx="sum")
        self.add_state("miss_sum", torch.zeros((), dtype=f64), dist_reduce_fx="sum")
        self.add_state(
            "nll_sum", torch.zeros((), dtype=f64), dist_reduce_fx="sum"
        )  # sum_i mean_h -log p
        self.add_state(
            "covered_sum", torch.zeros(len(HORIZON_INDEX), dtype=f64), dist_reduce_fx="sum"
        )  # (5,) targets inside the most likely mode's 95 % ellipse
        self.add_state("n_targets", torch.zeros((), dtype=torch.int64), dist_reduce_fx="sum")
        self.add_state(
            "k_target_sum", torch.zeros((), dtype=torch.int64), dist_reduce_fx="sum"
        )  # sum_i K
        self.add_state("k_max", torch.zeros((), dtype=torch.int64), dist_reduce_fx="max")
        self.add_state("gauss_batches", torch.zeros((), dtype=torch.int64), dist_reduce_fx="sum")
        self.add_state("plain_batches", torch.zeros((), dtype=torch.int64), dist_reduce_fx="sum")

    def update(
        self,
        trajectories: Tensor,
        probs: Tensor,
        future: Tensor,
        sigma: Tensor | None = None,
        rho: Tensor | None = None,
    ) -> None:
        """Add T targets: trajectories (T, K, 25, 2), probs (T, K), future (T, 25, 2), sigma (T, K, 25, 2), rho (T, K, 25)."""
        _check_shapes(trajectories, probs, future)
        if (sigma is None) != (rho is None):
            raise ValueError("sigma and rho must be given together (or neither)")
        has_gauss = sigma is not None
        if (has_gauss and int(self.plain_batches) > 0) or (
            not has_gauss and int(self.gauss_batches) > 0
        ):
            raise ValueError(
                "a mix of batches with and without Gaussians (sigma, rho) cannot be scored"
            )
        t, k = trajectories.shape[:2]
        seen_k = int(self.k_max)
        if seen_k and t and k != seen_k:
            raise ValueError(
                f"every batch must have the same number of modes K: got {k} after {seen_k}"
            )

        sq = horizon_squared_errors(trajectories, probs, future)  # (T, 5)
        best = most_likely_trajectory(trajectories, probs).to(torch.float64)  # (T, 25, 2)
        y = future.to(torch.float64)  # (T, 25, 2)
        err = (best - y).norm(dim=-1)  # (T, 25) most likely mode
        err_k = (trajectories.to(torch.float64) - y[:, None]).norm(dim=-1)  # (T, K, 25) every mode
        min_ade = err_k.mean(dim=-1).min(dim=-1).values  # (T,)
        min_fde = err_k[:, :, -1].min(dim=-1).values  # (T,)

        self.sq_err_sum += sq.sum(dim=0)
        self.ade_sum += err.mean(dim=-1).sum()
        self.fde_sum += err[:, -1].sum()
        self.min_ade_sum += min_ade.sum()
        self.min_fde_sum += min_fde.sum()
        self.miss_sum += (min_fde > MISS_THRESHOLD_M).sum()
        self.n_targets += t
        if t:
            self.k_target_sum += t * k
            self.k_max = torch.maximum(
                self.k_max, torch.tensor(k, dtype=torch.int64, device=self.k_max.device)
            )
        if has_gauss:
            assert sigma is not None and rho is not None
            log_lik = mixture_log_likelihood(trajectories, probs, sigma, rho, future)  # (T, 5)
            self.nll_sum += -log_lik.mean(dim=-1).sum()
            d2 = horizon_mahalanobis_squared(trajectories, probs, sigma, rho, future)  # (T, 5)
            self.covered_sum += (d2 <= CHI2_2DOF_95).sum(dim=0)
            self.gauss_batches += 1
        else:
            self.plain_batches += 1

    def compute(self) -> dict[str, Any]:
        """The pooled metrics: rmse_m (5 floats), ade_m, fde_m, min_ade_m, min_fde_m, k, mr_2m, nll,
        coverage95 (5 shares at 1..5 s; None without Gaussians, like nll), n_targets."""
        if int(self.gauss_batches) > 0 and int(self.plain_batches) > 0:
            raise ValueError(
                "a mix of batches with and without Gaussians (sigma, rho) cannot be scored"
            )
        n = int(self.n_targets)
        k = int(self.k_max)
        if int(self.k_target_sum) != k * n:
            raise ValueError(
                "the batches (across processes) do not all have the same number of modes K"
            )
        if n == 0:
            nan = float("nan")
            return {
                "rmse_m": [nan] * len(HORIZON_INDEX),
                "ade_m": nan,
                "fde_m": nan,
                "min_ade_m": nan,
                "min_fde_m": nan,
                "k": k,
                "mr_2m": nan,
                "nll": None if int(self.gauss_batches) == 0 else nan,
                "coverage95": None if int(self.gauss_batches) == 0 else [nan] * len(HORIZON_INDEX),
                "n_targets": 0,
            }
        return {
            "rmse_m": [float(v) for v in (self.sq_err_sum / n).sqrt()],
            "ade_m": float(self.ade_sum) / n,
            "fde_m": float(self.fde_sum) / n,
            "min_ade_m": float(self.min_ade_sum) / n,
            "min_fde_m": float(self.min_fde_sum) / n,
            "k": k,
            "mr_2m": float(self.miss_sum) / n,
            "nll": float(self.nll_sum) / n if int(self.gauss_batches) > 0 else None,
            "coverage95": [float(v) / n for v in self.covered_sum] if int(self.gauss_batches) > 0 else None,
            "n_targets": n,
        }
