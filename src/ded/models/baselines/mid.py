"""MID-style baseline: diffusion over the whole 25-point future (Gu et al. 2022, "Stochastic
Trajectory Prediction via Motion Indeterminacy Diffusion"; DESIGN, Baselines).

A GE-like encoder (the same LSTM + windowed graph attention as DED's GE) conditions a Transformer
denoiser ``eps_theta(Y_k, k, gi)`` over the 25 future points of each agent, with
``diffusion_steps = 100`` and the DDPM and DDIM samplers shared with DED's endpoint diffusion.

The diffused variable is the future's residual from constant velocity, standardised per step and
axis with training-set statistics stored in the checkpoint (as DED's endpoint representation;
stated in the model details). Its most likely prediction is the mean of its M samples; it outputs
one mode, whose Gaussian per step is the mean and covariance of the M samples (with a floor on the
standard deviation), so that an NLL can be reported beside its RMSE.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ded.data.batch import Batch
from ded.models.base import LossTerms, Prediction, TrajectoryModel, scatter_modes
from ded.models.decoder import future_times
from ded.models.ded_config import GuidanceConfig
from ded.models.diffusion import DiffusionConfig
from ded.models.diffusion.denoiser import sinusoidal_embedding
from ded.models.diffusion.samplers import ddim_sample, ddpm_sample, q_sample
from ded.models.diffusion.schedule import make_schedule
from ded.models.features import last_step_velocity, scaled_features, target_statistics
from ded.models.guidance import GuidanceExtractor
from ded.models.transformer import encoder
from ded.units import FUTURE_POINTS


@dataclass
class MIDDenoiserConfig:
    """The Transformer denoiser over the 25 noisy future points."""

    d_model: int = 48
    heads: int = 4
    layers: int = 2
    feedforward: int = 96
    dropout: float = 0.0
    step_embedding: int = 64


@dataclass
class MIDConfig:
    """GE-like encoder, the diffusion (T = 100; DDIM S = 10 by default at test) and the denoiser."""

    guidance: GuidanceConfig = field(default_factory=lambda: GuidanceConfig(hidden=48, max_neighbours=12))
    diffusion: DiffusionConfig = field(default_factory=lambda: DiffusionConfig(num_samples=16))
    denoiser: MIDDenoiserConfig = field(default_factory=MIDDenoiserConfig)
    min_sigma_m: float = 0.05  # floor on the per-step standard deviation of the M samples
    max_abs_rho: float = 0.95


class PathDenoiser(nn.Module):
    """eps_theta(Y_k, k, gi): one token per future step (its noisy point, a learned position, and the
    step + guidance context added to every token), a Transformer encoder, a zero-initialised output."""

    def __init__(self, config: MIDDenoiserConfig, cond_dim: int) -> None:
        super().__init__()
        self.config = config
        d = config.d_model
        self.point = nn.Linear(2, d)
        self.position = nn.Parameter(nn.init.normal_(torch.empty(FUTURE_POINTS, d), std=0.02))
        self.step_mlp = nn.Sequential(nn.Linear(config.step_embedding, d), nn.SiLU(), nn.Linear(d, d))
        self.context = nn.Linear(cond_dim, d)
        self.encoder = encoder(d, config.heads, config.layers, config.feedforward, config.dropout)
        self.norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, 2)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, y_k: Tensor, k: Tensor, cond: Tensor) -> Tensor:
        """y_k (..., 50) flattened noisy path, k (...) int64, cond (..., C) -> eps (..., 50)."""
        lead = y_k.shape[:-1]
        points = y_k.reshape(-1, FUTURE_POINTS, 2)
        step = self.step_mlp(sinusoidal_embedding(k.reshape(-1), self.config.step_embedding).to(y_k.dtype))
        context = step + self.context(cond.reshape(-1, cond.shape[-1]))  # (L, d)
        tokens = self.point(points) + self.position + context[:, None]
        eps = self.out(self.norm(self.encoder(tokens)))  # (L, 25, 2)
        return eps.reshape(*lead, FUTURE_POINTS * 2)


class MIDStyle(TrajectoryModel):
    """Diffusion over the whole future, conditioned on GE-like guidance.

    Args:
        config: the model configuration.
    """

    name = "mid"

    def __init__(self, config: MIDConfig) -> None:
        super().__init__()
        config.diffusion.validate()
        self.config = config
        self.guidance = GuidanceExtractor(config.guidance)
        self.denoiser = PathDenoiser(config.denoiser, self.guidance.output_dim)
        self.schedule = make_schedule(config.diffusion.schedule, config.diffusion.diffusion_steps)
        self._schedule_key = (config.diffusion.schedule, config.diffusion.diffusion_steps)
        # standardisation of the CV residual per (step, axis), fitted on train (fit_endpoint_statistics)
        self.register_buffer("residual_mean", torch.zeros(FUTURE_POINTS, 2))
        self.register_buffer("residual_std", torch.ones(FUTURE_POINTS, 2))

    # ----------------------------------------------------------------- representation
    def _cv_path(self, velocity: Tensor) -> Tensor:
        """(A, 2) m/s -> (A, 25, 2) m, the constant-velocity path."""
        return velocity[:, None] * future_times(velocity.device, velocity.dtype)[:, None]

    def encode_future(self, future: Tensor, velocity: Tensor) -> Tensor:
        """(A, 25, 2) m -> (A, 50) standardised residual from constant velocity."""
        return ((future - self._cv_path(velocity) - self.residual_mean) / self.residual_std).flatten(1)

    def decode_future(self, representation: Tensor, velocity: Tensor) -> Tensor:
        """(A, M, 50) -> (A, M, 25, 2) m."""
        residual = representation.unflatten(-1, (FUTURE_POINTS, 2)) * self.residual_std + self.residual_mean
        return residual + self._cv_path(velocity)[:, None]

    @torch.no_grad()
    def fit_endpoint_statistics(self, batches, partition: str = "train", max_targets: int = 200_000) -> dict:
        """Per-step, per-axis mean and std of the CV residual of the whole future over ``partition``
        (the name is the one every statistics-fitting model answers to in training)."""
        mean, std, count = target_statistics(
            batches, partition, lambda future, velocity: future - self._cv_path(velocity), max_targets
        )
        self.residual_mean.copy_(mean)
        self.residual_std.copy_(std)
        return {"mean_at_5s": self.residual_mean[-1].tolist(), "std_at_5s": self.residual_std[-1].tolist(),
                "targets": count}

    def set_sampler(self, diffusion: DiffusionConfig) -> None:
        """Change the sampling settings (sampler, S, eta, M) of a trained model; weights unchanged."""
        diffusion.validate()
        if (diffusion.schedule, diffusion.diffusion_steps) != self._schedule_key:
            raise ValueError("only sampling settings may change on a trained model, not its schedule or T")
        self.config = replace(self.config, diffusion=diffusion)

    # ----------------------------------------------------------------- model
    def _guidance(self, batch: Batch, select: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(guidance (A, G), velocity (A, 2), history (A, 16, 2), valid (A, 16)) of the selected agents."""
        features = scaled_features(batch.history, batch.history_valid, tuple(self.config.guidance.feature_scales))
        velocity = last_step_velocity(batch.history, batch.history_valid)
        guidance, _ = self.guidance(features, batch.position, velocity, batch.agent_valid)
        return guidance[select], velocity[select], batch.history[select], batch.history_valid[select]

    @torch.no_grad()
    def sample(self, guidance: Tensor, velocity: Tensor, num_samples: int | None = None) -> Tensor:
        """M future samples per agent with the configured sampler: (A, M, 25, 2) m."""
        d = self.config.diffusion
        m = d.num_samples if num_samples is None else num_samples
        schedule = self.schedule.to(guidance.device)
        if d.sampler == "ddpm":
            samples = ddpm_sample(self.denoiser, schedule, guidance, m, d.ddpm_variance, None, d.clip_denoised,
                                  event_shape=(FUTURE_POINTS * 2,))
        else:
            samples = ddim_sample(self.denoiser, schedule, guidance, m, d.sample_steps, d.eta, None,
                                  d.clip_denoised, event_shape=(FUTURE_POINTS * 2,))
        return self.decode_future(samples, velocity)

    def forward(self, batch: Batch) -> Prediction:
        """One mode per agent: the mean of the M samples, with their per-step covariance."""
        select = batch.agent_valid
        guidance, velocity, _, _ = self._guidance(batch, select)
        samples = self.sample(guidance, velocity)  # (A, M, 25, 2)
        mu = samples.mean(dim=1)
        centred = samples - mu[:, None]
        m = max(samples.shape[1] - 1, 1)
        var = centred.square().sum(dim=1) / m  # (A, 25, 2)
        sigma = var.sqrt().clamp_min(self.config.min_sigma_m)
        covariance = (centred[..., 0] * centred[..., 1]).sum(dim=1) / m  # (A, 25)
        rho = (covariance / (sigma[..., 0] * sigma[..., 1])).clamp(-self.config.max_abs_rho, self.config.max_abs_rho)
        return scatter_modes(select, mu[:, None], sigma[:, None], rho[:, None], mu.new_ones(len(mu), 1))

    def loss(self, batch: Batch, partition: str = "train", epoch: int | None = None) -> LossTerms:
        """The simple diffusion loss over the targets' whole futures (Ho et al. 2020, eq. 14)."""
        mask = batch.target_mask(partition)
        guidance, velocity, _, _ = self._guidance(batch, mask)
        if len(guidance) == 0:
            zero = batch.future.new_zeros((), requires_grad=True)
            return LossTerms(zero, {"noise_mse": zero.detach()}, 0)
        y0 = self.encode_future(batch.future[mask], velocity)  # (A, 50)
        k = torch.randint(0, self.config.diffusion.diffusion_steps, (len(y0),), device=y0.device)
        noise = torch.randn_like(y0)
        y_k = q_sample(self.schedule.to(y0.device), y0, k, noise)
        loss = F.mse_loss(self.denoiser(y_k, k, guidance), noise)
        return LossTerms(loss, {"noise_mse": loss.detach()}, int(mask.sum()))

    def describe(self) -> dict:
        d = self.config.diffusion
        return {"model": "mid", "k": 1,
                "sampler": {"sampler": d.sampler, "S": d.sample_steps if d.sampler == "ddim" else d.diffusion_steps,
                            "eta": d.eta, "M": d.num_samples, "diffusion_steps": d.diffusion_steps},
                "most_likely": "the mean of the M sampled futures; sigma and rho are the samples' moments",
                "representation": "CV residual of the 25-point future, standardised per step and axis on train"}
