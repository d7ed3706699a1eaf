"""The one Gaussian diffusion (ED's endpoints, MID's whole futures): schedules, forward process, samplers,
KDE, and training sanity runs over both event shapes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.stats import gaussian_kde

from ded.models.diffusion import (
    Denoiser,
    DiffusionConfig,
    GaussianDiffusion,
    GaussianKDE,
    SamplerChange,
    cosine_betas,
    ddim_sample,
    ddim_timesteps,
    ddpm_sample,
    linear_betas,
    make_schedule,
    q_sample,
)

T = 100


def random_denoiser(cond_dim: int = 3, seed: int = 0, scale: float = 0.3) -> Denoiser:
    """A tiny float64 denoiser whose every weight (the zero-initialised output too) is seeded."""
    denoiser = Denoiser(cond_dim, hidden=16, depth=2, conditioning="film", step_embedding=8)
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in denoiser.parameters():
            parameter.copy_(torch.randn(parameter.shape, generator=generator) * scale)
    return denoiser.double()


def seeded(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def endpoint_diffusion(config: DiffusionConfig, cond_dim: int) -> GaussianDiffusion:
    """ED as DED builds it: the MLP denoiser over 2-D endpoints."""
    denoiser = Denoiser(cond_dim, hidden=config.hidden, depth=config.depth, conditioning=config.conditioning,
                        step_embedding=config.step_embedding)
    return GaussianDiffusion(config, denoiser, event_shape=(2,))


class OracleDenoiser(torch.nn.Module):
    """The exact noise predictor when each condition's data is one point: cond (one-hot) picks a centre
    c, and eps = (x_k - sqrt(abar_k) c) / sqrt(1 - abar_k)."""

    def __init__(self, centres: torch.Tensor, schedule) -> None:
        super().__init__()
        self.centres, self.schedule = centres, schedule

    def forward(self, x_k, k, cond):
        centre = cond @ self.centres  # (..., E)
        mean = self.schedule.sqrt_alpha_bars[k].to(x_k.dtype)[..., None]
        std = self.schedule.sqrt_one_minus_alpha_bars[k].to(x_k.dtype)[..., None]
        return (x_k - mean * centre) / std


# --- schedules ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["linear", "cosine"])
def test_schedule_shapes_and_monotone_alpha_bar(name: str) -> None:
    schedule = make_schedule(name, T)
    assert schedule.steps == T
    for field in (
        "betas",
        "alphas",
        "alpha_bars",
        "alpha_bars_prev",
        "posterior_variance",
        "posterior_mean_coef1",
        "posterior_mean_coef2",
    ):
        value = getattr(schedule, field)
        assert value.shape == (T,) and value.dtype == torch.float64, field
    abar = schedule.alpha_bars
    assert bool((abar > 0).all() and (abar < 1).all())
    assert bool((abar[1:] < abar[:-1]).all())
    assert abar[-1] < 1e-3  # e_K is (nearly) pure noise
    assert schedule.alpha_bars_prev[0] == 1 and torch.equal(schedule.alpha_bars_prev[1:], abar[:-1])
    assert schedule.posterior_variance[0] == 0
    assert bool((schedule.posterior_variance[1:] <= schedule.betas[1:]).all())


def test_linear_betas_scaled_like_improved_ddpm() -> None:
    betas = linear_betas(100)
    assert betas[0].item() == pytest.approx(1e-3) and betas[-1].item() == pytest.approx(0.2)
    assert torch.allclose(
        linear_betas(1000)[[0, -1]], torch.tensor([1e-4, 0.02], dtype=torch.float64)
    )
    assert cosine_betas(T).max() <= 0.999


def test_linear_and_cosine_differ_and_unknown_name_raises() -> None:
    assert not torch.allclose(
        make_schedule("linear", T).alpha_bars, make_schedule("cosine", T).alpha_bars
    )
    with pytest.raises(ValueError, match="linear"):
        make_schedule("quadratic", T)
    with pytest.raises(ValueError):
        make_schedule("linear", 0)


def test_posterior_matches_bayes_rule() -> None:
    """coef1 e0 + coef2 e_k and beta_tilde are q(e_{k-1} | e_k, e_0) from the Gaussian product."""
    s = make_schedule("cosine", T)
    k = torch.arange(1, T)
    prior_mean_w, prior_var = s.alpha_bars_prev[k].sqrt(), 1 - s.alpha_bars_prev[k]  # e_{k-1} | e_0
    precision = 1 / prior_var + s.alphas[k] / s.betas[k]
    assert torch.allclose(s.posterior_variance[k], 1 / precision, rtol=1e-10)
    assert torch.allclose(
        s.posterior_mean_coef1[k], prior_mean_w / prior_var / precision, rtol=1e-10
    )
    assert torch.allclose(
        s.posterior_mean_coef2[k], s.alphas[k].sqrt() / s.betas[k] / precision, rtol=1e-10
    )


# --- forward process ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["linear", "cosine"])
def test_closed_form_matches_iterated_steps_analytically(name: str) -> None:
    """Propagate mean and variance exactly through the one-step kernels N(sqrt(a) x, (1 - a) I)."""
    s = make_schedule(name, T)
    e0 = torch.tensor([1.7, -0.4], dtype=torch.float64)
    mean, var = e0.clone(), torch.zeros((), dtype=torch.float64)
    for k in range(T):  # after iteration k, k + 1 forward steps have been taken: index k
        mean, var = s.alphas[k].sqrt() * mean, s.alphas[k] * var + s.betas[k]
        assert torch.allclose(mean, s.sqrt_alpha_bars[k] * e0, rtol=1e-12, atol=1e-14)
        assert torch.allclose(var, 1 - s.alpha_bars[k], rtol=1e-12)


def test_closed_form_matches_iterated_steps_monte_carlo() -> None:
    s = make_schedule("linear", T)
    generator, n = seeded(0), 100_000
    e0 = torch.tensor([2.0, -1.0], dtype=torch.float64).expand(n, 2)
    x = e0.clone()
    for k in range(T):
        x = s.alphas[k].sqrt() * x + s.betas[k].sqrt() * torch.randn(
            n, 2, generator=generator, dtype=torch.float64
        )
        if k in (0, 9, 49, 99):
            direct = q_sample(
                s,
                e0,
                torch.full((n,), k),
                torch.randn(n, 2, generator=generator, dtype=torch.float64),
            )
            for samples in (x, direct):
                assert torch.allclose(
                    samples.mean(0),
                    s.sqrt_alpha_bars[k] * e0[0],
                    atol=5 * s.sqrt_one_minus_alpha_bars[k].item() / n**0.5,
                )
                assert torch.allclose(samples.var(0), (1 - s.alpha_bars[k]).expand(2), rtol=0.02)


# --- samplers -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["linear", "cosine"])
def test_ddim_full_steps_eta_one_equals_ddpm_posterior_variance(name: str) -> None:
    schedule, denoiser = make_schedule(name, T), random_denoiser()
    cond = torch.randn(4, 3, generator=seeded(1), dtype=torch.float64)
    ddpm = ddpm_sample(denoiser, schedule, cond, 8, variance="beta_tilde", generator=seeded(5))
    ddim = ddim_sample(denoiser, schedule, cond, 8, sample_steps=T, eta=1.0, generator=seeded(5))
    assert ddpm.shape == (4, 8, 2)
    assert torch.allclose(ddim, ddpm, rtol=1e-9, atol=1e-9)
    # and the reverse variance matters: beta gives other samples from the same draws
    beta = ddpm_sample(denoiser, schedule, cond, 8, variance="beta", generator=seeded(5))
    assert not torch.allclose(beta, ddpm, atol=1e-3)


def test_clipped_x0_keeps_ddim_equal_to_ddpm_and_bounds_the_samples() -> None:
    """Clamping the predicted x_0 (the default) keeps the DDIM / DDPM identity, and a random
    denoiser's outliers (amplified 1 / sqrt(abar_T) ~ 220 times at the first step) are bounded."""
    schedule, denoiser = make_schedule("linear", T), random_denoiser()
    cond = torch.randn(4, 3, generator=seeded(1), dtype=torch.float64)
    ddpm = ddpm_sample(denoiser, schedule, cond, 8, variance="beta_tilde", generator=seeded(5), clip=1.5)
    ddim = ddim_sample(denoiser, schedule, cond, 8, sample_steps=T, eta=1.0, generator=seeded(5), clip=1.5)
    assert torch.allclose(ddim, ddpm, rtol=1e-9, atol=1e-9)
    unclipped = ddim_sample(denoiser, schedule, cond, 8, sample_steps=10, eta=0.0, generator=seeded(5))
    clipped = ddim_sample(denoiser, schedule, cond, 8, sample_steps=10, eta=0.0, generator=seeded(5), clip=1.5)
    assert unclipped.abs().max() > 10.0  # the outliers the clamp exists for
    assert clipped.abs().max() <= 1.5 + 1e-9  # eta = 0: the last step lands on the clamped x_0


