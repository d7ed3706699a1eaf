"""PROTOCOL section 4 metrics and the vehicle bootstrap, checked against hand-computed numbers and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from ded.evaluation.bootstrap import bootstrap_rmse_ci
from ded.evaluation.metrics import (
    CHI2_2DOF_95,
    TrajectoryMetrics,
    horizon_mahalanobis_squared,
    horizon_squared_errors,
    mixture_log_likelihood,
)

STEPS = torch.arange(1, 26, dtype=torch.float64)  # 1..25
HORIZON_IDX = [4, 9, 14, 19, 24]


def _ramp(end_xy: tuple[float, float]) -> torch.Tensor:
    """(25, 2) straight line from the anchor reaching end_xy at step 25 (step s at s/25 of it)."""
    return (STEPS[:, None] / 25.0) * torch.tensor(end_xy, dtype=torch.float64)


def _const(xy: tuple[float, float]) -> torch.Tensor:
    """(25, 2) a constant offset at every step."""
    return torch.tensor(xy, dtype=torch.float64).expand(25, 2).clone()


def _random_batch(t: int, k: int, seed: int, gauss: bool = True) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    batch = {
        "trajectories": torch.randn(t, k, 25, 2, generator=g, dtype=torch.float64) * 3,
        "probs": torch.softmax(torch.randn(t, k, generator=g, dtype=torch.float64), dim=-1),
        "future": torch.randn(t, 25, 2, generator=g, dtype=torch.float64) * 3,
    }
    if gauss:
        batch["sigma"] = 0.5 + 2 * torch.rand(t, k, 25, 2, generator=g, dtype=torch.float64)
        sign = torch.where(torch.rand(t, k, 25, generator=g) < 0.5, -1.0, 1.0).double()
        batch["rho"] = sign * (0.1 + 0.8 * torch.rand(t, k, 25, generator=g, dtype=torch.float64))
    return batch


def _assert_same_result(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if a[key] is None:
            assert b[key] is None
        else:
            np.testing.assert_allclose(a[key], b[key], rtol=1e-12, atol=1e-12, err_msg=key)


# --------------------------------------------------------------------------- RMSE pooling


def test_rmse_pools_squared_errors_over_batches_of_different_sizes() -> None:
    # Batch A: one target whose error at step s is (3, 4) * s / 5, i.e. 5 * h m at horizon h.
    # Batch B: three targets whose error at step s is (1, 0) * s / 5, i.e. 1 * h m at horizon h.
    future_a = torch.zeros(1, 25, 2, dtype=torch.float64) + 7.0  # any ground truth
    traj_a = (future_a + _ramp((15.0, 20.0)))[:, None]  # (1, 1, 25, 2): error (3, 4) at 5 steps
    future_b = torch.full((3, 25, 2), -2.0, dtype=torch.float64)
    traj_b = (future_b + _ramp((5.0, 0.0)))[:, None]  # (3, 1, 25, 2)
    probs_a, probs_b = torch.ones(1, 1), torch.ones(3, 1)

    metric = TrajectoryMetrics()
    metric.update(traj_a, probs_a, future_a)
    metric.update(traj_b, probs_b, future_b)
    out = metric.compute()

    # pooled: sqrt((25 h^2 + 3 * 1 h^2) / 4) = sqrt(7) h; mean of per-batch RMSEs would be 3 h.
    for h, value in enumerate(out["rmse_m"], start=1):
        assert value == pytest.approx(math.sqrt(7.0) * h, rel=1e-12)
        assert value != pytest.approx(3.0 * h, rel=1e-3)
    # ADE: A has mean_s 5 s / 5 = 13, B has 13 / 5 = 2.6 each -> (13 + 3 * 2.6) / 4 = 5.2
    assert out["ade_m"] == pytest.approx(5.2, rel=1e-12)
    # FDE: A 25, B 5 each -> (25 + 15) / 4 = 10
    assert out["fde_m"] == pytest.approx(10.0, rel=1e-12)
    assert out["min_ade_m"] == pytest.approx(5.2, rel=1e-12)  # K = 1: best-of-1 is the one mode
    assert out["min_fde_m"] == pytest.approx(10.0, rel=1e-12)
    assert out["mr_2m"] == pytest.approx(1.0)  # FDEs 25 and 5 are all above 2 m
    assert out["k"] == 1
    assert out["n_targets"] == 4
    assert out["nll"] is None


def test_horizon_squared_errors_are_what_the_metric_pools() -> None:
    batch = _random_batch(37, 4, seed=3, gauss=False)
    sq = horizon_squared_errors(batch["trajectories"], batch["probs"], batch["future"])
    assert sq.shape == (37, 5) and sq.dtype == torch.float64
    best = batch["probs"].argmax(-1)
    expected = (
        (
            batch["trajectories"][torch.arange(37), best][:, HORIZON_IDX]
            - batch["future"][:, HORIZON_IDX]
        )
        .square()
        .sum(-1)
    )
    torch.testing.assert_close(sq, expected)
    metric = TrajectoryMetrics()
    metric.update(**batch)
    np.testing.assert_allclose(metric.compute()["rmse_m"], sq.mean(0).sqrt().numpy(), rtol=1e-12)


# --------------------------------------------------------------------------- most likely vs best-of-K


def test_most_likely_mode_for_rmse_ade_fde_and_best_of_k_for_min_metrics() -> None:
    future = torch.stack([_const((1.0, -3.0)), _const((0.0, 10.0))])  # (2, 25, 2)
    # target 0: most likely mode (p = 0.5) is 3 m off, a less likely one (p = 0.3) is 1 m off.
    modes0 = [_const((3.0, 0.0)), _const((0.0, 1.0)), _const((0.0, 5.0))]
    probs0 = [0.5, 0.3, 0.2]
    # target 1: most likely (p = 0.6) is 4 m off; mode 0 is 2.5 m off; mode 2 ramps to 3 m off.
    modes1 = [_const((2.5, 0.0)), _const((4.0, 0.0)), _ramp((0.0, 3.0))]
    probs1 = [0.1, 0.6, 0.3]
    traj = (
        torch.stack([torch.stack(modes0), torch.stack(modes1)]) + future[:, None]
    )  # (2, 3, 25, 2)
    probs = torch.tensor([probs0, probs1], dtype=torch.float64)

    metric = TrajectoryMetrics()
    metric.update(traj, probs, future)
    out = metric.compute()

    # most likely errors 3 and 4 at every step: RMSE sqrt((9 + 16) / 2), ADE = FDE = 3.5
    for value in out["rmse_m"]:
        assert value == pytest.approx(math.sqrt(12.5), rel=1e-12)
    assert out["ade_m"] == pytest.approx(3.5, rel=1e-12)
    assert out["fde_m"] == pytest.approx(3.5, rel=1e-12)
    # best-of-K: target 0 minADE = minFDE = 1; target 1 minADE = min(2.5, 4, 3 * 13 / 25) = 1.56,
    # minFDE = min(2.5, 4, 3) = 2.5 (a miss at 2 m); target 0 is not a miss.
    assert out["min_ade_m"] == pytest.approx((1.0 + 1.56) / 2, rel=1e-12)
    assert out["min_fde_m"] == pytest.approx((1.0 + 2.5) / 2, rel=1e-12)
    assert out["mr_2m"] == pytest.approx(0.5)
    assert out["k"] == 3
    # best-of-K would have given a clearly smaller RMSE at 5 s: sqrt((1 + 6.25) / 2)
    assert out["rmse_m"][4] > math.sqrt((1.0 + 6.25) / 2) + 1.0


def test_ties_pick_the_first_mode_like_prediction() -> None:
    future = torch.zeros(1, 25, 2)
    traj = torch.stack([_const((1.0, 0.0)), _const((5.0, 0.0))])[None].float()  # (1, 2, 25, 2)
    sq = horizon_squared_errors(traj, torch.tensor([[0.5, 0.5]]), future)
    torch.testing.assert_close(sq, torch.ones(1, 5, dtype=torch.float64))


# --------------------------------------------------------------------------- NLL


def _scipy_nll(batch: dict[str, torch.Tensor]) -> float:
    traj, probs, future = (
        batch["trajectories"].numpy(),
        batch["probs"].numpy(),
        batch["future"].numpy(),
    )
    sigma, rho = batch["sigma"].numpy(), batch["rho"].numpy()
    t, k = probs.shape
    total = 0.0
    for i in range(t):
        for h in HORIZON_IDX:
            logs = []
            for j in range(k):
                sx, sy = sigma[i, j, h]
                r = rho[i, j, h]
                cov = np.array([[sx * sx, r * sx * sy], [r * sx * sy, sy * sy]])
                logs.append(
                    np.log(probs[i, j])
                    + multivariate_normal(traj[i, j, h], cov).logpdf(future[i, h])
                )
            total -= logsumexp(logs)
    return total / (t * len(HORIZON_IDX))


@pytest.mark.parametrize("k", [1, 3])
def test_nll_matches_scipy_mixture(k: int) -> None:
    batch = _random_batch(6, k, seed=10 + k)
    assert (batch["rho"].abs() >= 0.1).all() and (
        batch["rho"] < 0
    ).any()  # correlation is really exercised
    metric = TrajectoryMetrics()
    metric.update(**batch)
    assert metric.compute()["nll"] == pytest.approx(_scipy_nll(batch), abs=1e-6)


def test_nll_single_gaussian_by_hand() -> None:
    # one target, one mode: y - mu = (1, 2), sx = 1, sy = 2, rho = 0.5 at every step
    future = torch.zeros(1, 25, 2, dtype=torch.float64)
    traj = -_const((1.0, 2.0))[None, None]
    sigma = _const((1.0, 2.0))[None, None]
    rho = torch.full((1, 1, 25), 0.5, dtype=torch.float64)
    # z = (1, 1); quad = (1 - 2 * 0.5 + 1) / 0.75 = 4 / 3
    expected = math.log(2 * math.pi) + math.log(2.0) + 0.5 * math.log(0.75) + 0.5 * 4 / 3
    metric = TrajectoryMetrics()
    metric.update(traj, torch.ones(1, 1), future, sigma, rho)
    assert metric.compute()["nll"] == pytest.approx(expected, abs=1e-12)


def test_nll_is_finite_far_from_every_mode() -> None:
    batch = _random_batch(3, 3, seed=5)
    batch["future"] = batch["future"] + 1e4  # densities underflow to 0 without logsumexp
    batch["sigma"] = batch["sigma"] * 0.01
    log_lik = mixture_log_likelihood(**batch)
    assert torch.isfinite(log_lik).all()
    assert log_lik.shape == (3, 5)


def test_nll_zero_probability_mode_is_ignored() -> None:
    batch = _random_batch(4, 2, seed=8)
    batch["probs"] = torch.tensor([[1.0, 0.0]] * 4, dtype=torch.float64)
    single = {key: (v[:, :1] if key != "future" else v) for key, v in batch.items()}
    torch.testing.assert_close(mixture_log_likelihood(**batch), mixture_log_likelihood(**single))


# --------------------------------------------------------------------------- 95 % ellipse coverage


def _at_radius(mu: torch.Tensor, sd: tuple[float, float], rho: float, u: torch.Tensor) -> torch.Tensor:
    """mu + L u with L the Cholesky factor of the covariance: a point at Mahalanobis distance |u|."""
    sx, sy = sd
    chol = torch.tensor([[sx, 0.0], [rho * sy, sy * math.sqrt(1 - rho * rho)]], dtype=torch.float64)
    return mu + u @ chol.T


def test_coverage_ellipse_exact_just_inside_and_just_outside() -> None:
    # two targets, two modes; mode 1 is the most likely. sx = 2, sy = 0.5, rho = 0.6 (a tilted ellipse).
    # The targets sit on the 95 % ellipse of mode 1 scaled by 0.999 (inside) or 1.001 (outside),
    # in directions where the correlation matters (the axis-aligned ellipse would say the opposite).
    sd, r = (2.0, 0.5), 0.6
    radius = math.sqrt(CHI2_2DOF_95)
    direction = torch.tensor([1.0, -1.0], dtype=torch.float64) / math.sqrt(2)
    inside = [True, False, True, False, True]  # target 0 at 1..5 s
    mu = torch.tensor([3.0, 40.0], dtype=torch.float64)
    future = torch.zeros(2, 25, 2, dtype=torch.float64)
    for h, is_in in zip(HORIZON_IDX, inside, strict=True):
        scale = 0.999 if is_in else 1.001
        future[0, h] = _at_radius(mu, sd, r, direction * radius * scale)
        future[1, h] = _at_radius(mu, sd, r, -direction.flip(0) * radius * (2.0 - scale))  # the other way
    traj = torch.stack([torch.zeros(25, 2, dtype=torch.float64), mu.expand(25, 2)])[None].repeat(2, 1, 1, 1)
    probs = torch.tensor([[0.3, 0.7], [0.3, 0.7]], dtype=torch.float64)
    sigma = torch.tensor(sd, dtype=torch.float64).expand(2, 2, 25, 2).clone()
    sigma[:, 0] = 100.0  # the less likely mode would cover every target: it must not be used
    rho = torch.full((2, 2, 25), r, dtype=torch.float64)

    d2 = horizon_mahalanobis_squared(traj, probs, sigma, rho, future)  # (2, 5)
    scales = torch.tensor([0.999 if is_in else 1.001 for is_in in inside], dtype=torch.float64)
    torch.testing.assert_close(d2[0], CHI2_2DOF_95 * scales.square(), rtol=1e-12, atol=0)
    torch.testing.assert_close(d2[1], CHI2_2DOF_95 * (2.0 - scales).square(), rtol=1e-12, atol=0)
    cov = np.array([[sd[0] ** 2, r * sd[0] * sd[1]], [r * sd[0] * sd[1], sd[1] ** 2]])
    by_scipy = -2 * (multivariate_normal(mu.numpy(), cov).logpdf(future[0, HORIZON_IDX].numpy())
                     - multivariate_normal(mu.numpy(), cov).logpdf(mu.numpy()))
    np.testing.assert_allclose(d2[0].numpy(), by_scipy, rtol=1e-10)
    # without the correlation the first target would be inside at every horizon (d^2 about 3.1)
    assert (horizon_mahalanobis_squared(traj, probs, sigma, rho * 0, future)[0] < 0.6 * CHI2_2DOF_95).all()

    metric = TrajectoryMetrics()
    metric.update(traj, probs, future, sigma, rho)
    out = metric.compute()
    assert out["coverage95"] == [0.5] * 5  # target 0 inside at 1, 3, 5 s, target 1 at 2, 4 s
    metric = TrajectoryMetrics()
    metric.update(traj[:1], probs[:1], future[:1], sigma[:1], rho[:1])
    assert metric.compute()["coverage95"] == [1.0 if is_in else 0.0 for is_in in inside]
    assert CHI2_2DOF_95 == pytest.approx(5.991464547, abs=1e-9)


def test_coverage_of_a_calibrated_gaussian_is_095_and_of_an_overconfident_one_is_lower() -> None:
    g = torch.Generator().manual_seed(0)
    t = 20_000
    mu = torch.randn(t, 1, 25, 2, generator=g, dtype=torch.float64) * 5
    sigma = 0.2 + 3 * torch.rand(t, 1, 25, 2, generator=g, dtype=torch.float64)
    rho = 1.8 * torch.rand(t, 1, 25, generator=g, dtype=torch.float64) - 0.9
    u = torch.randn(t, 25, 2, generator=g, dtype=torch.float64)  # standard normal -> N(mu, Sigma) by L u
    sx, sy, r = sigma[:, 0, :, 0], sigma[:, 0, :, 1], rho[:, 0]
    future = mu[:, 0] + torch.stack([sx * u[..., 0], sy * (r * u[..., 0] + (1 - r * r).sqrt() * u[..., 1])], -1)
    metric = TrajectoryMetrics()
    metric.update(mu, torch.ones(t, 1, dtype=torch.float64), future, sigma, rho)
    # binomial standard error sqrt(0.95 * 0.05 / 20000) = 0.0015: 0.006 is four of them
    np.testing.assert_allclose(metric.compute()["coverage95"], [0.95] * 5, atol=0.006)
    metric = TrajectoryMetrics()  # sigma halved: P(d^2 <= 5.991 / 4) = 1 - exp(-5.991 / 8) = 0.527
    metric.update(mu, torch.ones(t, 1, dtype=torch.float64), future, sigma / 2, rho)
    np.testing.assert_allclose(metric.compute()["coverage95"], [1 - math.exp(-CHI2_2DOF_95 / 8)] * 5, atol=0.015)


def test_coverage_is_none_without_gaussians_and_nan_without_targets() -> None:
    metric = TrajectoryMetrics()
    metric.update(**_random_batch(4, 2, seed=3, gauss=False))
    assert metric.compute()["coverage95"] is None
    empty = TrajectoryMetrics()
    empty.update(**{key: v[:0] for key, v in _random_batch(4, 2, seed=3).items()})
    assert all(math.isnan(v) for v in empty.compute()["coverage95"])


def test_coverage_pools_targets_over_updates() -> None:
    # batch a: 1 target inside at every horizon; batch b: 3 targets outside everywhere.
    # Pooled over targets 1 / 4 = 0.25 (a mean of the two batches' shares would say 0.5).
    def batch(t: int, offset_sd: float) -> dict[str, torch.Tensor]:
        return {"trajectories": torch.zeros(t, 1, 25, 2, dtype=torch.float64),
                "probs": torch.ones(t, 1, dtype=torch.float64),
                "future": torch.full((t, 25, 2), offset_sd, dtype=torch.float64),
                "sigma": torch.ones(t, 1, 25, 2, dtype=torch.float64),
                "rho": torch.full((t, 1, 25), -0.3, dtype=torch.float64)}

    a, b = batch(1, 0.5), batch(3, 4.0)
    two = TrajectoryMetrics()
    two.update(**a)
    two.update(**b)
    one = TrajectoryMetrics()
    one.update(**{key: torch.cat([a[key], b[key]]) for key in a})
    assert two.compute()["coverage95"] == one.compute()["coverage95"] == [0.25] * 5
    left, right = TrajectoryMetrics(), TrajectoryMetrics()
    left.update(**a)
    right.update(**b)
    left.merge_state(right)
    assert left.compute()["coverage95"] == [0.25] * 5
    assert left.covered_sum.dtype == torch.float64 and left.covered_sum.tolist() == [1.0] * 5


# --------------------------------------------------------------------------- errors


def test_mixing_batches_with_and_without_gaussians_raises() -> None:
    metric = TrajectoryMetrics()
    metric.update(**_random_batch(3, 2, seed=1, gauss=True))
    with pytest.raises(ValueError, match="mix"):
        metric.update(**_random_batch(3, 2, seed=2, gauss=False))
    other = TrajectoryMetrics()
    other.update(**_random_batch(3, 2, seed=2, gauss=False))
    with pytest.raises(ValueError, match="mix"):
        other.update(**_random_batch(3, 2, seed=1, gauss=True))
    # a mix that only meets after merging (as after a DDP sync) is caught by compute
    metric.merge_state(other)
    with pytest.raises(ValueError, match="mix"):
        metric.compute()


def test_invalid_inputs_raise() -> None:
    batch = _random_batch(3, 2, seed=1)
    with pytest.raises(ValueError, match="together"):
        TrajectoryMetrics().update(
            batch["trajectories"], batch["probs"], batch["future"], sigma=batch["sigma"]
        )
    with pytest.raises(ValueError, match="probs"):
        TrajectoryMetrics().update(batch["trajectories"], batch["probs"][:, :1], batch["future"])
    with pytest.raises(ValueError, match="future"):
        TrajectoryMetrics().update(batch["trajectories"], batch["probs"], batch["future"][:, :24])
    with pytest.raises(ValueError, match="rho"):
        TrajectoryMetrics().update(**{**batch, "rho": torch.ones_like(batch["rho"])})
    metric = TrajectoryMetrics()
    metric.update(**_random_batch(3, 2, seed=1, gauss=False))
    with pytest.raises(ValueError, match="same number of modes"):
        metric.update(**_random_batch(3, 4, seed=1, gauss=False))


def test_float32_inputs_accumulate_in_float64() -> None:
    batch = _random_batch(20, 3, seed=4)
    m64, m32 = TrajectoryMetrics(), TrajectoryMetrics()
    m64.update(**batch)
    m32.update(**{key: v.float() for key, v in batch.items()})
    assert m32.sq_err_sum.dtype == torch.float64
    a, b = m64.compute(), m32.compute()
    np.testing.assert_allclose(a["rmse_m"], b["rmse_m"], rtol=1e-5)
    assert a["nll"] == pytest.approx(b["nll"], rel=1e-5)


# --------------------------------------------------------------------------- state sums / merging


@pytest.mark.parametrize("gauss", [True, False])
def test_two_updates_and_merged_metrics_equal_one_update_on_the_concatenation(gauss: bool) -> None:
    a = _random_batch(5, 3, seed=20, gauss=gauss)
    b = _random_batch(11, 3, seed=21, gauss=gauss)
    cat = {key: torch.cat([a[key], b[key]]) for key in a}

    whole = TrajectoryMetrics()
    whole.update(**cat)
    expected = whole.compute()

    two = TrajectoryMetrics()
    two.update(**a)
    two.update(**b)
    _assert_same_result(two.compute(), expected)

    left, right = TrajectoryMetrics(), TrajectoryMetrics()
    left.update(**a)
    right.update(**b)
    left.merge_state(right)
    _assert_same_result(left.compute(), expected)
    assert expected["n_targets"] == 16 and (expected["nll"] is None) != gauss
    assert (expected["coverage95"] is None) != gauss


def test_every_state_reduces_by_sum_except_k() -> None:
    metric = TrajectoryMetrics()
    for name, fx in metric._reductions.items():
        expected = "max" if name == "k_max" else "sum"
        assert getattr(fx, "__name__", "").endswith(expected), (name, fx)


def test_reset_and_empty_batches() -> None:
    metric = TrajectoryMetrics()
    batch = _random_batch(4, 2, seed=1, gauss=False)
    metric.update(**batch)
    metric.update(**{key: v[:0] for key, v in batch.items()})  # zero targets change nothing
    first = metric.compute()
    metric.reset()
    metric.update(**batch)
    _assert_same_result(metric.compute(), first)


# --------------------------------------------------------------------------- bootstrap


def test_bootstrap_resamples_vehicles_not_anchors() -> None:
    rng = np.random.default_rng(0)
    n_vehicles, anchors = 6, 200
    levels = np.array([0.5, 1.0, 2.0, 3.0, 5.0, 8.0])  # each vehicle's own error level
    # neighbouring anchors of one vehicle: almost the same squared error
    se = (
        levels[:, None, None] * (1 + 0.01 * rng.standard_normal((n_vehicles, anchors, 5)))
    ).reshape(-1, 5)
    vehicles = np.repeat(np.arange(n_vehicles) * 7 + 100, anchors)  # arbitrary integer ids
    by_vehicle = bootstrap_rmse_ci(se, vehicles, n_boot=1000, seed=3)
    by_anchor = bootstrap_rmse_ci(se, np.arange(len(se)), n_boot=1000, seed=3)
    assert by_vehicle.shape == (5, 2)
    point = np.sqrt(se.mean(axis=0))
    assert (by_vehicle[:, 0] <= point).all() and (point <= by_vehicle[:, 1]).all()
    width_vehicle = by_vehicle[:, 1] - by_vehicle[:, 0]
    width_anchor = by_anchor[:, 1] - by_anchor[:, 0]
    assert (width_vehicle > 5 * width_anchor).all()
    np.testing.assert_array_equal(bootstrap_rmse_ci(se, vehicles, n_boot=1000, seed=3), by_vehicle)
    assert not np.array_equal(bootstrap_rmse_ci(se, vehicles, n_boot=1000, seed=4), by_vehicle)


def test_bootstrap_two_vehicles_hits_the_single_vehicle_rmses() -> None:
    # With 2 vehicles a replicate is AA, AB, BA or BB (1/4 each): the 2.5 % and 97.5 % points of
    # 1000 replicates are the single-vehicle RMSEs sqrt(sum / count) exactly.
    se = np.array([[1.0] * 5, [3.0] * 5, [16.0] * 5, [16.0] * 5, [25.0] * 5])
    keys = np.array([4, 4, 9, 9, 9])
    ci = bootstrap_rmse_ci(se, keys, n_boot=1000, seed=0)
    np.testing.assert_allclose(ci[:, 0], math.sqrt(2.0))  # vehicle 4: (1 + 3) / 2
    np.testing.assert_allclose(ci[:, 1], math.sqrt(19.0))  # vehicle 9: (16 + 16 + 25) / 3


def test_bootstrap_single_vehicle_has_zero_width() -> None:
    se = np.random.default_rng(1).random((50, 5))
    ci = bootstrap_rmse_ci(se, np.full(50, 17), n_boot=200, seed=0)
    np.testing.assert_allclose(ci[:, 0], ci[:, 1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(ci[:, 0], np.sqrt(se.mean(axis=0)), rtol=1e-12)


def test_bootstrap_does_not_depend_on_chunking(monkeypatch: pytest.MonkeyPatch) -> None:
    import ded.evaluation.bootstrap as bootstrap

    rng = np.random.default_rng(2)
    se, keys = rng.random((300, 5)), rng.integers(0, 40, 300)
    whole = bootstrap_rmse_ci(se, keys, n_boot=100, seed=5)
    monkeypatch.setattr(bootstrap, "_CHUNK_ELEMENTS", 40 * 7)  # 7 replicates per chunk
    np.testing.assert_allclose(bootstrap_rmse_ci(se, keys, n_boot=100, seed=5), whole, rtol=1e-12)


def test_bootstrap_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        bootstrap_rmse_ci(np.zeros((0, 5)), np.zeros(0))
    with pytest.raises(ValueError):
        bootstrap_rmse_ci(np.zeros((3, 5)), np.zeros(4))
    with pytest.raises(ValueError):
        bootstrap_rmse_ci(np.zeros((3, 5)), np.zeros(3), level=1.0)
