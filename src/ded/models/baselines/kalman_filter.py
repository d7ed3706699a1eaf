"""Constant-velocity Kalman filter maths and its noise fitting, as pure tensor functions (DESIGN, Baselines).

Each axis is an independent filter on the state ``[position, velocity]`` with white-noise-acceleration
process noise ``q`` (m^2/s^3, the spectral density of the acceleration) and measurement noise ``r``
(m^2). ``filter_history`` runs over the history points (invalid points are predicted through without an
update), starting at the first valid point with position variance ``r`` and a broad zero-mean velocity
prior; ``predictive_gaussian`` propagates the state to future horizons and gives the Gaussian of the
*measured* position there (filter covariance plus ``r``).

Fitting (``fit_axis``) uses the fact that, for targets (full history), the filter's gains do not
depend on the data: the predicted mean at each horizon is a fixed linear combination ``a_h(q, r)``
of the 16 history positions, and its variance ``S_h(q, r)`` is the same for every target. The mean
Gaussian NLL of the true future at the horizons is therefore exact from the moments of the targets'
(history, future) positions (``axis_moments``), so a fine log-spaced grid plus a zoomed local grid
costs milliseconds per candidate whatever the number of targets. The weights come from the same
``filter_history`` the model's forward pass runs (on the 16 unit histories).

The model that uses these (``CVKalman``, the ``cv-kalman`` baseline) is in ``cv_kalman``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from ded.units import HISTORY_POINTS, STEP_DT_S

FILTER_DTYPE = torch.float64  # the covariance update P11 - P01^2 / S cancels badly in float32
DEFAULT_VELOCITY_PRIOR_VAR_M2_S2 = 100.0**2  # (100 m/s)^2: broad next to highway speeds

# Fitting grid (log-spaced, both axes), then a local refinement inside the same bounds.
Q_GRID_BOUNDS_M2_S3 = (1e-5, 1e2)
R_GRID_BOUNDS_M2 = (1e-6, 1e1)
GRID_POINTS_PER_DECADE = 8


class FilterState(NamedTuple):
    """Per-axis filter state; every field has the same (broadcast) shape ``S``."""

    position_m: Tensor  # (S,) m
    velocity_m_s: Tensor  # (S,) m/s
    var_pp_m2: Tensor  # (S,) position variance, m^2
    cov_pv_m2_s: Tensor  # (S,) position-velocity covariance, m^2/s
    var_vv_m2_s2: Tensor  # (S,) velocity variance, m^2/s^2


# --- filter maths: small pure functions, elementwise over any broadcast shape S -----------------


def initial_state(z_m: Tensor, r_m2: Tensor, velocity_prior_var_m2_s2: float) -> FilterState:
    """State at the first valid measurement: ``p = z``, var ``r``; velocity 0 with a broad prior.

    z_m (S,), r_m2 (S,) or broadcastable -> FilterState of shape S.
    """
    z_m, r_m2 = torch.broadcast_tensors(z_m, r_m2)
    zeros = torch.zeros_like(z_m)
    return FilterState(
        z_m, zeros, r_m2.clone(), zeros, torch.full_like(z_m, velocity_prior_var_m2_s2)
    )


def predict_state(state: FilterState, q_m2_s3: Tensor, dt_s: float | Tensor) -> FilterState:
    """Propagate ``dt_s`` ahead under white-noise acceleration (exact discretisation).

    F = [[1, dt], [0, 1]], Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]. q_m2_s3 broadcastable to S;
    dt_s a float or a tensor broadcastable to S (several horizons at once).
    """
    p, v, pp, pv, vv = state
    position_m = p + dt_s * v
    return FilterState(
        position_m=position_m,
        velocity_m_s=torch.broadcast_to(v, position_m.shape),
        var_pp_m2=pp + 2.0 * dt_s * pv + dt_s**2 * vv + q_m2_s3 * dt_s**3 / 3.0,
        cov_pv_m2_s=pv + dt_s * vv + q_m2_s3 * dt_s**2 / 2.0,
        var_vv_m2_s2=vv + q_m2_s3 * dt_s,
    )


def update_state(state: FilterState, z_m: Tensor, r_m2: Tensor) -> FilterState:
    """Kalman update with a position measurement ``z_m`` (S,) of variance ``r_m2`` (H = [1, 0])."""
    p, v, pp, pv, vv = state
    innovation_var_m2 = pp + r_m2  # (S,)
    innovation_m = z_m - p  # (S,)
    gain_p = pp / innovation_var_m2  # (S,) dimensionless
    gain_v = pv / innovation_var_m2  # (S,) 1/s
    keep = r_m2 / innovation_var_m2  # (S,) = 1 - gain_p
    return FilterState(
        position_m=p + gain_p * innovation_m,
        velocity_m_s=v + gain_v * innovation_m,
        var_pp_m2=pp * keep,
        cov_pv_m2_s=pv * keep,
        var_vv_m2_s2=(vv - pv * gain_v).clamp_min(0.0),
    )


def _where(mask: Tensor, a: FilterState, b: FilterState) -> FilterState:
    return FilterState(*(torch.where(mask, x, y) for x, y in zip(a, b, strict=True)))


def filter_history(
    history_m: Tensor,
    history_valid: Tensor,
    q_m2_s3: Tensor,
    r_m2: Tensor,
    velocity_prior_var_m2_s2: float = DEFAULT_VELOCITY_PRIOR_VAR_M2_S2,
    dt_s: float = STEP_DT_S,
) -> FilterState:
    """Filter one axis over the history; the state at the last history point (the anchor).

    history_m (S, T) positions, m (values at invalid points are ignored, NaN included);
    history_valid (S, T) bool; q_m2_s3, r_m2 broadcastable to S. Returns a FilterState of shape S.
    An agent without any valid point gets the initial state at position 0.
    """
    history_valid = history_valid.expand_as(history_m)
    history_m = torch.where(history_valid, history_m, torch.zeros_like(history_m))
    batch_shape = history_m.shape[:-1]
    q_m2_s3 = torch.as_tensor(q_m2_s3, dtype=history_m.dtype, device=history_m.device).expand(
        batch_shape
    )
    r_m2 = torch.as_tensor(r_m2, dtype=history_m.dtype, device=history_m.device).expand(batch_shape)

    state = initial_state(
        torch.zeros(batch_shape, dtype=history_m.dtype, device=history_m.device),
        r_m2,
        velocity_prior_var_m2_s2,
    )
    started = torch.zeros(batch_shape, dtype=torch.bool, device=history_m.device)  # (S,)
    for k in range(history_m.shape[-1]):
        z_m, valid = history_m[..., k], history_valid[..., k]  # (S,), (S,)
        if k > 0:
            state = _where(started, predict_state(state, q_m2_s3, dt_s), state)
        fresh = initial_state(z_m, r_m2, velocity_prior_var_m2_s2)
        updated = update_state(state, z_m, r_m2)
        state = _where(valid & ~started, fresh, _where(valid & started, updated, state))
        started = started | valid
    return state


def predictive_gaussian(
    state: FilterState, q_m2_s3: Tensor, r_m2: Tensor, horizons_s: Tensor
) -> tuple[Tensor, Tensor]:
    """Mean and variance of the measured position at ``horizons_s`` (H,) after the anchor.

    state of shape S; q_m2_s3, r_m2 broadcastable to S -> mean_m (S, H), var_m2 (S, H).
    """
    q_m2_s3 = torch.as_tensor(q_m2_s3, dtype=horizons_s.dtype, device=horizons_s.device)[..., None]
    r_m2 = torch.as_tensor(r_m2, dtype=horizons_s.dtype, device=horizons_s.device)[..., None]
    ahead = predict_state(FilterState(*(x[..., None] for x in state)), q_m2_s3, horizons_s)
    return ahead.position_m, ahead.var_pp_m2 + r_m2


def gaussian_nll(error_sq_m2: Tensor, var_m2: Tensor) -> Tensor:
    """Elementwise 1-D Gaussian NLL of a squared error (nats): 0.5 log(2 pi var) + e^2 / (2 var)."""
    return 0.5 * torch.log(2.0 * math.pi * var_m2) + 0.5 * error_sq_m2 / var_m2


# --- fitting from moments -------------------------------------------------------------------------


class AxisMoments(NamedTuple):
    """Second moments of one axis over the fitting targets (float64)."""

    zz_m2: Tensor  # (16, 16) mean of z z^T, history positions
    zy_m2: Tensor  # (16, H) mean of z y_h, history x future at the horizons
    yy_m2: Tensor  # (H,) mean of y_h^2


def _linear_predictor(
    q_m2_s3: Tensor, r_m2: Tensor, velocity_prior_var_m2_s2: float, horizons_s: Tensor
) -> tuple[Tensor, Tensor]:
    """For a full history: weights a (G, 16, H) with mean_h = sum_j a[:, j, h] z_j, and var (G, H).

    q_m2_s3, r_m2 (G,). Runs the filter on the 16 unit histories (the filter is linear in z).
    """
    g = q_m2_s3.shape[0]
    unit = torch.eye(HISTORY_POINTS, dtype=FILTER_DTYPE).expand(
        g, HISTORY_POINTS, HISTORY_POINTS
    )  # (G, 16 basis, 16 t)
    valid = torch.ones_like(unit, dtype=torch.bool)
    state = filter_history(
        unit, valid, q_m2_s3[:, None], r_m2[:, None], velocity_prior_var_m2_s2
    )  # (G, 16)
    mean_weights, var_m2 = predictive_gaussian(
        state, q_m2_s3[:, None], r_m2[:, None], horizons_s
    )  # (G, 16, H)
    return mean_weights, var_m2[:, 0]  # the variance does not depend on the data


def _moment_nll(moments: AxisMoments, mean_weights: Tensor, var_m2: Tensor) -> Tensor:
    """Mean NLL over targets and horizons, (G,), from the weights (G, 16, H) and variances (G, H)."""
    zz, zy, yy = moments
    mse_m2 = (
        torch.einsum("gjh,jk,gkh->gh", mean_weights, zz, mean_weights)
        - 2.0 * torch.einsum("gjh,jh->gh", mean_weights, zy)
        + yy
    ).clamp_min(0.0)  # (G, H) mean squared error of the mean prediction
    return gaussian_nll(mse_m2, var_m2).mean(dim=-1)


def axis_moments(history_m: Tensor, future_m: Tensor) -> AxisMoments:
    """The second moments of one axis over the targets: history_m (T, 16), future_m (T, H), float64."""
    n = history_m.shape[0]
    return AxisMoments(
        history_m.T @ history_m / n, history_m.T @ future_m / n, (future_m**2).mean(dim=0)
    )


def _log_grid(bounds: tuple[float, float]) -> Tensor:
    lo, hi = math.log10(bounds[0]), math.log10(bounds[1])
    return torch.logspace(lo, hi, round((hi - lo) * GRID_POINTS_PER_DECADE) + 1, dtype=FILTER_DTYPE)


def on_search_bound(q_m2_s3: float, r_m2: float, axis: str) -> list[str]:
    """Names of the parameters of ``axis`` that sit on a bound of the fitting search."""
    names = []
    for value, (lo, hi), label in (
        (q_m2_s3, Q_GRID_BOUNDS_M2_S3, f"q_{axis}_m2_s3"),
        (r_m2, R_GRID_BOUNDS_M2, f"r_{axis}_m2"),
    ):
        if value <= lo * (1 + 1e-6):
            names.append(f"{label} (lower)")
        elif value >= hi * (1 - 1e-6):
            names.append(f"{label} (upper)")
    return names


def fit_axis(
    moments: AxisMoments,
    velocity_prior_var_m2_s2: float,
    horizons_s: Tensor,
    refine_rounds: int = 4,
    refine_points: int = 9,
) -> tuple[float, float, float]:
    """(log10 q, log10 r, mean NLL) minimising the axis's NLL: global log grid, then zoomed local grids."""

    def evaluate(log_q: Tensor, log_r: Tensor) -> Tensor:  # (G,), (G,) log10 -> NLL (G,)
        weights, var_m2 = _linear_predictor(
            10**log_q, 10**log_r, velocity_prior_var_m2_s2, horizons_s
        )
        nll = _moment_nll(moments, weights, var_m2)
        return torch.where(torch.isfinite(nll), nll, torch.full_like(nll, float("inf")))

    q_lo, q_hi = (math.log10(b) for b in Q_GRID_BOUNDS_M2_S3)
    r_lo, r_hi = (math.log10(b) for b in R_GRID_BOUNDS_M2)
    q_axis, r_axis = _log_grid(Q_GRID_BOUNDS_M2_S3).log10(), _log_grid(R_GRID_BOUNDS_M2).log10()
    log_q, log_r = (g.reshape(-1) for g in torch.meshgrid(q_axis, r_axis, indexing="ij"))  # (G,)
    nll = evaluate(log_q, log_r)
    best = int(torch.argmin(nll))
    centre_q, centre_r, best_nll = float(log_q[best]), float(log_r[best]), float(nll[best])
    span = 1.0 / GRID_POINTS_PER_DECADE  # +- one global grid spacing, log10
    offsets = torch.linspace(-1.0, 1.0, refine_points, dtype=FILTER_DTYPE)  # (P,)
    for _ in range(refine_rounds):
        local_q = (centre_q + span * offsets).clamp(q_lo, q_hi)
        local_r = (centre_r + span * offsets).clamp(r_lo, r_hi)
        log_q, log_r = (
            g.reshape(-1) for g in torch.meshgrid(local_q, local_r, indexing="ij")
        )  # (P*P,)
        nll = evaluate(log_q, log_r)
        best = int(torch.argmin(nll))
        if float(nll[best]) <= best_nll:  # the centre is on the grid, so this never gets worse
            centre_q, centre_r, best_nll = float(log_q[best]), float(log_r[best]), float(nll[best])
        span *= 2.0 / (refine_points - 1)
    return centre_q, centre_r, best_nll

