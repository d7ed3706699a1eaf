"""Forward noising and the DDPM / DDIM reverse samplers of the endpoint diffusion (DESIGN, item 2).

Indices follow ``schedule.py``: ``k = 0 .. T-1``, index ``k`` being the paper's step ``k + 1``.

Noise consumption order, shared by both samplers so that DDIM with ``S = T`` and ``eta = 1``
reproduces DDPM with the posterior variance draw for draw under one generator:

1. ``x_T = randn(A, M, 2)`` first;
2. then, for every step except the last (the one that lands on ``e_0``), one ``randn(A, M, 2)``;
   the last step adds no noise and draws nothing. DDIM with ``eta = 0`` draws nothing after x_T.

With ``noise`` (a ``KeyedNoise`` of the A agents, at inference) every draw comes from it instead of
the generator: x_T is its draw 0 and the noise of the reverse loop's i-th step its draw i + 1, so
each agent's samples depend on its key only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from ded.models.diffusion.schedule import Schedule
from ded.models.noise import KeyedNoise

# eps_theta(e_k, k, cond); one with a ``conditioned(cond) -> f(e_k, k)`` method (ED's Denoiser) is
# called through it, so that its terms of the condition alone are computed once per sampling run
NoisePredictor = Callable[[Tensor, Tensor, Tensor], Tensor]
DDPM_VARIANCES = ("beta", "beta_tilde")


@dataclass
class StepOutput:
    """One reverse step: the less noisy sample and the clean endpoint it implies (as in diffusers)."""

    prev_sample: Tensor  # (..., 2) x_{k-1}
    pred_original_sample: Tensor  # (..., 2) x_0 predicted from x_k and eps_theta


def q_sample(schedule: Schedule, e0: Tensor, k: Tensor, noise: Tensor) -> Tensor:
    """``e_k ~ q(e_k | e_0) = N(sqrt(abar_k) e_0, (1 - abar_k) I)`` in closed form (Ho et al. eq. 4).

    e0 (..., 2), k (...) int64 in [0, T), noise (..., 2) standard normal -> e_k (..., 2).
    """
    schedule = schedule.to(e0.device)
    mean_weight = schedule.sqrt_alpha_bars[k].to(e0.dtype)[..., None]  # (..., 1)
    noise_std = schedule.sqrt_one_minus_alpha_bars[k].to(e0.dtype)[..., None]  # (..., 1)
    return mean_weight * e0 + noise_std * noise


def predict_original(schedule: Schedule, x_k: Tensor, eps: Tensor, k: int) -> Tensor:
    """``x_0 = (x_k - sqrt(1 - abar_k) eps) / sqrt(abar_k)``, the clean point implied by eps."""
    return (x_k - float(schedule.sqrt_one_minus_alpha_bars[k]) * eps) / float(
        schedule.sqrt_alpha_bars[k]
    )


def clip_original(schedule: Schedule, x_k: Tensor, eps: Tensor, k: int, clip: float) -> tuple[Tensor, Tensor]:
    """Predicted x_0 clamped to [-clip, clip], and the noise consistent with it and x_k.

    At the noisiest steps ``x_0 = (x_k - sqrt(1 - abar_k) eps) / sqrt(abar_k)`` multiplies any error
    of eps by 1 / sqrt(abar_k) (about 220 at k = T-1 of the linear schedule); a deterministic DDIM
    jump then carries such an outlier to the end. Clamping the predicted x_0 (Ho et al. 2020's
    released code; ``clip_sample`` in diffusers) bounds it. ``clip <= 0`` leaves both unchanged.
    """
    x0 = predict_original(schedule, x_k, eps, k)
    if clip <= 0:
        return x0, eps
    x0 = x0.clamp(-clip, clip)
    eps = (x_k - float(schedule.sqrt_alpha_bars[k]) * x0) / float(schedule.sqrt_one_minus_alpha_bars[k])
    return x0, eps


def ddpm_step(
    schedule: Schedule,
    x_k: Tensor,
    eps: Tensor,
    k: int,
    variance: str,
    noise: Tensor | None,
    clip: float = 0.0,
) -> StepOutput:
    """One ancestral step ``x_k -> x_{k-1} ~ p_theta(x_{k-1} | x_k, f)`` (Ho et al. 2020, alg. 2).

    x_k, eps (..., 2); noise (..., 2) standard normal, or None at k = 0 where no noise is added;
    ``clip > 0`` clamps the predicted x_0 first (``clip_original``).
    """
    _check_variance(variance)
    alpha = float(schedule.alphas[k])
    beta = float(schedule.betas[k])
    x0, eps = clip_original(schedule, x_k, eps, k, clip)
    # 1. mu_theta(Y_k, k, f) = (Y_k - (1 - alpha_k) / sqrt(1 - abar_k) eps_theta) / sqrt(alpha_k)
    #    (equal to the posterior mean coef1 x_0 + coef2 Y_k for the x_0 that eps implies)
    mean = (x_k - beta / float(schedule.sqrt_one_minus_alpha_bars[k]) * eps) / alpha**0.5
    # 2. sigma_k^2: the paper's (1 - alpha_k) = beta_k, or the posterior's beta_tilde_k
    sigma = (beta if variance == "beta" else float(schedule.posterior_variance[k])) ** 0.5
    # 3. Y_{k-1} = mu_theta + sigma_k z, with z = 0 on the last step (k = 0)
    prev = mean if noise is None else mean + sigma * noise
    return StepOutput(prev, x0)


def ddim_step(
    schedule: Schedule,
    x_k: Tensor,
    eps: Tensor,
    k: int,
    k_prev: int,
    eta: float,
    noise: Tensor | None,
    clip: float = 0.0,
) -> StepOutput:
    """One generalised step ``x_k -> x_{k_prev}`` of DDIM (Song et al. 2021, eq. 12).

    ``k_prev = -1`` is the clean endpoint (``abar_{-1} = 1``). x_k, eps (..., 2); noise (..., 2)
    standard normal, or None when ``sigma = 0`` (eta = 0 or the last step).
    """
    alpha_bar = float(schedule.alpha_bars[k])
    alpha_bar_prev = float(schedule.alpha_bars[k_prev]) if k_prev >= 0 else 1.0
    # 1. "predicted x_0" = (x_t - sqrt(1 - a_t) eps_theta(x_t)) / sqrt(a_t)   (a_t = abar_t)
    x0, eps = clip_original(schedule, x_k, eps, k, clip)  # clamped when clip > 0
    # 2. sigma_t(eta) = eta sqrt((1 - a_{t-1}) / (1 - a_t)) sqrt(1 - a_t / a_{t-1})   (eq. 16)
    sigma = eta * ((1 - alpha_bar_prev) / (1 - alpha_bar) * (1 - alpha_bar / alpha_bar_prev)) ** 0.5
    # 3. "direction pointing to x_t" = sqrt(1 - a_{t-1} - sigma_t^2) eps_theta(x_t)
    direction = max(1 - alpha_bar_prev - sigma**2, 0.0) ** 0.5 * eps
    # 4. x_{t-1} = sqrt(a_{t-1}) x_0 + direction + sigma_t z
    prev = alpha_bar_prev**0.5 * x0 + direction
    if noise is not None:
        prev = prev + sigma * noise
    return StepOutput(prev, x0)


def ddim_timesteps(steps: int, sample_steps: int) -> list[int]:
    """The S indices DDIM visits: ``linspace(T-1, 0, S).round()``, from the noisiest to k = 0.

    Evenly spaced and including both ends, so the first step starts where training put pure noise
    and the last one, from k = 0, lands on e_0; with ``S = T`` every index is visited.
    """
    if not 1 <= sample_steps <= steps:
        raise ValueError(f"DDIM needs 1 <= sample_steps <= {steps}, got {sample_steps}")
    return torch.linspace(steps - 1, 0, sample_steps, dtype=torch.float64).round().long().tolist()


@torch.no_grad()
def ddpm_sample(
    denoiser: NoisePredictor,
    schedule: Schedule,
    cond: Tensor,
    num_samples: int,
    variance: str = "beta",
    generator: torch.Generator | None = None,
    clip: float = 0.0,
    event_shape: tuple[int, ...] = (2,),
    noise: KeyedNoise | None = None,
) -> Tensor:
    """Ancestral sampling over all T steps (Ho et al. 2020, alg. 2): cond (A, C) -> (A, M, *event_shape).

    ``variance`` is the reverse variance: ``"beta"`` (beta_k, the paper's) or ``"beta_tilde"``;
    ``event_shape`` is the shape of one diffused sample ((2,) for an endpoint, (25, 2) for a path).
    """
    _check_variance(variance)
    x, cond_m = _start(cond, num_samples, generator, event_shape, noise)  # (A, M, *E), (A, 1, C)
    predict = _conditioned(denoiser, cond_m)
    for i, k in enumerate(reversed(range(schedule.steps))):
        eps = _predict_noise(predict, x, k)
        z = _noise_like(x, generator, noise, i + 1) if k > 0 else None
        x = ddpm_step(schedule, x, eps, k, variance, z, clip).prev_sample
    return x


@torch.no_grad()
def ddim_sample(
    denoiser: NoisePredictor,
    schedule: Schedule,
    cond: Tensor,
    num_samples: int,
    sample_steps: int,
    eta: float = 0.0,
    generator: torch.Generator | None = None,
    clip: float = 0.0,
    event_shape: tuple[int, ...] = (2,),
    noise: KeyedNoise | None = None,
) -> Tensor:
    """DDIM sampling in S steps (Song et al. 2021, eq. 12): cond (A, C) -> (A, M, *event_shape).

    ``eta = 0`` is deterministic given x_T; ``eta = 1`` with ``S = T`` is DDPM with beta_tilde.
    """
    if eta < 0:
        raise ValueError(f"DDIM needs eta >= 0, got {eta}")
    timesteps = ddim_timesteps(schedule.steps, sample_steps)
    x, cond_m = _start(cond, num_samples, generator, event_shape, noise)  # (A, M, *E), (A, 1, C)
    predict = _conditioned(denoiser, cond_m)
    for i, k in enumerate(timesteps):
        k_prev = timesteps[i + 1] if i + 1 < len(timesteps) else -1
        eps = _predict_noise(predict, x, k)
        z = _noise_like(x, generator, noise, i + 1) if eta > 0 and k_prev >= 0 else None
        x = ddim_step(schedule, x, eps, k, k_prev, eta, z, clip).prev_sample
    return x


def _start(
    cond: Tensor, num_samples: int, generator: torch.Generator | None, event_shape: tuple[int, ...] = (2,),
    noise: KeyedNoise | None = None,
) -> tuple[Tensor, Tensor]:
    """x_T ~ N(0, I) of shape (A, M, *event_shape) and the guidance as (A, 1, C), which the denoiser
    broadcasts over the M samples."""
    if cond.ndim != 2:
        raise ValueError(f"cond must be (A, C), got shape {tuple(cond.shape)}")
    if num_samples < 1:
        raise ValueError(f"num_samples must be positive, got {num_samples}")
    num_agents = cond.shape[0]
    if noise is not None:
        if len(noise) != num_agents:
            raise ValueError(f"keyed noise for {len(noise)} agents given to a sampler of {num_agents}")
        x_T = noise.normal((num_samples, *event_shape), 0, dtype=cond.dtype, device=cond.device)
    else:
        x_T = torch.randn(
            num_agents, num_samples, *event_shape, generator=generator, device=cond.device, dtype=cond.dtype
        )
    return x_T, cond[:, None, :]


def _conditioned(denoiser: NoisePredictor, cond_m: Tensor) -> Callable[[Tensor, Tensor], Tensor]:
    """eps_theta(., ., cond) for the whole sampling loop: the denoiser's ``conditioned`` when it has one
    (its terms of the condition alone computed once, not at every step), else a plain call."""
    conditioned = getattr(denoiser, "conditioned", None)
    if conditioned is not None:
        return conditioned(cond_m)
    return lambda x, k: denoiser(x, k, cond_m)


def _predict_noise(predict: Callable[[Tensor, Tensor], Tensor], x: Tensor, k: int) -> Tensor:
    """eps_theta on all A * M samples at once: x (A, M, *E) -> (A, M, *E); one scalar step index for all
    of them (the denoiser broadcasts k and the condition (A, 1, C))."""
    return predict(x, torch.tensor(k, dtype=torch.int64, device=x.device))


def _noise_like(x: Tensor, generator: torch.Generator | None, noise: KeyedNoise | None = None, draw: int = 0) -> Tensor:
    if noise is not None:
        return noise.normal(tuple(x.shape[1:]), draw, dtype=x.dtype, device=x.device)
    return torch.randn(x.shape, generator=generator, device=x.device, dtype=x.dtype)


def _check_variance(variance: str) -> None:
    if variance not in DDPM_VARIANCES:
        raise ValueError(
            f"unknown DDPM reverse variance {variance!r}; choose one of {', '.join(DDPM_VARIANCES)}"
        )
