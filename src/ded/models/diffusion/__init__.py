"""The diffusion of DED's ED and of MID: schedules, denoiser, samplers, kernel density and the module."""

from ded.models.diffusion.denoiser import Denoiser, sinusoidal_embedding
from ded.models.diffusion.density import GaussianKDE, scott_factor
from ded.models.diffusion.gaussian_diffusion import (
    SAMPLER_FIELDS,
    DiffusionConfig,
    GaussianDiffusion,
    SamplerChange,
)
from ded.models.diffusion.samplers import (
    StepOutput,
    ddim_sample,
    ddim_step,
    ddim_timesteps,
    ddpm_sample,
    ddpm_step,
    q_sample,
)
from ded.models.diffusion.scene import SceneAttention, SceneNeighbours
from ded.models.diffusion.schedule import (
    Schedule,
    cosine_betas,
    linear_betas,
    make_schedule,
    schedule_from_betas,
)

__all__ = [
    "Denoiser",
    "DiffusionConfig",
    "GaussianDiffusion",
    "SAMPLER_FIELDS",
    "SamplerChange",
    "SceneAttention",
    "SceneNeighbours",
    "GaussianKDE",
    "Schedule",
    "StepOutput",
    "cosine_betas",
    "ddim_sample",
    "ddim_step",
    "ddim_timesteps",
    "ddpm_sample",
    "ddpm_step",
    "linear_betas",
    "make_schedule",
    "q_sample",
    "schedule_from_betas",
    "scott_factor",
    "sinusoidal_embedding",
]
