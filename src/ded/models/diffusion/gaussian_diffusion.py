"""One conditional Gaussian diffusion over samples of any event shape (DESIGN, item 2; paper III-B).

DED's ED diffuses each agent's 2-D endpoint, the MID-style baseline the whole 25-point future; both
are this module with their own denoiser ``eps_theta(x_k, k, cond)`` and event shape. It owns the
schedule, the noise-MSE loss and the DDPM / DDIM samplers. It works in whatever space it is given
(the callers diffuse a standardised residual from constant velocity, ``ded.models.standardiser``).

Its sampling settings are not stored here: the model's ``config.diffusion`` is the one place they
live (their defaults: ``DiffusionConfig``'s fields), changed on a trained model by a typed
``SamplerChange`` through ``TrajectoryModel.set_sampler`` / ``sampling`` and read by ``sample``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from ded.models.diffusion.denoiser import CONDITIONINGS
from ded.models.diffusion.samplers import DDPM_VARIANCES, ddim_sample, ddpm_sample, q_sample
from ded.models.diffusion.scene import SceneNeighbours
from ded.models.diffusion.schedule import SCHEDULES, Schedule, make_schedule
from ded.models.noise import KeyedNoise

SAMPLERS = ("ddpm", "ddim")


@dataclass
class DiffusionConfig:
    """Hyper-parameters of a diffusion; the sampling defaults (DDIM, S = 10, M = 32) are DESIGN's.

    ``hidden``, ``depth``, ``conditioning`` and ``step_embedding`` size ED's MLP denoiser (MID has its own).
    """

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

    def __post_init__(self) -> None:
        self.validate()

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
        if self.clip_denoised < 0:
            raise ValueError(f"clip_denoised must be non-negative (0: off), got {self.clip_denoised}")

    def describe_sampler(self) -> dict:
        """The sampling settings as printed beside a result (S is T for DDPM, which runs every step)."""
        steps = self.sample_steps if self.sampler == "ddim" else self.diffusion_steps
        return {"sampler": self.sampler, "S": steps, "eta": self.eta, "M": self.num_samples,
                "diffusion_steps": self.diffusion_steps}


@dataclass(frozen=True)
class SamplerChange:
    """A change of a trained diffusion's sampling settings (``SAMPLER_FIELDS``); a field left None
    keeps the model's value. Its fields are the sampling fields only, so a change of the schedule,
    T or the denoiser cannot be written; its values are checked once, by ``apply``.
    """

    sampler: str | None = None  # "ddpm" | "ddim"
    sample_steps: int | None = None  # S, DDIM only
    eta: float | None = None  # DDIM only
    ddpm_variance: str | None = None  # DDPM only
    num_samples: int | None = None  # M samples per agent
    clip_denoised: float | None = None  # standardised units; 0: off

    def __post_init__(self) -> None:
        declared = {f.name: f.type for f in fields(DiffusionConfig)}  # the one declaration of each type
        for name, value in self.changes().items():
            kinds = _KINDS[declared[name]]
            if isinstance(value, bool) or not isinstance(value, kinds):
                raise TypeError(f"SamplerChange.{name} must be {declared[name]} or None, got {value!r}")
            if declared[name] == "float":
                object.__setattr__(self, name, float(value))  # eta=1 is stored (and described) as 1.0

    def changes(self) -> dict:
        """The fields this change sets (those not None)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def apply(self, settings: DiffusionConfig) -> DiffusionConfig:
        """``settings`` with this change, validated (``DiffusionConfig.validate``, via ``replace``).

        S is DDIM's: a change naming ``sample_steps`` other than T for a DDPM sampler (which runs all
        T steps) is refused rather than silently ignored.
        """
        updated = replace(settings, **self.changes())
        if self.sample_steps is not None and updated.sampler != "ddim" and self.sample_steps != updated.diffusion_steps:
            raise ValueError(
                f"sample_steps (--steps) is DDIM's S, but this model samples with {updated.sampler.upper()} over "
                f"all {updated.diffusion_steps} steps; drop sample_steps, or sample with DDIM (sampler='ddim')"
            )
        return updated


_KINDS = {"int": (int,), "float": (float, int), "str": (str,)}  # DiffusionConfig's annotations (strings here)
# the fields of DiffusionConfig that may change on a trained model (all others shape its weights or schedule)
SAMPLER_FIELDS = tuple(f.name for f in fields(SamplerChange))


