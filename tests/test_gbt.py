"""The `gbt` baseline: its features against a slow reference, what the trees learn, its checkpoint, its errors."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from helpers import short_latency_run
from random_scenes import derived_lane, random_scene

from ded.cli import main
from ded.config import load_config
from ded.data.batch import PARTITION_CODES, SceneItem
from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.errors import DedError
from ded.models.baselines.gbt import GBTConfig, GradientBoostedTrees, spline_matrix
from ded.models.baselines.gbt_features import (
    ADJACENT_LANE_BINS,
    FEATURE_NAMES,
    LEADER_FUTURE_NAMES,
    OWN_LANE_BINS_M,
    SceneRows,
    design,
    design_names,
    scene_features,
    scene_rows,
)
from ded.models.checkpoint import load_model, save_checkpoint
from ded.units import FUTURE_POINTS, HISTORY_POINTS, STEP_DT_S

TINY = GBTConfig(num_iterations=30, min_data_in_leaf=5, num_leaves=7, early_stopping_rounds=10)


# ----------------------------------------------------------------------------- features
def reference_features(scene: SceneItem, origin_x: float, position: np.ndarray) -> np.ndarray:
    """The features of every agent, one agent at a time in plain Python: the slow reference."""
    n = scene.num_agents
    h, valid = scene.history.astype(np.float64), scene.history_valid

    def step_v(i: int, k: int) -> tuple[float, float]:
        if not (valid[i, k] and valid[i, k - 1]):
            return math.nan, math.nan
        return tuple((h[i, k] - h[i, k - 1]) / STEP_DT_S)

    lanes = [float(scene.lane_id[i]) if scene.lane_id[i] >= 0
             else derived_lane(scene, position[i, 0] + origin_x) for i in range(n)]
    speeds = [step_v(i, 15)[1] for i in range(n)]
    rows = []
    for i in range(n):
        vx, vy = step_v(i, 15)
        earlier = step_v(i, 10)[1]
        full = valid[i, 0]
        row = [vy, vx, (vy - earlier) / 1.0, vy - (h[i, 15, 1] - h[i, 0, 1]) / 3.0 if full else math.nan,
               h[i, 15, 0] - h[i, 0, 0] if full else math.nan, lanes[i]]
        ahead = [(position[j, 1] - position[i, 1], j) for j in range(n) if j != i and lanes[j] == lanes[i]]
        front = [(d, j) for d, j in ahead if d > 0]
        back = [-d for d, _ in ahead if d < 0]
        if front:
            gap, leader = min(front)
            row += [gap, speeds[leader] - vy]
        else:
            row += [math.nan, math.nan]
        row.append(min(back) if back else math.nan)
        for offset, count in ((0, len(OWN_LANE_BINS_M) - 1), (-1, ADJACENT_LANE_BINS), (1, ADJACENT_LANE_BINS)):
            for k in range(count):
                low, high = OWN_LANE_BINS_M[k], OWN_LANE_BINS_M[k + 1]
                inside = [speeds[j] for j in range(n) if j != i and lanes[j] == lanes[i] + offset
                          and low < position[j, 1] - position[i, 1] <= high and not math.isnan(speeds[j])]
                row.append(sum(inside) / len(inside) - vy if inside else math.nan)
        rows.append(row)
    return np.asarray(rows)


def test_features_match_a_slow_per_agent_reference():
    scenes = [random_scene(60, seed=0), random_scene(35, seed=1)]  # the second is padded
    batch = collate_scenes(scenes)
    features = scene_features(batch).double().numpy()
    assert features.shape == (2, 60, len(FEATURE_NAMES))
    for b, scene in enumerate(scenes):
        n = scene.num_agents
        want = reference_features(scene, float(batch.scene_origin[b, 0]), batch.position[b, :n].double().numpy())
        np.testing.assert_allclose(features[b, :n], want, rtol=1e-4, atol=2e-3, equal_nan=True)
        assert np.isnan(features[b, n:]).all()  # padding
    assert not np.isnan(features[0, :, FEATURE_NAMES.index("lane")]).any()
    assert np.isfinite(features[0, :, FEATURE_NAMES.index("lane_ahead_50_100_m_s")]).sum() > 10


def test_spline_passes_through_its_knots_and_is_the_identity_on_every_step():
    matrix = spline_matrix([5, 10, 15, 20, 25]).numpy()  # (25, 5)
    np.testing.assert_allclose(matrix[[4, 9, 14, 19, 24]], np.eye(5), atol=1e-12)
    np.testing.assert_allclose(spline_matrix(list(range(1, 26))).numpy(), np.eye(25), atol=1e-12)


# ----------------------------------------------------------------------------- what the trees learn
def queue_scene(rng: np.random.Generator, queue: bool, partition: str, frame: int) -> SceneItem:
    """One lane: an ego car at 25 m/s; with ``queue``, five cars at 5 m/s 80-150 m ahead, and the ego
    brakes at 3 m/s^2 in its future (its history is the same constant speed either way)."""
    speed = rng.uniform(22.0, 28.0)
    t_hist = np.arange(-(HISTORY_POINTS - 1), 1) * STEP_DT_S
    t_fut = np.arange(1, FUTURE_POINTS + 1) * STEP_DT_S
    ego_hist = np.stack([np.zeros_like(t_hist), speed * t_hist], -1)
    braking = np.minimum(t_fut, (speed - 5.0) / 3.0)  # s spent braking (down to the queue's 5 m/s)
    y_future = speed * braking - 1.5 * braking**2 + 5.0 * (t_fut - braking)
    ego_future = np.stack([np.zeros_like(t_fut), y_future if queue else speed * t_fut], -1)
    histories, futures, anchors = [ego_hist], [ego_future], [np.array([1.8, 1000.0])]
    for k in range(5 if queue else 0):
        histories.append(np.stack([np.zeros_like(t_hist), 5.0 * t_hist], -1))
        futures.append(np.zeros((FUTURE_POINTS, 2)))
        anchors.append(np.array([1.8, 1000.0 + 80.0 + 15.0 * k]))
    n = len(histories)
    future_valid = np.zeros((n, FUTURE_POINTS), bool)
    future_valid[0] = True
    return SceneItem(
        history=np.asarray(histories, np.float32), history_valid=np.ones((n, HISTORY_POINTS), bool),
        future=np.asarray(futures, np.float32), future_valid=future_valid, anchor_position=np.asarray(anchors),
        is_target=future_valid.all(-1), partition=np.full(n, PARTITION_CODES[partition], np.int64),
        lane_id=np.ones(n, np.int64), vehicle_id=np.arange(n, dtype=np.int64), track=np.arange(n, dtype=np.int64),
        recording=np.int64(0), frame=np.int64(frame),
    )


def queue_batches(count: int, partition: str, seed: int) -> list:
    rng = np.random.default_rng(seed)
    scenes = [queue_scene(rng, bool(i % 2), partition, i) for i in range(count)]
    return [collate_scenes(scenes[i:i + 16]) for i in range(0, count, 16)]


@pytest.fixture(scope="module")
def queue_model() -> GradientBoostedTrees:
    torch.manual_seed(0)
    model = GradientBoostedTrees(GBTConfig(num_iterations=60, min_data_in_leaf=5, num_leaves=7, learning_rate=0.2))
    model.fit(queue_batches(240, "train", seed=0), queue_batches(64, "val", seed=1), threads=1, seed=0)
    return model


def test_a_slow_queue_ahead_makes_the_trees_brake_where_cv_does_not(queue_model):
    batch = collate_scenes([queue_scene(np.random.default_rng(5), queue, "test", 0) for queue in (True, False)])
    prediction = queue_model.predict(batch)
    endpoint_y = prediction.most_likely()[:, 0, -1, 1]  # (2,) the ego's 5 s point, m
    cv_y = (batch.history[:, 0, -1, 1] - batch.history[:, 0, -2, 1]) / STEP_DT_S * 5.0
    truth = batch.future[:, 0, -1, 1]
    assert cv_y[0] - endpoint_y[0] > 0.7 * (cv_y[0] - truth[0])  # most of the braking is predicted
    assert abs(float(endpoint_y[1] - cv_y[1])) < 1.0  # the free road keeps its speed
    # the spread comes from the val residuals, which are small in this noiseless world
    assert (queue_model.sigma < 0.5).all() and (queue_model.sigma >= 0.01).all()


# ----------------------------------------------------------------------------- checkpoint
def fitted(tiny_cache, config: GBTConfig) -> GradientBoostedTrees:
    """Trees of ``config`` fitted on the tiny cache's train scenes, early-stopped on its val (stride 5, seed 0)."""
    model = GradientBoostedTrees(config)
    model.fit(scene_loader(SceneDataset(tiny_cache, "train", stride=5), batch_size=8),
              scene_loader(SceneDataset(tiny_cache, "val", stride=5), batch_size=8), threads=1, seed=0)
    return model


