"""Scene consistency (ded.evaluation.scene): footprints that meet, recorded futures that do not, joint >= marginal."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ded.data.batch import SceneItem
from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.evaluation.scene import (
    SceneConsistency,
    format_scene,
    front_bumper_recordings,
    overlapping,
)

LENGTH_M, WIDTH_M = 4.5, 1.8
STEPS = np.arange(1, 26) * 0.2  # s


def _scene(anchor: np.ndarray, future: np.ndarray, lengths=None) -> SceneItem:
    """A scene of N agents at ``anchor`` (N, 2) with recorded ``future`` (N, 25, 2) relative to it."""
    n = len(anchor)
    history = np.zeros((n, 16, 2), np.float32)
    return SceneItem(
        history=history, history_valid=np.ones((n, 16), bool), future=future.astype(np.float32),
        future_valid=np.ones((n, 25), bool), anchor_position=anchor.astype(np.float64), is_target=np.ones(n, bool),
        partition=np.full(n, 2, np.int64), lane_id=np.ones(n, np.int64), vehicle_id=np.arange(n, dtype=np.int64),
        track=np.arange(n, dtype=np.int64), recording=np.int64(0), frame=np.int64(100),
        length_m=np.full(n, LENGTH_M, np.float32) if lengths is None else np.asarray(lengths, np.float32),
        width_m=np.full(n, WIDTH_M, np.float32), vehicle_class=np.full(n, 2, np.int64))


def _straight(speeds_m_s) -> np.ndarray:
    """(N, 25, 2) futures at constant longitudinal speeds."""
    speeds = np.asarray(speeds_m_s, dtype=np.float64)
    return np.stack([np.zeros((len(speeds), 25)), speeds[:, None] * STEPS[None, :]], axis=-1)


def _score(item: SceneItem, predicted: np.ndarray) -> dict:
    """The scene metrics of ``predicted`` (N, K, 25, 2) agent-relative futures of ``item``'s agents."""
    batch = collate_scenes([item])
    k = predicted.shape[1]
    consistency = SceneConsistency([True])
    probs = torch.full((1, item.num_agents, k), 1.0 / k)
    probs[..., 0] += 0.01  # mode 0 is the most likely
    everyone = batch.agent_valid
    consistency.update(batch, torch.from_numpy(predicted[None]).float(), probs, everyone, everyone)
    return consistency.compute()


def test_a_follower_driven_into_its_leader_overlaps_and_lanes_side_by_side_do_not():
    # leader at y = 20 m (front bumper; its rear at 15.5 m), follower 10 m behind; beside them, two agents in
    # the lanes left and right (3.66 m apart: boxes 1.8 m wide do not meet), level with the leader
    anchor = np.array([[0.0, 20.0], [0.0, 10.0], [-3.66, 20.0], [3.66, 20.0]])
    recorded = _straight([10.0, 10.0, 10.0, 10.0])  # everyone at one speed: no one meets
    item = _scene(anchor, recorded)
    assert _score(item, recorded[:, None])["overlap_agents"] == 0.0
    # the follower predicted at 13 m/s: it closes 3 m/s on a 5.5 m gap, meeting the leader's rear after 1.83 s
    driven = _straight([10.0, 13.0, 10.0, 10.0])
    scene = _score(item, driven[:, None])
    assert scene["overlap_agents"] == pytest.approx(2 / 4)  # the follower and the leader, not the side lanes
    # the pair meets from 2.0 s (step 10) until the follower's rear passes the leader's front after 4.83 s
    # (step 24, 4.8 s, is the last): 15 of 25 steps each
    assert scene["overlap_agent_steps"] == pytest.approx(2 * 15 / (4 * 25))
    assert scene["recorded_overlap_agents"] == 0.0 and scene["agents"] == 4 and scene["scenes"] == 1
    # touching is not meeting: a follower whose front bumper is exactly at the leader's rear
    touching = _scene(np.array([[0.0, 20.0], [0.0, 20.0 - LENGTH_M]]), _straight([10.0, 10.0]))
    assert _score(touching, _straight([10.0, 10.0])[:, None])["overlap_agents"] == 0.0
    # a lateral step into the next lane while level with its neighbour meets it
    swerve = driven.copy()
    swerve[2, 10:, 0] = 3.0  # the left agent drifts 3 m to the right from 2.2 s on
    assert _score(item, swerve[:, None])["overlap_agents"] == pytest.approx(3 / 4)  # and the left agent the leader


def test_footprint_conventions_front_bumper_and_centre():
    points = torch.tensor([[[0.0, 10.0]], [[0.0, 6.0]]], dtype=torch.float64)  # two agents 4 m apart, one step
    valid = torch.ones(2, 1, dtype=torch.bool)
    length, width = torch.tensor([4.5, 4.5], dtype=torch.float64), torch.tensor([1.8, 1.8], dtype=torch.float64)
    # front bumper: the leader's box is [5.5, 10], the follower's [1.5, 6]: they meet
    assert overlapping(points, valid, length, width, front_bumper=True).all()
    # centre: [7.75, 12.25] and [3.75, 8.25]: they meet too; 5 m apart they do not (4.5 m long boxes)
    assert overlapping(points, valid, length, width, front_bumper=False).all()
    apart = points.clone()
    apart[1, 0, 1] = 5.0
    assert not overlapping(apart, valid, length, width, front_bumper=False).any()
    assert front_bumper_recordings([{"layout": "ngsim"}, {"layout": "highd"}, {}]) == [True, False, True]


