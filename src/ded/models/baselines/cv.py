"""Constant velocity from the last step: the `cv` row of every NGSIM table (PROTOCOL section 4)."""

from __future__ import annotations

import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.models.base import Prediction, TrajectoryModel
from ded.units import FUTURE_POINTS, STEP_DT_S


class ConstantVelocity(TrajectoryModel):
    """``v = (p(f) - p(f-2)) / 0.2 s``, extrapolated over the 25 future points; one mode, no Gaussian.

    An agent whose previous point is missing gets zero velocity (it is never a target: targets
    have the full history).
    """

    name = "cv"
    most_likely = "one mode: the last velocity held"

    def forward(self, batch: Batch, select: Tensor | None = None, noise_seed: int | None = None) -> Prediction:
        last_step = batch.history[:, :, -1] - batch.history[:, :, -2]  # (B, N, 2) m per 0.2 s
        has_previous = batch.history_valid[:, :, -2:].all(dim=-1, keepdim=True)  # (B, N, 1)
        velocity = torch.where(has_previous, last_step / STEP_DT_S, torch.zeros_like(last_step))
        t = torch.arange(1, FUTURE_POINTS + 1, dtype=velocity.dtype, device=velocity.device) * STEP_DT_S
        trajectories = velocity[:, :, None, :] * t[:, None]  # (B, N, 25, 2)
        probs = torch.ones(*trajectories.shape[:2], 1, dtype=velocity.dtype, device=velocity.device)
        return Prediction(trajectories=trajectories[:, :, None], probs=probs)