@pytest.fixture(scope="module")
def tiny_gbt(tiny_cache) -> GradientBoostedTrees:
    return fitted(tiny_cache, TINY)


def test_checkpoint_round_trip_gives_identical_predictions(tiny_cache, tiny_gbt, tmp_path):
    path = tmp_path / "gbt.pt"
    save_checkpoint(path, "gbt", tiny_gbt, {"model": {**TINY.__dict__}, "train": {}})
    loaded, payload = load_model(path)  # torch.load(weights_only=True): the trees are bytes, not a pickle
    assert payload["architecture"] == "gbt" and payload["state_dict"]["booster_y_step25"].dtype == torch.uint8
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "test", stride=10), batch_size=4)))
    first, second = tiny_gbt.predict(batch), loaded.predict(batch)
    assert torch.equal(first.trajectories, second.trajectories)
    assert torch.equal(first.sigma, second.sigma) and torch.equal(first.rho, second.rho)
    assert loaded.describe()["trees"] == tiny_gbt.describe()["trees"] > 0


def test_fitting_is_deterministic_for_a_seed(tiny_cache, tiny_gbt):
    again = fitted(tiny_cache, TINY)
    assert torch.equal(again.booster_y_step25, tiny_gbt.booster_y_step25)
    assert torch.equal(again.sigma, tiny_gbt.sigma)