def test_joint_min_over_scene_samples_is_at_least_the_per_agent_min():
    # two agents, two modes each: agent 0's best is mode 0, agent 1's best mode 1: no single scene sample
    # is best for both, so the joint minimum is strictly above the marginal one
    anchor = np.array([[0.0, 50.0], [3.66, 20.0]])
    recorded = _straight([10.0, 10.0])
    item = _scene(anchor, recorded)
    predicted = np.stack([recorded, recorded], axis=1).copy()  # (2, K=2, 25, 2)
    predicted[0, 1, :, 1] += 4.0  # agent 0's mode 1 is 4 m off
    predicted[1, 0, :, 1] -= 2.0  # agent 1's mode 0 is 2 m off
    scene = _score(item, predicted)
    assert scene["marginal_min_ade_m"] == pytest.approx(0.0, abs=1e-6)
    assert scene["joint_min_ade_m"] == pytest.approx(2.0 / 2, abs=1e-5)  # the best sample: 2 m on one of two agents
    assert scene["joint_min_fde_m"] >= scene["marginal_min_fde_m"]
    assert scene["sampled_scene_overlap"] == 0.0 and scene["k"] == 2
    assert any("joint minADE@2" in line for line in format_scene(scene))


def test_agents_without_a_size_are_neither_counted_nor_obstacles():
    anchor = np.array([[0.0, 20.0], [0.0, 10.0]])
    item = _scene(anchor, _straight([10.0, 10.0]), lengths=[np.nan, LENGTH_M])
    scene = _score(item, _straight([10.0, 13.0])[:, None])
    assert scene["agents"] == 1 and scene["agents_without_size"] == 1 and scene["overlap_agents"] == 0.0


def test_joint_is_never_below_marginal_on_random_modes():
    rng = np.random.default_rng(0)
    anchor = np.stack([rng.choice([0.0, 3.66, 7.32], 12), rng.uniform(0, 300, 12)], axis=1)
    recorded = _straight(rng.uniform(5, 20, 12))
    predicted = recorded[:, None] + rng.normal(0, 2.0, (12, 6, 25, 2))
    scene = _score(_scene(anchor, recorded), predicted)
    assert scene["joint_min_ade_m"] >= scene["marginal_min_ade_m"] > 0
    assert scene["joint_min_fde_m"] >= scene["marginal_min_fde_m"] > 0


def test_recorded_futures_of_the_real_head_file_never_overlap(head_txt, tmp_path):
    """The recorded futures of the real head file drawn by the footprint rule: no two meet (its rate is reported)."""
    from ded.data.cache import TrajectoryCache, prepare

    prepare([head_txt], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    dataset = SceneDataset(cache, "all", stride=20)
    consistency = SceneConsistency(front_bumper_recordings(cache.meta["recordings"]))
    for batch in scene_loader(dataset, batch_size=8):
        targets = batch.is_target & batch.agent_valid  # a full history and a full recorded future
        consistency.update(batch, batch.future[:, :, None], torch.ones(*targets.shape, 1), targets, targets)
    scene = consistency.compute()
    assert scene["agents"] > 2_000 and scene["agents_without_size"] == 0
    assert scene["recorded_overlap_agents"] == 0.0 and scene["recorded_overlap_agent_steps"] == 0.0
    # the recorded futures given as the predictions: the predicted rate is the recorded one
    assert scene["overlap_agents"] == 0.0


def test_evaluate_and_score_agree_on_the_scene_metrics(tiny_cache, tmp_path):
    """``ded evaluate``'s scene metrics of CV equal ``ded score``'s of a ``ded predict`` file of the same model."""
    from ded.evaluation.evaluate import evaluate
    from ded.evaluation.predict import predict_cache
    from ded.evaluation.score import score_predictions
    from ded.models.baselines.cv import ConstantVelocity

    model = ConstantVelocity()
    evaluated = evaluate(model, tiny_cache, "all", stride=5, n_boot=10, scene_every=10)
    predict_cache(model, tiny_cache, tmp_path / "all.parquet", stride=5)
    scored = score_predictions(tmp_path / "all.parquet", tiny_cache, "all", stride=5, n_boot=10, scene_every=10)
    for key in ("agents", "scenes", "overlap_agents", "overlap_agent_steps", "recorded_overlap_agents"):
        assert evaluated["scene"][key] == pytest.approx(scored["scene"][key]), key
    assert evaluated["scene"]["agents"] > 0 and evaluated["scene"]["anchors_every"] == 10
    assert evaluate(model, tiny_cache, "all", stride=5, n_boot=10, scene_every=0)["scene"] is None


def test_predicting_the_whole_scene_leaves_a_sampling_models_scores_unchanged(tiny_cache):
    """The extra agents ``ded evaluate`` predicts at its scene anchors do not move the targets' predictions
    (a sampling model's noise is keyed per prediction), so every other metric is what it was."""
    from helpers import build

    from ded.evaluation.evaluate import evaluate

    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    model = build("ded:full", batches)
    without = evaluate(model, tiny_cache, "val", stride=10, n_boot=10, scene_every=0)
    with_scene = evaluate(model, tiny_cache, "val", stride=10, n_boot=10, scene_every=10)
    assert with_scene["rmse_m"] == without["rmse_m"] and with_scene["min_ade_m"] == without["min_ade_m"]
    scene = with_scene["scene"]
    assert scene["k"] == model.config.num_modes > 1 and scene["sampled_scene_overlap"] is not None
    assert scene["joint_min_ade_m"] >= scene["marginal_min_ade_m"]
