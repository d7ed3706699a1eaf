"""Future paths that models build on: the future's time axis, constant velocity and the endpoint prior."""

from __future__ import annotations

import torch
from torch import Tensor

from ded.units import FUTURE_POINTS, HORIZON_S, STEP_DT_S


def future_times(device: torch.device, dtype: torch.dtype) -> Tensor:
    """(25,) seconds after the anchor: 0.2 .. 5.0."""
    return torch.arange(1, FUTURE_POINTS + 1, device=device, dtype=dtype) * STEP_DT_S


def constant_velocity_path(velocity: Tensor) -> Tensor:
    """(..., 2) m/s -> (..., 25, 2) m: the last velocity held for the 25 future points."""
    return velocity[..., None, :] * future_times(velocity.device, velocity.dtype)[:, None]


def constant_velocity_endpoint(velocity: Tensor) -> Tensor:
    """(..., 2) m/s -> (..., 2) m: where the last velocity held arrives at 5 s."""
    return velocity * HORIZON_S


def path_prior(velocity: Tensor, endpoint: Tensor | None) -> Tensor:
    """The path a decoder refines: constant acceleration from the current velocity to the endpoint.

    ``p(t) = v t + (e - v T) (t / T)^2`` meets p(0) = 0, p'(0) = v and p(T) = e; with no endpoint
    (ablation variant 3, the LSTM baselines) it is constant velocity, ``p(t) = v t``.
    velocity (A, 2) m/s, endpoint (A, 2) m or None -> (A, 25, 2) m.
    """
    t = future_times(velocity.device, velocity.dtype)[:, None]  # (25, 1)
    prior = velocity[:, None] * t
    if endpoint is None:
        return prior
    return prior + (endpoint - velocity * HORIZON_S)[:, None] * (t / HORIZON_S).square()