# ----------------------------------------------------------------------------- bad input
def test_bad_input_gets_clear_errors(tiny_cache, tiny_gbt):
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "test", stride=10), batch_size=2)))
    with pytest.raises(DedError, match="not fitted"):
        GradientBoostedTrees(TINY).predict(batch)
    for bad in ({"knot_steps": [5, 10]}, {"knot_steps": [10, 5, 25]}, {"knot_steps": [0, 25]}, {"learning_rate": 0},
                {"num_leaves": 1}, {"max_abs_rho": 1.0}):
        with pytest.raises(DedError, match="GBTConfig"):
            load_config(GBTConfig, bad)
    with pytest.raises(DedError, match="needs train and val targets"):
        GradientBoostedTrees(TINY).fit(scene_loader(SceneDataset(tiny_cache, "train", stride=5), batch_size=8), [])
    other = GradientBoostedTrees(TINY)  # trees fitted on other features: refused, not silently misread
    state = dict(tiny_gbt.state_dict())
    text = bytes(state["booster_x_step05"].numpy()).decode().replace("feature_names=speed_m_s", "feature_names=speed")
    state["booster_x_step05"] = torch.from_numpy(np.frombuffer(text.encode(), dtype=np.uint8).copy())
    other.load_state_dict(state)
    with pytest.raises(DedError, match="other features"):
        other.predict(batch)


