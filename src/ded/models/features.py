"""Per-point history features: position, velocity, acceleration (PROTOCOL section 2, DESIGN GE)."""

from __future__ import annotations

import torch
from torch import Tensor

from ded.units import STEP_DT_S


def _backfill(values: Tensor, valid: Tensor) -> Tensor:
    """Copy the first valid value of each sequence into the earlier slots.

    values: (..., T, D); valid: (..., T) bool, a suffix of each sequence (tracks are contiguous
    and end at the anchor). Sequences with no valid value become zeros.
    """
    t = values.shape[-2]
    first = (t - valid.sum(dim=-1)).clamp(max=t - 1)  # (...,) index of the first valid slot
    index = torch.maximum(torch.arange(t, device=values.device), first[..., None])  # (..., T)
    filled = values.gather(-2, index[..., None].expand_as(values))
    has_any = valid.any(dim=-1)[..., None, None]
    return torch.where(has_any, filled, torch.zeros_like(filled))


def history_features(history: Tensor, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Velocity and acceleration as backward differences of the 5 Hz positions.

    The first valid value is repeated where no earlier point exists (velocity at the first point,
    acceleration at the first two). Agents with a single point get zero velocity.

    Args:
        history: (..., 16, 2) positions relative to the anchor, m.
        valid: (..., 16) bool, a suffix of each history.

    Returns:
        velocity (..., 16, 2) m/s, acceleration (..., 16, 2) m/s^2, both 0 at invalid points.
    """
    history = torch.where(valid[..., None], history, torch.zeros_like(history))
    velocity = torch.zeros_like(history)
    velocity[..., 1:, :] = (history[..., 1:, :] - history[..., :-1, :]) / STEP_DT_S
    velocity_valid = torch.zeros_like(valid)
    velocity_valid[..., 1:] = valid[..., 1:] & valid[..., :-1]
    velocity = _backfill(velocity, velocity_valid)
    acceleration = torch.zeros_like(history)
    acceleration[..., 2:, :] = (velocity[..., 2:, :] - velocity[..., 1:-1, :]) / STEP_DT_S
    acceleration_valid = torch.zeros_like(valid)
    acceleration_valid[..., 2:] = velocity_valid[..., 2:] & velocity_valid[..., 1:-1]
    acceleration = _backfill(acceleration, acceleration_valid)
    zero = torch.zeros_like(history)
    return (torch.where(valid[..., None], velocity, zero), torch.where(valid[..., None], acceleration, zero))


def scaled_features(history: Tensor, valid: Tensor, scales: tuple[float, ...]) -> Tensor:
    """(..., 16, 7): position, velocity, acceleration divided by fixed ``scales`` (6 numbers,
    (x, y) for each), plus a 0/1 validity flag."""
    velocity, acceleration = history_features(history, valid)
    scale = torch.tensor(scales, dtype=history.dtype, device=history.device)  # (6,)
    stacked = torch.cat([history, velocity, acceleration], dim=-1) / scale
    stacked = torch.where(valid[..., None], stacked, torch.zeros_like(stacked))
    return torch.cat([stacked, valid[..., None].to(history.dtype)], dim=-1)


def last_step_velocity(history: Tensor, valid: Tensor) -> Tensor:
    """(..., 2) m/s: ``(p(f) - p(f-2)) / 0.2 s``, zero when the previous point is missing (the CV rule)."""
    step = history[..., -1, :] - history[..., -2, :]
    has_previous = valid[..., -2:].all(dim=-1, keepdim=True)
    return torch.where(has_previous, step / STEP_DT_S, torch.zeros_like(step))
