"""The idm baseline: the rollout function, the least squares, the model's fit, checkpoint and command line."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from helpers import short_latency_run

from ded.cli import main
from ded.config import load_config
from ded.data.scenes import SceneDataset, scene_loader
from ded.errors import DedError
from ded.models.baselines.idm import IDMConfig, IDMRollout, SceneState
from ded.models.baselines.idm_fit import FitRows, fit_population
from ded.models.baselines.idm_rollout import (
    FRONT_RULES,
    IDMParams,
    idm_acceleration,
    idm_rollout,
    leaders,
)
from ded.models.checkpoint import load_model, save_checkpoint

PARAMS = IDMParams(desired_speed=np.array(25.0), time_headway=np.array(1.0), jam_gap=np.array(2.0),
                   max_accel=np.array(1.0), comfort_decel=np.array(1.5))
TINY = IDMConfig(max_fit_rows=5_000, min_class_rows=500, front_rules=["hold", "free"], speed_windows=[2],
                 shrinks=[0.0, 1.0], rollout_fit_scenes=20)


def _params(n: int) -> IDMParams:
    return IDMParams(*(np.full(n, float(getattr(PARAMS, name))) for name in
                       ("desired_speed", "time_headway", "jam_gap", "max_accel", "comfort_decel")))


def test_a_lone_agent_holds_its_speed_or_drives_free():
    start = np.array([[1.5, 100.0]])
    held = idm_rollout(start, np.array([[0.3, 12.0]]), np.array([2]), np.array([4.5]), _params(1), front="hold")
    assert held.shape == (1, 25, 2)
    np.testing.assert_allclose(held[0, :, 1], 100.0 + 12.0 * np.arange(1, 26) * 0.2)
    np.testing.assert_allclose(held[0, :, 0], 1.5)  # lateral positions are kept
    free = idm_rollout(start, np.array([[0.0, 12.0]]), np.array([2]), np.array([4.5]), _params(1), front="free")
    speed = np.diff(free[0, :, 1]) / 0.2
    assert (np.diff(speed) > 0).all() and speed[-1] < 25.0  # accelerating towards v0 = 25 m/s


def test_a_follower_stops_behind_a_stopped_leader_and_other_lanes_and_scenes_do_not_interact():
    # a stopped leader at 100 m (rear at 95.5 m), a follower at 60 m doing 15 m/s in its lane; the same
    # pair's follower in the lane beside it and in another scene drives as if alone
    positions = np.array([[0.0, 100.0], [0.0, 60.0], [3.7, 60.0], [0.0, 60.0]])
    velocities = np.array([[0.0, 0.0], [0.0, 15.0], [0.0, 15.0], [0.0, 15.0]])
    lanes, scene = np.array([1, 1, 2, 1]), np.array([0, 0, 0, 1])
    path = idm_rollout(positions, velocities, lanes, np.full(4, 4.5), _params(4), steps=200, record_every=10,
                       scene=scene)  # 20 s
    follower = path[1, :, 1]
    assert (follower <= 95.5 + 1e-9).all() and follower[-1] > 95.5 - 2.0 - 2.0  # stops near s0 = 2 m behind
    assert (np.diff(follower) >= -1e-12).all()  # never reverses
    np.testing.assert_allclose(path[0, :, 1], 100.0)  # the stopped leader holds (nobody ahead of it)
    np.testing.assert_allclose(path[2, :, 1], 60.0 + 15.0 * np.arange(1, 21))  # the other lane: alone
    np.testing.assert_allclose(path[3, :, 1], path[2, :, 1])  # the other scene: alone


def test_leaders_match_a_pairwise_reference():
    rng = np.random.default_rng(0)
    n = 60
    scene, lanes, y = rng.integers(0, 3, n), rng.integers(1, 4, n), rng.uniform(0, 200, n)
    found = leaders(scene, lanes, y)
    for i in range(n):
        ahead = [j for j in range(n) if scene[j] == scene[i] and lanes[j] == lanes[i] and y[j] > y[i]]
        assert found[i] == (min(ahead, key=lambda j: y[j]) if ahead else -1)


def test_least_squares_recovers_the_parameters_that_made_the_accelerations():
    rng = np.random.default_rng(0)
    n = 6_000
    speed, gap = rng.uniform(2, 25, n), rng.uniform(3, 80, n)
    gap[: n // 4] = np.inf  # some without a leader: the free-road term
    approach = np.where(np.isfinite(gap), rng.normal(0, 2, n), 0.0)
    classes = np.where(np.arange(n) % 2 == 0, 2, 3)
    truth = {2: PARAMS, 3: IDMParams(np.array(20.0), np.array(1.8), np.array(3.0), np.array(0.6), np.array(1.0))}
    accel = np.where(classes == 2, idm_acceleration(speed, gap, approach, truth[2]),
                     idm_acceleration(speed, gap, approach, truth[3]))
    rows = FitRows(speed, gap, approach, accel, classes, median_length_m=4.5)
    table, report = fit_population(rows, min_class_rows=1_000, classes=4)
    for c in (2, 3):
        expected = [float(getattr(truth[c], k)) for k in ("desired_speed", "time_headway", "jam_gap", "max_accel",
                                                           "comfort_decel")]
        np.testing.assert_allclose(table[c], expected, rtol=0.02)
    assert report["classes"]["1"] == {"rows": 0, "population": True}
    np.testing.assert_array_equal(table[1], table[0])  # a class without rows takes the population's


@pytest.fixture(scope="module")
def tiny_idm(tiny_cache):
    model = IDMRollout(TINY)
    model.fit_report = model.fit(scene_loader(SceneDataset(tiny_cache, "train", stride=5), batch_size=8),
                                 scene_loader(SceneDataset(tiny_cache, "val", stride=5), batch_size=8), threads=1, seed=0)
    return model


def test_fit_chooses_on_val_and_the_checkpoint_round_trip_gives_identical_predictions(tiny_cache, tiny_idm, tmp_path):
    report = tiny_idm.fit_report
    calibration = report["rollout_calibration"]
    assert set(calibration["factors"]) == {"desired_speed", "time_headway", "jam_gap", "max_accel", "comfort_decel"}
    # the calibrated table is kept only where it wins on val
    assert calibration["kept"] == (calibration["val_rmse_5s_m"] < calibration["least_squares_val_rmse_5s_m"])
    assert min(report["val_rmse_5s_m"].values()) == pytest.approx(calibration["least_squares_val_rmse_5s_m"])
    described = tiny_idm.describe()
    assert described["front_rule"] in ("hold", "free") and described["shrink"] in (0.0, 1.0)
    assert (tiny_idm.class_params[0] > 0).all() and (tiny_idm.sigma > 0).all()
    path = tmp_path / "idm.pt"
    save_checkpoint(path, "idm", tiny_idm, {"model": {**TINY.__dict__}, "train": {}})
    loaded, payload = load_model(path)
    assert payload["architecture"] == "idm"
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "test", stride=10), batch_size=4)))
    first, second = tiny_idm.predict(batch), loaded.predict(batch)
    assert torch.equal(first.trajectories, second.trajectories) and torch.equal(first.sigma, second.sigma)
    # across the road: kept with no decay, a fading drift v_x tau (1 - exp(-t / tau)) with one
    state = SceneState.of(batch, [int(tiny_idm.speed_window)])
    rules = (FRONT_RULES[int(tiny_idm.front_rule)], int(tiny_idm.speed_window), float(tiny_idm.shrink))
    kept, drifting = tiny_idm.rollout(state, *rules, lateral_decay_s=0.0), tiny_idm.rollout(state, *rules, 2.0)
    assert (kept[..., 0] == 0).all()
    drift = state.lateral_speeds[rules[1]][:, None] * 2.0 * (1 - np.exp(-np.arange(1, 26) * 0.2 / 2.0))[None, :]
    np.testing.assert_allclose(drifting[..., 0], drift)
    np.testing.assert_array_equal(drifting[..., 1], kept[..., 1])
    # a prediction of some agents is the same as theirs in the whole scene's (every agent is rolled forward)
    some = batch.target_mask("test")
    part = tiny_idm.predict(batch, some)
    assert torch.equal(part.trajectories[some], first.trajectories[some])


def test_bad_input_gets_clear_errors(tiny_cache):
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "test", stride=10), batch_size=2)))
    with pytest.raises(DedError, match="not fitted"):
        IDMRollout(TINY).predict(batch)
    for bad in ({"front_rules": ["brake"]}, {"front_rules": []}, {"speed_windows": [0]}, {"shrinks": [1.5]},
                {"dt_s": 0.15}, {"fit_horizon_s": 0.0}, {"rollout_fit_scenes": -1}, {"lateral_decays_s": [-1.0]}):
        with pytest.raises(DedError, match="IDMConfig"):
            load_config(IDMConfig, bad)
    with pytest.raises(DedError, match="needs val targets"):
        IDMRollout(TINY).fit(scene_loader(SceneDataset(tiny_cache, "train", stride=5), batch_size=8), [])
    with pytest.raises(ValueError, match="front must be"):
        idm_rollout(np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1), np.ones(1), _params(1), front="brake")


def test_ded_train_fits_idm_and_evaluate_reads_it(tiny_cache, tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["train", "--data", str(tiny_cache.root), "--model", "idm", "--out", str(run), "--no-progress",
            "--set", "model.min_class_rows=500", "--set", "model.rollout_fit_scenes=20", "--set", "train.train_stride=5",
            "--set", "train.val_stride=5"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "idm: val RMSE" in out and "fitted idm in" in out
    summary = json.loads((run / "train-summary.json").read_text())
    assert summary["fitted"] and summary["optimiser_steps"] == 0 and summary["fit"]["rows"] > 0
    assert summary["fit"]["lane_changes"].startswith("none")
    assert main(["evaluate", "--data", str(tiny_cache.root), "--checkpoint", str(run / "best.pt"), "--split", "val",
                 "--json", str(tmp_path / "val.json")]) == 0
    result = json.loads((tmp_path / "val.json").read_text())
    assert result["nll"] is not None and result["k"] == 1 and result["scene"]["agents"] > 0
    assert "scene consistency" in capsys.readouterr().out


def test_latency_benchmark_short_form(tiny_idm, tmp_path):
    """benchmarks/idm_latency.py writes its figures to a file (its times are measured, never asserted)."""
    result = short_latency_run("idm_latency", "idm", tiny_idm, TINY, tmp_path)
    assert [row["agents"] for row in result["rows"]] == [20, 150] and result["threads"] == 1