def test_ddim_full_steps_eta_one_equals_ddpm_in_float32() -> None:
    schedule, denoiser = make_schedule("linear", T), random_denoiser(scale=0.1).float()
    cond = torch.randn(4, 3, generator=seeded(1))
    ddpm = ddpm_sample(denoiser, schedule, cond, 8, variance="beta_tilde", generator=seeded(5))
    ddim = ddim_sample(denoiser, schedule, cond, 8, sample_steps=T, eta=1.0, generator=seeded(5))
    assert torch.allclose(ddim, ddpm, rtol=1e-4, atol=1e-5)


def test_ddim_eta_zero_is_deterministic_given_x_T() -> None:
    schedule, denoiser = make_schedule("linear", T), random_denoiser()
    cond = torch.randn(3, 3, generator=seeded(2), dtype=torch.float64)
    first = ddim_sample(denoiser, schedule, cond, 6, sample_steps=10, eta=0.0, generator=seeded(7))
    # eta = 0 consumes x_T only: a generator advanced past x_T gives the same samples either way
    generator = seeded(7)
    again = ddim_sample(denoiser, schedule, cond, 6, sample_steps=10, eta=0.0, generator=generator)
    after = torch.randn(5, generator=generator, dtype=torch.float64)
    reference = seeded(7)
    torch.randn(3, 6, 2, generator=reference, dtype=torch.float64)
    assert torch.equal(first, again)
    assert torch.equal(after, torch.randn(5, generator=reference, dtype=torch.float64))
    stochastic = ddim_sample(
        denoiser, schedule, cond, 6, sample_steps=10, eta=0.5, generator=seeded(7)
    )
    assert not torch.allclose(stochastic, first)


