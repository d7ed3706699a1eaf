"""ED: the conditional diffusion over each agent's 2-D endpoint (DESIGN, item 2; paper III-B).

The module works in whatever endpoint space it is given (by default the standardised residual from
the constant-velocity endpoint); building that representation, and converting the KDE's 0.1 m
floor into it, is the caller's business.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from ded.models.diffusion.denoiser import CONDITIONINGS, Denoiser
from ded.models.diffusion.samplers import DDPM_VARIANCES, ddim_sample, ddpm_sample, q_sample
from ded.models.diffusion.schedule import SCHEDULES, Schedule, make_schedule

SAMPLERS = ("ddpm", "ddim")


@dataclass
class DiffusionConfig:
    """Hyper-parameters of ED; the sampling defaults (DDIM, S = 10, M = 32) are DESIGN's."""

    diffusion_steps: int = 100  # T
    schedule: str = "linear"  # "linear" (the paper's "decreases uniformly") | "cosine"
    sampler: str = "ddim"  # "ddpm" | "ddim"
    sample_steps: int = 10  # S, DDIM only
    eta: float = 0.0  # DDIM only: 0 deterministic given x_T, 1 = DDPM with beta_tilde at S = T
    ddpm_variance: str = "beta_tilde"  # DDPM only: "beta" (the paper's) | "beta_tilde"
    num_samples: int = 32  # M samples per agent
    hidden: int = 128  # denoiser MLP width
    depth: int = 3  # denoiser residual blocks
    conditioning: str = "film"  # "film" | "concat"
    step_embedding: int = 64  # sinusoidal step embedding width
    bandwidth_floor_m: float = 0.1  # KDE floor per axis, metres (the caller converts it)
    clip_denoised: float = 5.0  # clamp the predicted x_0 to +-this (standardised units); 0: off

    def validate(self) -> None:
        """Raise ValueError on any choice outside its list or any out-of-range number."""
        _check_choice("schedule", self.schedule, tuple(SCHEDULES))
        _check_choice("sampler", self.sampler, SAMPLERS)
        _check_choice("ddpm_variance", self.ddpm_variance, DDPM_VARIANCES)
        _check_choice("conditioning", self.conditioning, CONDITIONINGS)
        if self.diffusion_steps < 1:
            raise ValueError(f"diffusion_steps must be positive, got {self.diffusion_steps}")
        if not 1 <= self.sample_steps <= self.diffusion_steps:
            raise ValueError(
                f"sample_steps must be in [1, diffusion_steps={self.diffusion_steps}], "
                f"got {self.sample_steps}"
            )
        if self.eta < 0:
            raise ValueError(f"eta must be non-negative, got {self.eta}")
        if self.num_samples < 1:
            raise ValueError(f"num_samples must be positive, got {self.num_samples}")
        if self.bandwidth_floor_m < 0:
            raise ValueError(
                f"bandwidth_floor_m must be non-negative, got {self.bandwidth_floor_m}"
            )


class EndpointDiffusion(nn.Module):
    """Conditional DDPM over 2-D endpoints: the noise-MSE loss and DDPM / DDIM sampling."""

    def __init__(self, config: DiffusionConfig, cond_dim: int) -> None:
        """Args:
        config: the ED hyper-parameters (validated here).
        cond_dim: width C of the guidance ``gi_n`` that conditions the denoiser.
        """
        super().__init__()
        config.validate()
        self.config = config
        self.schedule = make_schedule(config.schedule, config.diffusion_steps)  # float64, CPU
        self._schedule_key = (config.schedule, config.diffusion_steps)
        self._schedules: dict[torch.device, Schedule] = {self.schedule.betas.device: self.schedule}
        self.denoiser = Denoiser(
            cond_dim,
            hidden=config.hidden,
            depth=config.depth,
            conditioning=config.conditioning,
            step_embedding=config.step_embedding,
        )

    def loss(self, e0: Tensor, cond: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """The simple loss ``E ||eps - eps_theta(sqrt(abar_k) e0 + sqrt(1-abar_k) eps, k, f)||^2``.

        Ho et al. 2020, eq. 14: k uniform over the T steps, one (k, eps) draw per agent.
        e0 (A, 2) clean endpoints, cond (A, C) -> scalar mean over agents and axes.
        """
        num_agents = e0.shape[0]
        k = torch.randint(
            0, self.config.diffusion_steps, (num_agents,), generator=generator, device=e0.device
        )  # (A,)
        noise = torch.randn(e0.shape, generator=generator, device=e0.device, dtype=e0.dtype)
        e_k = q_sample(self._schedule_on(e0.device), e0, k, noise)  # (A, 2)
        return F.mse_loss(self.denoiser(e_k, k, cond), noise)

    @torch.no_grad()
    def sample(
        self,
        cond: Tensor,
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
        sample_steps: int | None = None,
    ) -> Tensor:
        """M endpoint samples per agent with the configured sampler: cond (A, C) -> (A, M, 2).

        ``num_samples`` and ``sample_steps`` (DDIM's S) override the config for this call; DDPM
        always runs all T steps, so it refuses any other ``sample_steps``.
        """
        config = self.config
        if (config.schedule, config.diffusion_steps) != self._schedule_key:
            raise ValueError(
                "the config's schedule or diffusion_steps changed after the model was built "
                f"({self._schedule_key} -> {(config.schedule, config.diffusion_steps)}); "
                "only sampling settings may change on a trained model"
            )
        num_samples = config.num_samples if num_samples is None else num_samples
        if config.sampler == "ddpm":
            if sample_steps is not None and sample_steps != config.diffusion_steps:
                raise ValueError(
                    f"the DDPM sampler runs all {config.diffusion_steps} steps; "
                    f"sample_steps={sample_steps} needs sampler='ddim'"
                )
            return ddpm_sample(
                self.denoiser, self.schedule, cond, num_samples, config.ddpm_variance, generator,
                config.clip_denoised,
            )
        if config.sampler == "ddim":
            return ddim_sample(
                self.denoiser,
                self.schedule,
                cond,
                num_samples,
                config.sample_steps if sample_steps is None else sample_steps,
                config.eta,
                generator,
                config.clip_denoised,
            )
        raise ValueError(f"unknown sampler {config.sampler!r}; choose one of {', '.join(SAMPLERS)}")

    def _schedule_on(self, device: torch.device) -> Schedule:
        """The schedule's tensors on ``device``, copied there once."""
        if device not in self._schedules:
            self._schedules[device] = self.schedule.to(device)
        return self._schedules[device]


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {', '.join(choices)}")
