"""Noise schedules of the endpoint diffusion (DESIGN, The DED model, item 2; paper section III-B).

Index convention: a diffusion index ``k`` runs over ``0 .. steps - 1`` (as in improved DDPM and
diffusers); index ``k`` is the paper's step ``k + 1``, so ``alpha_bars[k] = prod_{j <= k} alphas[j]``
is the weight after ``k + 1`` forward steps and ``alpha_bars_prev[0] = 1`` stands for the clean
endpoint ``Y_0``. The paper's "alpha decreases gradually and uniformly" is the linear schedule.

All tensors are float64: the products ``alpha_bar`` reach 1e-5 and below, and the samplers read the
coefficients as Python floats, so nothing is rounded to float32 before it meets the data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields

import torch
from torch import Tensor

SCHEDULE_DTYPE = torch.float64
LINEAR_REFERENCE_STEPS = 1000  # Ho et al.'s beta range (1e-4 .. 0.02) was chosen for 1000 steps


def linear_betas(steps: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> Tensor:
    """Linear betas of DDPM (Ho et al. 2020), rescaled to ``steps`` as improved DDPM does.

    Ho et al. space betas linearly from 1e-4 to 0.02 over 1000 steps. Like Nichol & Dhariwal (2021,
    ``get_named_beta_schedule``) both ends are multiplied by ``1000 / steps`` so that the total noise
    stays about the same whatever the step count: with ``steps = 100`` betas run from 1e-3 to 0.2
    and ``alpha_bar`` ends near 3e-5, i.e. ``e_K`` is pure noise. Returns (steps,) float64.
    """
    _check_steps(steps)
    scale = LINEAR_REFERENCE_STEPS / steps
    return torch.linspace(scale * beta_start, scale * beta_end, steps, dtype=SCHEDULE_DTYPE)


def cosine_betas(steps: int, s: float = 0.008, max_beta: float = 0.999) -> Tensor:
    """Cosine schedule of improved DDPM (Nichol & Dhariwal 2021, eq. 17), betas clipped at max_beta.

    ``alpha_bar(t) = cos(((t / T + s) / (1 + s)) * pi / 2)^2`` and
    ``beta_k = min(1 - alpha_bar(k + 1) / alpha_bar(k), max_beta)``. Returns (steps,) float64.
    """
    _check_steps(steps)
    t = torch.arange(steps + 1, dtype=SCHEDULE_DTYPE) / steps  # (steps + 1,)
    alpha_bar = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    betas = 1 - alpha_bar[1:] / alpha_bar[:-1]
    return betas.clamp(max=max_beta)


SCHEDULES: dict[str, Callable[[int], Tensor]] = {"linear": linear_betas, "cosine": cosine_betas}


@dataclass(frozen=True)
class Schedule:
    """Every per-step coefficient of a diffusion with ``steps`` steps; each field (steps,) float64.

    ``posterior_*`` describe ``q(e_{k-1} | e_k, e_0) = N(coef1 e_0 + coef2 e_k, beta_tilde_k I)``
    (Ho et al. 2020, eqs. 6-7; the paper's tilde-mu and tilde-alpha).
    """

    betas: Tensor  # beta_k = 1 - alpha_k
    alphas: Tensor  # alpha_k
    alpha_bars: Tensor  # abar_k = prod_{j <= k} alpha_j
    alpha_bars_prev: Tensor  # abar_{k-1}, with abar_{-1} = 1
    sqrt_alpha_bars: Tensor  # sqrt(abar_k): the mean weight of e_0 in q(e_k | e_0)
    sqrt_one_minus_alpha_bars: Tensor  # sqrt(1 - abar_k): the noise std of q(e_k | e_0)
    posterior_variance: Tensor  # beta_tilde_k = (1 - abar_{k-1}) / (1 - abar_k) beta_k; 0 at k = 0
    posterior_mean_coef1: Tensor  # sqrt(abar_{k-1}) beta_k / (1 - abar_k), the weight of e_0
    posterior_mean_coef2: Tensor  # sqrt(alpha_k) (1 - abar_{k-1}) / (1 - abar_k), the weight of e_k

    @property
    def steps(self) -> int:
        """The number of diffusion steps T."""
        return self.betas.shape[0]

    def to(self, device: torch.device | str) -> Schedule:
        """The same schedule with every tensor on ``device`` (itself when already there)."""
        device = torch.device(device)
        if self.betas.device == device:
            return self
        return Schedule(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})


def schedule_from_betas(betas: Tensor) -> Schedule:
    """Derive every coefficient from ``betas`` (steps,), computed in float64."""
    betas = betas.to(SCHEDULE_DTYPE)
    if betas.ndim != 1 or not bool(((betas > 0) & (betas < 1)).all()):
        raise ValueError("betas must be a 1-D tensor with every value in (0, 1)")
    alphas = 1 - betas
    alpha_bars = torch.cumprod(alphas, dim=0)
    alpha_bars_prev = torch.cat([alpha_bars.new_ones(1), alpha_bars[:-1]])
    one_minus = 1 - alpha_bars
    return Schedule(
        betas=betas,
        alphas=alphas,
        alpha_bars=alpha_bars,
        alpha_bars_prev=alpha_bars_prev,
        sqrt_alpha_bars=alpha_bars.sqrt(),
        sqrt_one_minus_alpha_bars=one_minus.sqrt(),
        posterior_variance=betas * (1 - alpha_bars_prev) / one_minus,
        posterior_mean_coef1=betas * alpha_bars_prev.sqrt() / one_minus,
        posterior_mean_coef2=alphas.sqrt() * (1 - alpha_bars_prev) / one_minus,
    )


def make_schedule(name: str, steps: int) -> Schedule:
    """The named schedule (``"linear"`` or ``"cosine"``) with ``steps`` steps, default parameters."""
    try:
        betas_fn = SCHEDULES[name]
    except KeyError:
        raise ValueError(
            f"unknown noise schedule {name!r}; choose one of {', '.join(sorted(SCHEDULES))}"
        ) from None
    return schedule_from_betas(betas_fn(steps))


def _check_steps(steps: int) -> None:
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"the number of diffusion steps must be a positive integer, got {steps!r}")