def test_ddim_timesteps_evenly_spaced_from_noisiest_to_zero() -> None:
    assert ddim_timesteps(100, 10) == [99, 88, 77, 66, 55, 44, 33, 22, 11, 0]
    assert ddim_timesteps(100, 100) == list(range(99, -1, -1))
    assert ddim_timesteps(100, 1) == [99]
    with pytest.raises(ValueError):
        ddim_timesteps(100, 101)


def test_seeded_sampler_regression() -> None:
    """Pinned outputs of a fixed float64 denoiser (random_denoiser(seed=0), cond from seed 3).

    Obtained once by running exactly these calls (torch 2.13 CPU, float64) and printing
    ``ddpm[0, :2]`` and ``ddim[0, :2]`` rounded to 6 decimals; they change only if the samplers'
    maths, the denoiser or the noise consumption order change.
    """
    schedule, denoiser = make_schedule("linear", T), random_denoiser()
    cond = torch.randn(2, 3, generator=seeded(3), dtype=torch.float64)
    ddpm = ddpm_sample(denoiser, schedule, cond, 4, variance="beta", generator=seeded(11))
    ddim = ddim_sample(denoiser, schedule, cond, 4, sample_steps=10, eta=0.5, generator=seeded(11))
    expected_ddpm = torch.tensor(DDPM_PIN, dtype=torch.float64)
    expected_ddim = torch.tensor(DDIM_PIN, dtype=torch.float64)
    assert torch.allclose(ddpm[0, :2], expected_ddpm, atol=1e-5, rtol=0)
    assert torch.allclose(ddim[0, :2], expected_ddim, atol=1e-5, rtol=0)


# Samples reach the hundreds: a random eps_theta does not cancel x_T's 1 / sqrt(abar_T) ~ 220 growth.
DDPM_PIN = [[-215.900179, -95.151638], [-93.477521, 155.052918]]
DDIM_PIN = [[-73.169658, -367.658940], [178.396941, -75.869999]]


def test_denoiser_shapes_conditionings_and_zero_init() -> None:
    for conditioning in ("concat", "film"):
        denoiser = Denoiser(5, hidden=16, depth=2, conditioning=conditioning, step_embedding=8)
        e_k, k, cond = torch.randn(3, 4, 2), torch.randint(0, T, (3, 4)), torch.randn(3, 4, 5)
        eps = denoiser(e_k, k, cond)
        assert eps.shape == (3, 4, 2)
        assert torch.equal(eps, torch.zeros_like(eps))  # zero-initialised output layer
    with pytest.raises(ValueError, match="film"):
        Denoiser(5, conditioning="cross-attention")