# ----------------------------------------------------------------------------- the command line
def test_ded_train_fits_gbt_and_evaluate_reads_it(tiny_cache, tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["train", "--data", str(tiny_cache.root), "--model", "gbt", "--out", str(run), "--no-progress",
            "--set", "model.num_iterations=20", "--set", "model.min_data_in_leaf=5", "--set", "train.train_stride=5",
            "--set", "train.val_stride=5"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "gbt: val RMSE" in out and "fitted gbt" in out
    summary = json.loads((run / "train-summary.json").read_text())
    assert summary["fitted"] and summary["optimiser_steps"] == 0 and len(summary["val_rmse_m"]) == 5
    assert summary["fit"]["train_rows"] > 0 and (run / "run.json").is_file()
    assert main(["evaluate", "--data", str(tiny_cache.root), "--checkpoint", str(run / "best.pt"), "--split", "val",
                 "--json", str(tmp_path / "val.json")]) == 0
    result = json.loads((tmp_path / "val.json").read_text())
    assert result["nll"] is not None and len(result["coverage95"]) == 5 and result["k"] == 1
    capsys.readouterr()
    assert main(argv + ["--resume"]) == 2  # a fitted model has nothing to resume
    assert "fitted in one pass" in capsys.readouterr().err


def test_cost_benchmark_short_form(tiny_gbt, tmp_path):
    """benchmarks/gbt_cost.py writes its figures to a file (its times are measured, never asserted)."""
    result = short_latency_run("gbt_cost", "gbt", tiny_gbt, TINY, tmp_path)
    assert [row["agents"] for row in result["rows"]] == [20, 150] and result["threads"] == 1
    assert result["meets_goal_wall_median"] in (True, False) and result["rows"][0]["cpu_median_ms"] > 0 and len(result["load_average_1_5_15_min"]["before"]) == 3


# ----------------------------------------------------------------------------- the scene's rounds
SCENE = replace(TINY, leader_features=True, scene_rounds=1)


@pytest.fixture(scope="module")
def scene_gbt(tiny_cache) -> GradientBoostedTrees:
    return fitted(tiny_cache, SCENE)


def test_the_leader_columns_are_the_leaders_rows():
    """design(): the leader's own features, its residual and the gap at own constant velocity at 1..5 s."""
    features = np.full((3, len(FEATURE_NAMES)), np.nan)
    features[:, 0] = [20.0, 25.0, 22.0]  # speed_m_s
    features[:, 1] = [0.1, 0.2, 0.3]
    rows = SceneRows(features, np.array([1, -1, 0]), np.array([0.0, 30.0, -12.0]))
    residual = np.arange(15, dtype=np.float64).reshape(3, 5)
    x = design(rows, True, residual)
    assert x.shape == (3, len(design_names(True, True))) == (3, 2 * len(FEATURE_NAMES) + len(LEADER_FUTURE_NAMES))
    f = len(FEATURE_NAMES)
    assert np.array_equal(x[0, f:2 * f], features[1], equal_nan=True) and np.isnan(x[1, f:]).all()
    t = np.arange(1, 6, dtype=np.float64)
    assert np.allclose(x[0, 2 * f:2 * f + 5], residual[1])
    assert np.allclose(x[0, 2 * f + 5:], (30.0 + 25.0 * t + residual[1]) - (0.0 + 20.0 * t))
    assert np.allclose(x[2, 2 * f + 5:], (0.0 + 20.0 * t + residual[0]) - (-12.0 + 22.0 * t))
    assert design(rows, False, None) is features


def test_scene_rounds_fit_round_trip_and_read_the_leader(tiny_cache, scene_gbt, tmp_path):
    state = scene_gbt.state_dict()
    assert "booster_scene1_y_step25" in state and "booster_y_step25" in state
    assert scene_gbt.describe()["features"] == 2 * len(FEATURE_NAMES) + 10
    assert scene_gbt.tree_count() > GradientBoostedTrees(SCENE).tree_count() == 0
    path = tmp_path / "gbt-scene.pt"
    save_checkpoint(path, "gbt", scene_gbt, {"model": {**SCENE.__dict__}, "train": {}})
    loaded, _ = load_model(path)
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "test", stride=10), batch_size=4)))
    first = scene_gbt.predict(batch)
    assert torch.equal(first.trajectories, loaded.predict(batch).trajectories)
    # an agent's prediction is the same whoever else is selected: its leader is read either way
    one = torch.zeros_like(batch.agent_valid)
    i = int(batch.agent_valid[0].nonzero()[0])
    one[0, i] = True
    alone = scene_gbt.predict(batch, select=one)
    assert torch.allclose(alone.trajectories[0, i], first.trajectories[0, i])
    # ... and it moves when the leader's history does (the plain trees read only the leader's gap and speed)
    rows, _ = scene_rows(batch)
    followers = np.flatnonzero(rows.leader >= 0)
    assert len(followers) > 0
    knots = scene_gbt.scene_knots(rows)
    shifted = rows.features.copy()
    shifted[rows.leader[followers], 2] += 3.0  # the leaders' acceleration_m_s2
    moved = scene_gbt.scene_knots(SceneRows(shifted, rows.leader, rows.y_m))
    leaders_only = np.setdiff1d(followers, rows.leader[followers])  # followers that are nobody's leader
    changed = np.abs(moved[leaders_only] - knots[leaders_only]).max(axis=(1, 2)) > 0
    assert changed.any()