class GaussianDiffusion(nn.Module):
    """Conditional DDPM over samples of ``event_shape``: the noise-MSE loss and DDPM / DDIM sampling.

    Args:
        config: the diffusion's hyper-parameters (validated here); its schedule and T are fixed at build.
        denoiser: ``eps_theta(x_k (..., *E), k (...) int64, cond (..., C)) -> (..., *E)``.
        event_shape: the shape of one diffused sample: (2,) for an endpoint, (50,) for MID's future.
    """

    def __init__(self, config: DiffusionConfig, denoiser: nn.Module, event_shape: tuple[int, ...]) -> None:
        super().__init__()
        config.validate()
        self.schedule_key = (config.schedule, config.diffusion_steps)
        self.schedule = make_schedule(config.schedule, config.diffusion_steps)  # float64, CPU
        self._schedules: dict[torch.device, Schedule] = {self.schedule.betas.device: self.schedule}
        self.denoiser = denoiser
        self.event_shape = tuple(event_shape)

    def check_settings(self, settings: DiffusionConfig) -> None:
        """Refuse settings whose schedule or T differ from the ones this diffusion was built (trained) with."""
        if (settings.schedule, settings.diffusion_steps) != self.schedule_key:
            raise ValueError(
                "only sampling settings may change on a trained model, not its schedule or diffusion_steps "
                f"({self.schedule_key} -> {(settings.schedule, settings.diffusion_steps)})"
            )

    def loss(self, x0: Tensor, cond: Tensor, generator: torch.Generator | None = None,
             scene: SceneNeighbours | None = None) -> Tensor:
        """The simple loss ``E ||eps - eps_theta(sqrt(abar_k) x0 + sqrt(1-abar_k) eps, k, f)||^2``.

        Ho et al. 2020, eq. 14: k uniform over the T steps, one (k, eps) draw per sample; with ``scene``
        (a denoiser with scene attention) one k per scene, shared by its agents, as in sampling.
        x0 (A, *E) clean samples, cond (A, C) -> scalar mean over samples and elements.
        """
        draws = x0.shape[0] if scene is None else scene.num_scenes
        k = torch.randint(0, self.schedule.steps, (draws,), generator=generator, device=x0.device)  # (A,) or scenes
        if scene is not None:
            k = k[scene.scene]  # (A,)
        noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
        x_k = q_sample(self._schedule_on(x0.device), x0, k, noise)
        predicted = self.denoiser(x_k, k, cond) if scene is None else self.denoiser(x_k, k, cond, scene=scene)
        return F.mse_loss(predicted, noise)

    @torch.no_grad()
    def sample(
        self,
        cond: Tensor,
        settings: DiffusionConfig,
        generator: torch.Generator | None = None,
        noise: KeyedNoise | None = None,
        scene: SceneNeighbours | None = None,
    ) -> Tensor:
        """M = ``settings.num_samples`` samples per condition with the sampler of ``settings`` (DDIM
        over its S = ``sample_steps``, or DDPM over all T): cond (A, C) -> (A, M, *E); with ``noise``
        (keyed per agent) every draw comes from it instead of the generator; with ``scene`` (a denoiser
        with scene attention) draw m of every agent is one joint draw of the scene. The one place M and
        S are read."""
        self.check_settings(settings)
        denoiser = self.denoiser if scene is None else self.denoiser.on_scene(scene)
        if settings.sampler == "ddpm":
            return ddpm_sample(denoiser, self.schedule, cond, settings.num_samples, settings.ddpm_variance,
                               generator, settings.clip_denoised, event_shape=self.event_shape, noise=noise)
        if settings.sampler == "ddim":
            return ddim_sample(denoiser, self.schedule, cond, settings.num_samples, settings.sample_steps,
                               settings.eta, generator, settings.clip_denoised, event_shape=self.event_shape,
                               noise=noise)
        raise ValueError(f"unknown sampler {settings.sampler!r}; choose one of {', '.join(SAMPLERS)}")

    def _schedule_on(self, device: torch.device) -> Schedule:
        """The schedule's tensors on ``device``, copied there once."""
        if device not in self._schedules:
            self._schedules[device] = self.schedule.to(device)
        return self._schedules[device]


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {', '.join(choices)}")