def test_denoiser_conditioned_once_equals_the_concatenated_context_per_step() -> None:
    """``conditioned`` splits each block's context terms into a step part and a cond part computed once;
    that must equal the blocks applied to the concatenated context [step embedding, cond] itself."""
    from ded.models.diffusion.denoiser import sinusoidal_embedding

    torch.manual_seed(0)
    for conditioning in ("concat", "film"):
        denoiser = Denoiser(5, hidden=16, depth=2, conditioning=conditioning, step_embedding=8)
        for parameter in denoiser.parameters():  # no zero output layer: every term counts
            torch.nn.init.normal_(parameter, std=0.3)
        e_k, cond = torch.randn(3, 4, 2), torch.randn(3, 1, 5)
        silu = torch.nn.functional.silu
        predict = denoiser.conditioned(cond)
        for k in (0, 37, T - 1):
            step = denoiser.step_mlp(sinusoidal_embedding(torch.tensor(k), 8))
            context = torch.cat([step.expand(3, 1, 8), cond], dim=-1).expand(3, 4, 13)  # one per sample
            h = denoiser.input(e_k)
            for block in denoiser.blocks:  # the blocks' formulas from their raw layers
                x = silu(block.norm(h))
                if conditioning == "concat":
                    x = block.fc1(torch.cat([x, context], dim=-1))
                else:
                    scale, shift = block.film(context).chunk(2, dim=-1)
                    x = block.fc1(x) * (1 + scale) + shift
                h = h + block.fc2(silu(x))
            expected = denoiser.output(silu(denoiser.output_norm(h)))
            torch.testing.assert_close(predict(e_k, torch.tensor(k)), expected, atol=1e-6, rtol=1e-5)
            torch.testing.assert_close(denoiser(e_k, torch.tensor(k), cond), expected, atol=1e-6, rtol=1e-5)


def test_config_choices_raise() -> None:
    with pytest.raises(ValueError, match="sampler"):
        endpoint_diffusion(DiffusionConfig(sampler="euler"), cond_dim=2)
    with pytest.raises(ValueError, match="ddpm_variance"):
        endpoint_diffusion(DiffusionConfig(ddpm_variance="learned"), cond_dim=2)
    with pytest.raises(ValueError, match="sample_steps"):
        endpoint_diffusion(DiffusionConfig(sample_steps=200), cond_dim=2)


# --- kernel density -----------------------------------------------------------------------------


def test_kde_matches_scipy_where_the_floor_is_inactive() -> None:
    rng = np.random.default_rng(0)
    mixing = np.array([[3.0, 0.0], [1.2, 0.8]])
    offsets = rng.standard_normal((3, 1, 2))
    samples = rng.standard_normal((3, 32, 2)) @ mixing.T + offsets  # (A, M, 2)
    points = rng.standard_normal((3, 7, 2)) * 2.0  # (A, P, 2)
    kde = GaussianKDE(torch.from_numpy(samples), floor=0.1)
    ours = kde.log_prob(torch.from_numpy(points))
    assert ours.shape == (3, 7)
    for a in range(3):
        reference = gaussian_kde(samples[a].T)
        assert np.allclose(kde.covariance[a].numpy(), reference.covariance, rtol=1e-10)
        assert np.allclose(ours[a].numpy(), reference.logpdf(points[a].T), atol=1e-5)
    assert torch.allclose(kde.nll(torch.from_numpy(points)), -ours)


def test_kde_floor_keeps_identical_samples_finite() -> None:
    samples = torch.zeros(2, 32, 2)
    samples[1] += torch.tensor([1.0, -3.0])
    samples[1, :, 1] += torch.linspace(-5, 5, 32)  # spread along y only: x collapses
    kde = GaussianKDE(samples, floor=0.1)
    at_samples = kde.log_prob(samples[:, :2])
    assert bool(torch.isfinite(at_samples).all())
    # identical samples: the kernel is N(0, 0.1^2 I) exactly
    assert torch.allclose(kde.covariance[0], 0.01 * torch.eye(2, dtype=torch.float64))
    expected = -np.log(2 * np.pi * 0.01)
    assert at_samples[0, 0].item() == pytest.approx(expected, rel=1e-6)
    assert kde.covariance[1, 0, 0].item() == pytest.approx(0.01)
    # a per-axis floor, as for standardised samples
    kde_axes = GaussianKDE(samples, floor=torch.tensor([0.2, 0.05]))
    assert torch.allclose(
        kde_axes.covariance[0].diagonal(), torch.tensor([0.04, 0.0025], dtype=torch.float64)
    )
    assert kde.densest_sample().shape == (2, 2)


