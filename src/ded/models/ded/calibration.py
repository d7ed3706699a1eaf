"""Calibration: ``ep* = argmin_k NLL(ep_k | ed_n)`` and the candidates' probabilities (DESIGN item 4)."""

from __future__ import annotations

import torch
from torch import Tensor


def calibrate(nll: Tensor, logits: Tensor | None, temperature: float, logit_weight: float) -> Tensor:
    """Probabilities of K candidates from their NLL under the agent's endpoint density.

    ``probs = softmax(-NLL / temperature + logit_weight * log_softmax(logits))``. With the default
    ``logit_weight = 0`` the most likely candidate is exactly the one with the lowest NLL (the
    paper's ``Select``); with EP logits mixed in, the most likely is the largest mixed probability.

    nll (A, K), logits (A, K) or None -> (A, K), rows summing to 1.
    """
    if temperature <= 0:
        raise ValueError(f"calibration temperature must be positive, got {temperature}")
    score = -nll / temperature
    if logits is not None and logit_weight != 0.0:
        score = score + logit_weight * torch.log_softmax(logits, dim=-1)
    # a candidate far outside every kernel has NLL = inf; keep the row a distribution
    score = torch.nan_to_num(score, nan=-1e30, neginf=-1e30)
    return torch.softmax(score, dim=-1)
