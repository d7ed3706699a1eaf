"""The `cv-kalman` baseline: contract, exact CV limit, masking, fitting, state_dict round trip."""

from __future__ import annotations

import io
import math

import pytest
import torch

from ded.data.batch import Batch
from ded.errors import DedError
from ded.models.baselines.cv_kalman import CVKalman
from ded.units import FUTURE_POINTS, HISTORY_POINTS, HORIZON_STEPS, STEP_DT_S

HORIZON_INDICES = [step - 1 for step in HORIZON_STEPS]


def make_batch(history, future, history_valid=None, partition=0) -> Batch:
    """A Batch from history (B, N, 16, 2) and future (B, N, 25, 2); every agent is a target."""
    b, n = history.shape[:2]
    if history_valid is None:
        history_valid = torch.ones(b, n, HISTORY_POINTS, dtype=torch.bool)
    full = history_valid.all(dim=-1)
    return Batch(
        history=history.float(),
        history_valid=history_valid,
        future=future.float(),
        future_valid=torch.ones(b, n, FUTURE_POINTS, dtype=torch.bool),
        position=torch.zeros(b, n, 2),
        scene_origin=torch.zeros(b, 2, dtype=torch.float64),
        agent_valid=torch.ones(b, n, dtype=torch.bool),
        is_target=full,
        partition=torch.full((b, n), partition, dtype=torch.int64),
        lane_id=torch.full((b, n), -1, dtype=torch.int64),
        vehicle_id=torch.arange(b * n).reshape(b, n),
        track=torch.arange(b * n).reshape(b, n),
        recording=torch.zeros(b, dtype=torch.int64),
        frame=torch.arange(b),
    )


def step_times_s(points: int, start: int) -> torch.Tensor:
    return (torch.arange(points, dtype=torch.float64) + start) * STEP_DT_S


def constant_velocity_batch(velocity_m_s=((0.4, 27.0), (-0.2, 12.0), (0.0, 31.5))) -> Batch:
    """Exact constant-velocity motion, one scene, relative to the anchor (history index 15)."""
    v = torch.tensor(velocity_m_s, dtype=torch.float64)  # (N, 2)
    history = step_times_s(HISTORY_POINTS, -(HISTORY_POINTS - 1))[None, :, None] * v[:, None]
    future = step_times_s(FUTURE_POINTS, 1)[None, :, None] * v[:, None]
    return make_batch(history[None], future[None])


def synthetic_tracks(num_scenes, num_agents, q_m2_s3, r_m2, seed=0) -> Batch:
    """White-noise-acceleration motion (exactly discretised) observed with white noise r_m2."""
    gen = torch.Generator().manual_seed(seed)
    dt, steps = STEP_DT_S, HISTORY_POINTS + FUTURE_POINTS
    shape = (num_scenes, num_agents, 2)
    velocity = torch.randn(shape, generator=gen, dtype=torch.float64) * torch.tensor(
        [0.5, 4.0], dtype=torch.float64
    )
    velocity = velocity + torch.tensor([0.0, 25.0], dtype=torch.float64)
    position = torch.zeros(shape, dtype=torch.float64)
    cov = max(q_m2_s3, 1e-30) * torch.tensor(
        [[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]], dtype=torch.float64
    )
    chol = torch.linalg.cholesky(cov)
    points = []
    for _ in range(steps):
        points.append(position)
        noise = (
            torch.randn(*shape, 2, generator=gen, dtype=torch.float64) @ chol.T
        )  # (B, N, 2, [p, v])
        position, velocity = position + dt * velocity + noise[..., 0], velocity + noise[..., 1]
    track = torch.stack(points, dim=2)  # (B, N, 41, 2)
    measured = track + math.sqrt(r_m2) * torch.randn(
        track.shape, generator=gen, dtype=torch.float64
    )
    relative = measured - measured[:, :, HISTORY_POINTS - 1 : HISTORY_POINTS]
    return make_batch(relative[:, :, :HISTORY_POINTS], relative[:, :, HISTORY_POINTS:])


def horizon_nll(prediction, batch: Batch) -> float:
    """Mean bivariate Gaussian NLL (rho = 0) of the true future at 1..5 s over the targets."""
    mask = batch.target_mask("all")
    mean = prediction.trajectories[mask][:, 0, HORIZON_INDICES].double()  # (T, 5, 2)
    sigma = prediction.sigma[mask][:, 0, HORIZON_INDICES].double()
    truth = batch.future[mask][:, HORIZON_INDICES].double()
    nll = torch.log(2 * math.pi * sigma**2) / 2 + ((truth - mean) / sigma) ** 2 / 2
    return float(nll.sum(dim=-1).mean())


def test_contract_shapes_probs_and_growing_sigma():
    batch = synthetic_tracks(3, 4, q_m2_s3=0.5, r_m2=0.04)
    pred = CVKalman().predict(batch)
    assert pred.trajectories.shape == (3, 4, 1, FUTURE_POINTS, 2)
    assert pred.probs.shape == (3, 4, 1) and pred.sigma.shape == (3, 4, 1, FUTURE_POINTS, 2)
    assert pred.rho.shape == (3, 4, 1, FUTURE_POINTS)
    assert pred.num_modes == 1
    assert torch.allclose(pred.probs.sum(dim=-1), torch.ones(3, 4))
    for tensor in (pred.trajectories, pred.probs, pred.sigma, pred.rho):
        assert tensor.dtype == batch.history.dtype and torch.isfinite(tensor).all()
    assert (pred.sigma > 0).all() and (pred.rho == 0).all()
    assert (pred.sigma.diff(dim=3) > 0).all()  # uncertainty grows with the horizon
    assert CVKalman.name == "cv-kalman"