def test_kde_collinear_samples_stay_finite() -> None:
    line = torch.linspace(-2, 2, 16)
    samples = torch.stack([line, 2 * line], dim=-1)[None]  # (1, 16, 2), correlation exactly 1
    log_density = GaussianKDE(samples, floor=0.1).log_prob(torch.tensor([[[0.0, 0.0], [0.3, 0.0]]]))
    assert bool(torch.isfinite(log_density).all())


# --- training sanity ----------------------------------------------------------------------------


def test_training_recovers_conditional_clusters() -> None:
    """Two clusters chosen by a one-hot condition; both samplers put samples in the right one."""
    torch.manual_seed(0)
    config = DiffusionConfig(hidden=64, depth=2, step_embedding=32)
    model = endpoint_diffusion(config, cond_dim=2)
    centres = torch.tensor([[-2.0, 0.5], [1.5, -1.0]])
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    generator = seeded(0)
    for _ in range(400):
        label = torch.randint(0, 2, (256,), generator=generator)
        cond = torch.nn.functional.one_hot(label, 2).float()  # (256, 2)
        e0 = centres[label] + 0.1 * torch.randn(256, 2, generator=generator)  # (256, 2)
        loss = model.loss(e0, cond, generator=generator)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert loss.item() < 0.2
    for sampler in ("ddim", "ddpm"):
        config.sampler = sampler
        samples = model.sample(torch.eye(2), replace(config, num_samples=64), generator=seeded(1))  # (2, 64, 2)
        assert samples.shape == (2, 64, 2)
        distance = (samples[:, :, None, :] - centres[None, None]).norm(dim=-1)  # (2, 64, 2)
        right = distance.argmin(dim=-1) == torch.arange(2)[:, None]
        assert right.float().mean() > 0.9, sampler
        assert torch.allclose(samples.median(dim=1).values, centres, atol=0.3), sampler
    # a changed sampler: S for DDIM only; a changed schedule is refused
    config.sampler = "ddim"
    generator = seeded(2)
    changed = SamplerChange(num_samples=3, sample_steps=4).apply(config)
    assert model.sample(torch.eye(2), changed, generator=generator).shape == (2, 3, 2)
    config.sampler = "ddpm"
    with pytest.raises(ValueError, match="ddim"):
        model.sample(torch.eye(2), SamplerChange(sample_steps=4).apply(config))
    config.sampler = "euler"
    with pytest.raises(ValueError, match="sampler"):
        model.sample(torch.eye(2), config)
    config.sampler, config.diffusion_steps = "ddim", 50
    with pytest.raises(ValueError, match="diffusion_steps"):
        model.sample(torch.eye(2), config)


def test_whole_future_event_shape_with_the_exact_denoiser() -> None:
    """MID's event shape (the 25-point future flattened to 50): with the exact noise predictor of
    point-mass data, the loss is zero and DDIM and DDPM both land on each condition's own future."""
    t = torch.linspace(0.2, 5.0, 25, dtype=torch.float64)
    centres = torch.stack([torch.stack([0.4 * t, -0.3 * t], -1), torch.stack([-0.4 * t, 0.1 * t**2], -1)])
    centres = centres.flatten(1)  # (2, 50)
    config = DiffusionConfig(sample_steps=10, clip_denoised=0.0)
    model = GaussianDiffusion(config, torch.nn.Identity(), event_shape=(50,))
    model.denoiser = OracleDenoiser(centres, model.schedule)
    label = torch.arange(8) % 2
    cond = torch.nn.functional.one_hot(label, 2).double()
    assert model.loss(centres[label], cond, generator=seeded(0)).item() < 1e-20
    for sampler in ("ddim", "ddpm"):
        config.sampler = sampler
        samples = model.sample(torch.eye(2, dtype=torch.float64), replace(config, num_samples=5), generator=seeded(1))
        assert samples.shape == (2, 5, 50)
        torch.testing.assert_close(samples, centres[:, None].expand(2, 5, 50), atol=1e-6, rtol=0)