def test_scene_rounds_are_bounded():
    with pytest.raises(DedError, match="scene_rounds"):
        load_config(GBTConfig, {"scene_rounds": 9})


def test_the_bench_rows_on_the_scenes_trees(tiny_cache, tmp_path):
    """`gbt-scene` and `ded-joint-gbt-scene-apart` (``base: gbt-scene``) train and score in a quick bench."""
    argv = ["bench", "--data", str(tiny_cache.root), "--out", str(tmp_path / "b"), "--name", "scene", "--quick",
            "--test-stride", "8", "--models", "gbt-scene", "ded-joint-gbt-scene-apart",
            "--results", str(tmp_path / "r.md")]
    assert main(argv) == 0
    trees, _ = load_model(tmp_path / "b" / "checkpoints" / "gbt-scene.pt")
    assert trees.config.leader_features and trees.config.scene_rounds == 2 and trees.reads_scene
    network, _ = load_model(tmp_path / "b" / "checkpoints" / "ded-joint-gbt-scene-apart.pt")
    assert network.config.base == "gbt-scene" and network.base.config.scene_rounds == 2
    assert network.base.tree_count() > 0
    for name in ("gbt-scene", "ded-joint-gbt-scene-apart"):
        record = json.loads((tmp_path / "b" / "results" / f"{name}.json").read_text())
        assert all(math.isfinite(v) for v in record["result"]["rmse_m"])


def test_cost_benchmark_short_form_with_the_scenes_rounds(scene_gbt, tmp_path):
    """benchmarks/gbt_cost.py on trees with the scene's rounds: the rows and every round's trees timed."""
    result = short_latency_run("gbt_cost", "gbt", scene_gbt, SCENE, tmp_path)
    assert [row["agents"] for row in result["rows"]] == [20, 150]
    assert all(row["trees_ms"] > 0 and row["features_ms"] > 0 for row in result["rows"])


def test_the_cross_fit_halves_are_contiguous_in_time_per_recording():
    from ded.models.baselines.gbt_features import time_halves

    recording = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 1])
    frame = np.array([10, 40, 20, 30, 5, 6, 7, 8, 100, 200])
    fitted = np.array([True, True, True, True, True, True, True, True, False, True])
    half = time_halves(recording, frame, fitted)
    assert half.tolist() == [0, 1, 0, 1, 0, 0, 1, 1, 1, 1]
    for r in (0, 1):  # every frame of the first half comes before every frame of the second
        mine = recording == r
        assert frame[mine & (half == 0)].max() < frame[mine & (half == 1)].min()