def test_noise_free_constant_velocity_is_extrapolated_exactly():
    batch = constant_velocity_batch()
    pred = CVKalman(q_x=0.1, q_y=1.0, r_x=1e-6, r_y=1e-6).predict(batch)
    assert torch.allclose(
        pred.trajectories[:, :, 0].double(), batch.future.double(), atol=1e-4, rtol=0
    )


def test_masked_history_points_are_ignored():
    batch = synthetic_tracks(2, 5, q_m2_s3=0.5, r_m2=0.04, seed=1)
    valid = batch.history_valid.clone()
    valid[0, 0, :6] = False  # late start
    valid[0, 1, 3:9] = False  # gap
    valid[1, 2, ::2] = False  # every other point
    valid[1, 3, :-1] = False  # only the anchor
    valid[1, 4] = False  # no valid point at all (a padding-like agent)
    clean = make_batch(batch.history * valid[..., None], batch.future, valid)
    garbage_history = batch.history.clone()
    garbage_history[~valid] = torch.tensor([1e6, float("nan")])
    garbage = make_batch(garbage_history, batch.future, valid)
    model = CVKalman()
    a, b = model.predict(clean), model.predict(garbage)
    for x, y in ((a.trajectories, b.trajectories), (a.sigma, b.sigma), (a.probs, b.probs)):
        assert torch.isfinite(y).all()
        assert torch.equal(x, y)
    # A gap makes the prediction less certain than the full history does.
    full = model.predict(batch)
    assert (a.sigma[0, 1] > full.sigma[0, 1]).all()


def test_fit_recovers_measurement_noise_and_lowers_nll():
    r_true = 0.04
    batch = synthetic_tracks(40, 50, q_m2_s3=0.01, r_m2=r_true, seed=2)
    default = CVKalman()
    fitted = CVKalman.fit([batch])
    info = fitted.describe()
    assert info["fitted"] and info["fit_partition"] == "train" and info["fit_num_targets"] == 2000
    for axis in ("x", "y"):
        assert r_true / 2 < info[f"r_{axis}_m2"] < r_true * 2, info
        assert 0.01 / 3 < info[f"q_{axis}_m2_s3"] < 0.01 * 3, info
    assert info["fit_on_bound"] == []
    nll_fitted = horizon_nll(fitted.predict(batch), batch)
    assert nll_fitted < horizon_nll(default.predict(batch), batch)
    # The moment-based objective is the NLL of the forward pass (float32 outputs: loose tolerance).
    assert info["fit_nll"] == pytest.approx(nll_fitted, abs=1e-3)


def test_fit_uses_only_the_partition_and_max_targets():
    train = synthetic_tracks(4, 5, q_m2_s3=0.1, r_m2=0.04, seed=3)
    val = synthetic_tracks(4, 5, q_m2_s3=0.1, r_m2=0.04, seed=4)
    val.partition.fill_(1)
    assert CVKalman.fit([train, val]).describe()["fit_num_targets"] == 20
    assert (
        CVKalman.fit([train, val], partition="val", max_targets=7).describe()["fit_num_targets"]
        == 7
    )
    assert CVKalman.fit([train, val], partition="all").describe()["fit_partition"] == "all"
    with pytest.raises(DedError, match="no test targets"):
        CVKalman.fit([train, val], partition="test")


def test_fit_on_exact_constant_velocity_hits_the_lower_bounds(recwarn):
    batch = synthetic_tracks(10, 10, q_m2_s3=0.0, r_m2=0.0, seed=6)
    info = CVKalman.fit([batch]).describe()
    expected = {f"{p}_{a}_{u} (lower)" for a in "xy" for p, u in (("q", "m2_s3"), ("r", "m2"))}
    assert set(info["fit_on_bound"]) == expected
    # q on a bound is warned about; r on its lower bound (1 mm std) is not.
    messages = [str(w.message) for w in recwarn if "cv-kalman" in str(w.message)]
    assert sorted(messages) == [
        f"cv-kalman fit: q_{a}_m2_s3 (lower) is on its search bound" for a in "xy"
    ]


def test_unfitted_describe_and_bad_parameters():
    info = CVKalman(q_x=0.2, q_y=2.0, r_x=0.1, r_y=0.3).describe()
    assert not info["fitted"] and info["fit_num_targets"] == 0 and info["fit_nll"] is None
    assert (info["q_x_m2_s3"], info["q_y_m2_s3"], info["r_x_m2"], info["r_y_m2"]) == (
        0.2,
        2.0,
        0.1,
        0.3,
    )
    with pytest.raises(ValueError):
        CVKalman(r_x=0.0)


def test_state_dict_round_trip_reproduces_output():
    batch = synthetic_tracks(5, 6, q_m2_s3=0.2, r_m2=0.02, seed=5)
    fitted = CVKalman.fit([batch])
    buffer = io.BytesIO()
    torch.save(fitted.state_dict(), buffer)
    buffer.seek(0)
    restored = CVKalman()
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    a, b = fitted.predict(batch), restored.predict(batch)
    assert torch.equal(a.trajectories, b.trajectories) and torch.equal(a.sigma, b.sigma)
    assert restored.describe() == fitted.describe()
