"""The scene's most likely futures pushed apart where their footprints meet (``ded.models.overlaps``,
``joint.resolve_overlaps``; issue 33)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from ded.cli import main
from ded.config import to_dict
from ded.data.scenes import SceneDataset, collate_scenes
from ded.errors import DedError
from ded.evaluation.scene import overlapping
from ded.models.base import Prediction
from ded.models.checkpoint import load_model, save_checkpoint
from ded.models.ded.model import DED
from ded.models.overlaps import MARGIN_M, overlap_depth, resolve_overlaps, resolve_scene_overlaps
from ded.models.registry import architecture, tiny_config

S = 25


def _paths(*agents):
    """(n, S, 2) straight paths: each agent (x, y0, speed) in m, m/s, every 0.2 s."""
    t = torch.arange(1, S + 1, dtype=torch.float64) * 0.2
    return torch.stack([torch.stack([torch.full((S,), x, dtype=torch.float64), y0 + v * t], dim=-1)
                        for x, y0, v in agents])


def _meets(points, length, width):
    return overlapping(points, torch.ones(points.shape[:2], dtype=torch.bool), length, width, True)


def test_a_follower_running_into_its_leader_is_held_back_in_proportion_to_the_spreads():
    # one lane: the follower (agent 0, 20 m behind) 3.8 m/s faster than its leader (agent 1), closing to an
    # overlap in the last second; agent 2 in the next lane, level with them, never meets anyone
    points = _paths((0.0, 0.0, 23.8), (0.0, 20.0, 20.0), (3.7, 10.0, 22.0))
    length, width = torch.tensor([4.5, 4.5, 4.5], dtype=torch.float64), torch.full((3,), 1.8, dtype=torch.float64)
    assert _meets(points, length, width)[:2].any() and not _meets(points, length, width)[2].any()
    sigma = torch.full_like(points, 0.3)
    sigma[..., 1] = 1.0  # surer across than along: along the road is the cheaper way apart
    sigma[0] *= 3.0  # the follower is the uncertain one: it gives way 9 parts in 10
    resolved, left = resolve_overlaps(points, sigma, torch.ones(3, dtype=torch.bool), length, width)
    assert left == 0 and not _meets(resolved, length, width).any()
    assert torch.equal(resolved[2], points[2]) and torch.equal(resolved[..., 0], points[..., 0])  # along only
    back, ahead = points[0, :, 1] - resolved[0, :, 1], resolved[1, :, 1] - points[1, :, 1]
    moved = back > 0
    assert torch.equal(moved, ahead > 0) and moved[-1] and not moved[0]  # only the steps where they met
    torch.testing.assert_close(back[moved], 9 * ahead[moved])
    # the pair ends just apart: the leader's rear (front bumper - length) the margin ahead of the follower's front
    gap = (resolved[1, :, 1] - length[1]) - resolved[0, :, 1]
    torch.testing.assert_close(gap[moved], torch.full_like(gap[moved], MARGIN_M))


def test_side_by_side_boxes_part_across_and_a_chain_settles():
    # two cars level in adjacent lanes drifting 0.4 m into each other: parting across costs less than along
    side = _paths((0.0, 0.0, 20.0), (2.0, 1.0, 20.0))
    length, width = torch.full((2,), 4.5, dtype=torch.float64), torch.full((2,), 2.2, dtype=torch.float64)
    resolved, left = resolve_overlaps(side, torch.ones_like(side), torch.ones(2, dtype=torch.bool), length, width)
    assert left == 0 and torch.equal(resolved[..., 1], side[..., 1]) and (resolved[1, :, 0] > side[1, :, 0]).all()
    # a queue of five closing on a stopped car: every meeting resolved in a few rounds
    queue = _paths(*[(0.0, 8.0 * i, 10.0 - 2.0 * i) for i in range(5)], (0.0, 40.0, 0.0))
    length, width = torch.full((6,), 4.5, dtype=torch.float64), torch.full((6,), 1.8, dtype=torch.float64)
    assert _meets(queue, length, width).any()
    resolved, left = resolve_overlaps(queue, torch.ones_like(queue), torch.ones(6, dtype=torch.bool), length, width)
    assert left == 0 and not _meets(resolved, length, width).any()


def test_centre_positions_draw_the_box_around_the_position():
    # highD and tracks files hold centres: a 10 m truck at 0 and a 2 m car 4 m ahead meet (their boxes are
    # [-5, 5] and [3, 5]), which the front-bumper rule ([-10, 0] and [2, 4]) would not see
    points = _paths((0.0, 0.0, 20.0), (0.0, 4.0, 20.0))
    length, width = torch.tensor([10.0, 2.0], dtype=torch.float64), torch.full((2,), 2.0, dtype=torch.float64)
    every = torch.ones(points.shape[:2], dtype=torch.bool)
    assert overlapping(points, every, length, width, False).all() and not overlapping(points, every, length, width, True).any()
    resolved, left = resolve_overlaps(points, torch.ones_like(points), torch.ones(2, dtype=torch.bool), length, width,
                                      front_bumper=False)
    assert left == 0 and not overlapping(resolved, every, length, width, False).any()
    # float32 points with float64 spreads
    resolved, left = resolve_overlaps(points.float(), torch.ones_like(points), torch.ones(2, dtype=torch.bool),
                                      length.float(), width.float(), front_bumper=False)
    assert left == 0 and resolved.dtype == torch.float32


def test_agents_without_a_size_neither_move_nor_block():
    points = _paths((0.0, 0.0, 25.0), (0.0, 20.0, 20.0))
    length, width = torch.tensor([4.5, 4.5], dtype=torch.float64), torch.full((2,), 1.8, dtype=torch.float64)
    resolved, left = resolve_overlaps(points, torch.ones_like(points), torch.tensor([True, False]), length, width)
    assert left == 0 and torch.equal(resolved, points)


def _scene_batch(tiny_cache):
    dataset = SceneDataset(tiny_cache, "all", stride=25)
    return collate_scenes([dataset[i] for i in range(4)])


def _crowded_scenes(tiny_cache):
    """Four scenes laid out as three lanes of agents 15 m apart, each of 3 modes a straight path at a speed
    drawn from 10-30 m/s, so that the faster followers run into their leaders: (batch, prediction)."""
    batch = _scene_batch(tiny_cache)
    b, n = batch.agent_valid.shape
    assert batch.lengths()[batch.agent_valid].isfinite().all()
    index = torch.arange(n)
    position = torch.stack([(index % 3) * 3.66, (index // 3) * 15.0], dim=-1).float().expand(b, n, 2)
    batch = replace(batch, position=position)
    k = 3
    torch.manual_seed(0)
    speed = 10 + 20 * torch.rand(b, n, k, 1, dtype=torch.float64)
    t = torch.arange(1, S + 1, dtype=torch.float64) * 0.2
    trajectories = torch.stack([torch.zeros(b, n, k, S, dtype=torch.float64), speed * t], dim=-1)
    probs = torch.softmax(torch.randn(b, n, k, dtype=torch.float64), dim=-1)
    sigma = torch.rand(b, n, k, S, 2, dtype=torch.float64) + 0.5
    return batch, Prediction(trajectories, probs, sigma, torch.zeros(b, n, k, S, dtype=torch.float64))


def _scene_meetings(batch, trajectories):
    """(pair, step) meetings, per scene sample, of ``trajectories`` (B, N, S, 2) over the valid agents."""
    agents = batch.agent_valid
    found = 0
    for scene in range(agents.shape[0]):
        rows = torch.nonzero(agents[scene]).flatten()
        points = trajectories[scene, rows] + batch.position[scene, rows].double()[:, None]
        found += int(overlapping(points, torch.ones(points.shape[:2], dtype=torch.bool),
                                 batch.lengths()[scene, rows].double(), batch.widths()[scene, rows].double(),
                                 True).sum())
    return found


def test_a_scene_prediction_keeps_its_other_modes_spreads_and_probabilities(tiny_cache):
    batch, prediction = _crowded_scenes(tiny_cache)
    trajectories, probs, sigma = prediction.trajectories, prediction.probs, prediction.sigma
    b, n, k = probs.shape
    agents = batch.agent_valid
    assert _scene_meetings(batch, prediction.most_likely()) > 0
    resolved, left = resolve_scene_overlaps(prediction, batch, agents)
    assert left == 0 and _scene_meetings(batch, resolved.most_likely()) == 0
    best = prediction.most_likely_index()
    other = torch.ones(b, n, k, dtype=torch.bool).scatter(2, best[..., None], False)
    assert torch.equal(resolved.trajectories[other], trajectories[other])
    assert torch.equal(resolved.probs, probs) and torch.equal(resolved.sigma, sigma)


def test_every_scene_sample_is_resolved_on_its_own_with_modes_all(tiny_cache):
    batch, prediction = _crowded_scenes(tiny_cache)
    k = prediction.probs.shape[-1]
    samples = [prediction.trajectories[:, :, j] for j in range(k)]
    assert all(_scene_meetings(batch, sample) > 0 for sample in samples)
    # most-likely leaves the other samples meeting; all resolves each sample (mode k of every agent)
    most, _ = resolve_scene_overlaps(prediction, batch, batch.agent_valid)
    assert sum(_scene_meetings(batch, most.trajectories[:, :, j]) for j in range(k)) > 0
    every, left = resolve_scene_overlaps(prediction, batch, batch.agent_valid, modes="all")
    assert left == 0 and all(_scene_meetings(batch, every.trajectories[:, :, j]) == 0 for j in range(k))
    assert _scene_meetings(batch, every.most_likely()) == 0  # the most likely futures among them
    assert torch.equal(every.probs, prediction.probs) and torch.equal(every.sigma, prediction.sigma)
    # with one mode, the sample is the most likely future: the same as most-likely
    alone = Prediction(prediction.trajectories[:, :, :1], torch.ones_like(prediction.probs[..., :1]),
                       prediction.sigma[:, :, :1], prediction.rho[:, :, :1])
    single, _ = resolve_scene_overlaps(alone, batch, batch.agent_valid)
    both, _ = resolve_scene_overlaps(alone, batch, batch.agent_valid, modes="all")
    torch.testing.assert_close(both.trajectories, single.trajectories)
    with pytest.raises(ValueError, match="modes must be"):
        resolve_scene_overlaps(prediction, batch, batch.agent_valid, modes="best")


def test_one_agents_own_modes_never_push_each_other_apart(tiny_cache):
    # agent 0's three modes are one path (they meet each other at every step); the scene's other agents are
    # 1 km away: with "all", nothing meets another agent's future, so nothing moves
    batch, prediction = _crowded_scenes(tiny_cache)
    b, n, k = prediction.probs.shape
    position = batch.position.clone()
    position[..., 1] += 1000.0 * torch.arange(n, dtype=position.dtype)
    batch = replace(batch, position=position)
    trajectories = prediction.trajectories.clone()
    trajectories[:, 0] = trajectories[:, 0, :1]
    prediction = Prediction(trajectories, prediction.probs, prediction.sigma, prediction.rho)
    every, left = resolve_scene_overlaps(prediction, batch, batch.agent_valid, modes="all")
    assert left == 0
    torch.testing.assert_close(every.trajectories, trajectories, rtol=0, atol=1e-9)  # to the frame change's rounding


def test_only_pairable_agents_meet():
    # the follower-into-leader pair twice: only the first copy's two agents are marked as a pair that can meet
    points = _paths((0.0, 0.0, 23.8), (0.0, 20.0, 20.0)).repeat(2, 1, 1)
    length, width = torch.full((4,), 4.5, dtype=torch.float64), torch.full((4,), 1.8, dtype=torch.float64)
    pairable = torch.zeros(4, 4, dtype=torch.bool)
    pairable[0, 1] = pairable[1, 0] = True
    resolved, left = resolve_overlaps(points, torch.ones_like(points), torch.ones(4, dtype=torch.bool), length, width,
                                      pairable=pairable)
    assert left == 0 and not _meets(resolved[:2], length[:2], width[:2]).any()
    assert torch.equal(resolved[2:], points[2:]) and not torch.equal(resolved[:2], points[:2])


def _ded(tiny_cache, **joint) -> DED:
    torch.manual_seed(0)
    config = tiny_config("ded-ahead")
    model = DED(replace(config, joint=replace(config.joint, **joint)))
    model.fit_statistics([_scene_batch(tiny_cache)])
    return model.eval()


def test_ded_with_resolve_overlaps_predicts_the_whole_scene_and_resolves_it(tiny_cache, tmp_path):
    plain = _ded(tiny_cache)
    batch = _scene_batch(tiny_cache)
    # one target: the model still decodes every agent of the scene, then resolves the scene
    select = torch.zeros_like(batch.agent_valid)
    select[0, torch.nonzero(batch.agent_valid[0])[0]] = True
    every = plain.predict(batch, batch.agent_valid, noise_seed=0)
    expected, _ = resolve_scene_overlaps(every, batch, batch.agent_valid)
    path = tmp_path / "ded-ahead.pt"
    save_checkpoint(path, "ded-ahead", plain, {"model": to_dict(plain.config), "train": {}})
    resolved, payload = load_model(path, resolve_overlaps=True)
    assert resolved.config.joint.resolve_overlaps and resolved.name == "ded-ahead"
    got = resolved.predict(batch, select, noise_seed=0)
    torch.testing.assert_close(got.trajectories[select], expected.trajectories[select])
    assert resolved.describe()["joint"]["resolve_overlaps"] is True
    # training is unchanged by it: the loss decodes the targets only, as the plain model's
    torch.manual_seed(1)
    a = plain.loss(batch, "all").total
    torch.manual_seed(1)
    b = resolved.loss(batch, "all").total
    torch.testing.assert_close(a, b)


def test_resolve_modes_all_loads_from_a_checkpoint_and_the_command_line(tiny_cache, tmp_path, capsys):
    plain = _ded(tiny_cache)
    path = tmp_path / "ded-ahead.pt"
    save_checkpoint(path, "ded-ahead", plain, {"model": to_dict(plain.config), "train": {}})
    model, _ = load_model(path, resolve_overlaps=True, resolve_modes="all")
    assert model.config.joint.resolve_overlaps and model.config.joint.resolve_modes == "all"
    assert model.describe()["joint"]["resolve_modes"] == "all"
    batch = _scene_batch(tiny_cache)
    expected, left = resolve_scene_overlaps(plain.predict(batch, batch.agent_valid, noise_seed=0), batch,
                                            batch.agent_valid, modes="all")
    got = model.predict(batch, batch.agent_valid, noise_seed=0)
    torch.testing.assert_close(got.trajectories[batch.agent_valid], expected.trajectories[batch.agent_valid])
    assert left == 0  # the model's own crowded futures: every sample and the most likely ones end apart
    with pytest.raises(DedError, match=r"ded-ahead.pt: joint.resolve_modes must be one of most-likely, all"):
        load_model(path, resolve_overlaps=True, resolve_modes="every")
    with pytest.raises(ValueError, match="joint.resolve_modes"):
        replace(plain.config.joint, resolve_modes="every")
    # the flag: bare is the most likely futures, "all" every sample; the JSON says which
    for flag, modes in ((["--resolve-overlaps"], "most-likely"), (["--resolve-modes", "all"], "all")):
        out = tmp_path / f"{modes}.json"
        assert main(["evaluate", "--checkpoint", str(path), "--data", str(tiny_cache.root), "--split", "all",
                     "--stride", "25", "--bootstrap", "10", "--json", str(out), *flag]) == 0
        capsys.readouterr()
        joint = json.loads(out.read_text())["model_details"]["joint"]
        assert joint["resolve_overlaps"] is True and joint["resolve_modes"] == modes
    with pytest.raises(SystemExit):
        main(["evaluate", "--checkpoint", str(path), "--data", str(tiny_cache.root), "--resolve-modes", "every"])
    assert "invalid choice" in capsys.readouterr().err
    # the flag takes no value: a file after it is still a file of `ded predict`
    from ded.cli import build_parser
    args = build_parser().parse_args(["predict", "--resolve-overlaps", "a.txt", "--out", "x.parquet"])
    assert args.resolve_overlaps and args.resolve_modes is None and [str(f) for f in args.files] == ["a.txt"]
    # a checkpoint stored with "all": a bare --resolve-overlaps keeps its modes
    model, _ = load_model(path, resolve_modes="all")
    assert model.config.joint.resolve_overlaps
    stored = tmp_path / "all.pt"
    save_checkpoint(stored, "ded-ahead", model, {"model": to_dict(model.config), "train": {}})
    out = tmp_path / "stored.json"
    assert main(["evaluate", "--checkpoint", str(stored), "--data", str(tiny_cache.root), "--split", "all",
                 "--stride", "25", "--bootstrap", "10", "--json", str(out), "--resolve-overlaps"]) == 0
    capsys.readouterr()
    assert json.loads(out.read_text())["model_details"]["joint"]["resolve_modes"] == "all"


def test_resolve_overlaps_is_refused_where_it_has_no_meaning(tiny_cache, tmp_path, capsys):
    model = architecture("vlstm").model(tiny_config("vlstm"))
    path = tmp_path / "vlstm.pt"
    save_checkpoint(path, "vlstm", model, {"model": to_dict(model.config), "train": {}})
    with pytest.raises(DedError, match="cannot resolve its overlaps"):
        load_model(path, resolve_overlaps=True)
    capsys.readouterr()
    assert main(["evaluate", "--model", "cv", "--data", str(tiny_cache.root), "--resolve-overlaps"]) == 2
    assert "--resolve-overlaps is a setting of a trained DED" in capsys.readouterr().err


def test_the_bench_scores_a_model_with_its_overlaps_resolved_from_the_same_weights(tiny_cache, tmp_path, capsys):
    argv = ["bench", "--data", str(tiny_cache.root), "--out", str(tmp_path / "b"), "--name", "resolved", "--quick",
            "--test-stride", "8", "--ddpm-stride", "16", "--results", str(tmp_path / "r.md"),
            "--models", "ded-ahead", "ded-ahead-resolved"]
    assert main(argv) == 0
    plain, resolved = (json.loads((tmp_path / "b" / "results" / f"{name}.json").read_text())
                       for name in ("ded-ahead", "ded-ahead-resolved"))
    assert resolved["train"] == plain["train"]  # the same run, not trained again
    model, payload = load_model(tmp_path / "b" / "checkpoints" / "ded-ahead-resolved.pt")
    assert model.config.joint.resolve_overlaps and payload["config"]["model"]["joint"]["resolve_overlaps"] is True
    weights, _ = load_model(tmp_path / "b" / "checkpoints" / "ded-ahead.pt")
    assert all(torch.equal(a, b) for a, b in zip(weights.state_dict().values(), model.state_dict().values(), strict=True))
    scene = resolved["result"]["scene"]
    assert scene["overlap_agents"] <= plain["result"]["scene"]["overlap_agents"]
    assert "DED + road ahead (overlaps resolved)" in (tmp_path / "r.md").read_text()
    capsys.readouterr()
    assert main(argv) == 0 and "training" not in capsys.readouterr().out  # both kept


# ----------------------------------------------------------------- the training penalty (joint.overlap_weight)
def test_overlap_depth_is_the_shorter_way_apart_and_zero_where_boxes_do_not_meet():
    length, width = torch.tensor([[4.0, 5.0]]), torch.tensor([[2.0, 1.8]])
    front = length / 2  # NGSIM: each box's centre half its own length behind the position
    leader, follower = _paths((0.0, 10.0, 0.0)), _paths((0.3, 8.0, 0.0))  # fronts 2 m apart, 0.3 m across
    depth = overlap_depth(follower.float()[None], leader.float()[None], length, width, front)[0]
    # centres 8 - 2 = 6 and 10 - 2.5 = 7.5: along 4.5 - 1.5 = 3.0; across 1.9 - 0.3 = 1.6: the shorter, 1.6 m
    assert torch.allclose(depth, torch.full((S,), 1.6))
    apart = overlap_depth(_paths((0.0, 0.0, 0.0)).float()[None], leader.float()[None], length, width, front)[0]
    assert (apart == 0).all()  # 10 m apart along the road: no overlap
    beside = overlap_depth(_paths((2.0, 8.0, 0.0)).float()[None], leader.float()[None], length, width, front)[0]
    assert (beside == 0).all()  # 2.0 m across, boxes 1.9 m wide together: no overlap


def test_overlap_depth_draws_the_box_behind_a_front_bumper_and_around_a_centre():
    """A 4 m car whose front is 8 m behind a 12 m truck's front, in the same lane (wide boxes, so that the
    along way apart is the shorter): with front-bumper positions the box centres are 10 and 14, 4 m apart
    against 8 m of reach, 4 m of overlap; with centre positions they are 8 m apart and just touch."""
    length, width = torch.tensor([[4.0, 12.0]]), torch.tensor([[5.0, 5.0]])
    car, truck = _paths((0.0, 12.0, 0.0)).float()[None], _paths((0.0, 20.0, 0.0)).float()[None]
    bumper = overlap_depth(car, truck, length, width, length / 2)[0]
    assert torch.allclose(bumper, torch.full((S,), 4.0))
    assert torch.allclose(overlap_depth(truck, car, length.flip(1), width, (length / 2).flip(1))[0], bumper)
    assert (overlap_depth(car, truck, length, width, torch.zeros(1, 2))[0] == 0).all()


def test_the_training_penalty_is_zero_where_no_futures_meet_and_pushes_meeting_ones_apart(tiny_cache):
    """The penalty on the decoded scene futures: 0 where no two neighbours' footprints meet, positive where
    two are made to meet, and its gradient moves them apart."""
    model = DED(replace(tiny_config("ded-joint"), joint=replace(tiny_config("ded-joint").joint,
                                                                overlap_weight=1.0)))
    batch = collate_scenes([SceneDataset(tiny_cache, "all", stride=25)[i] for i in range(2)])
    inputs = model.encode(batch, batch.agent_valid, scene_wide=True)
    position = batch.position[inputs.grid]
    a = 0
    b = int(inputs.neighbours.index[a][inputs.neighbours.valid[a]][0])
    # every agent on a road of its own (10 m apart across, in the scene's frame): nothing meets
    t = torch.arange(1, S + 1).float() * 0.2
    lanes = 10.0 * torch.arange(position.shape[0]).float()
    truth = torch.stack([lanes[:, None].expand(-1, S), 30.0 * t.expand(position.shape[0], -1)], dim=-1) - position[:, None]
    assert float(model.overlap_loss(batch, inputs, truth)) == 0.0
    # one agent's future drawn onto its nearest neighbour's (in the scene's frame): they meet at every step
    a = 0
    b = int(inputs.neighbours.index[a][inputs.neighbours.valid[a]][0])
    position = batch.position[inputs.grid]
    moved = truth.clone()
    moved[a] = truth[b] + position[b] - position[a] + torch.tensor([0.1, 0.5])
    moved.requires_grad_(True)
    penalty = model.overlap_loss(batch, inputs, moved)
    assert float(penalty) > 0
    penalty.backward()
    step = 10
    apart = (moved[a, step] + position[a]) - (moved[b, step] + position[b])  # (x, y) a from b, m
    # descending the gradient moves each agent away from the other (a: 0.1 m left, 0.5 m ahead of b)
    assert float((-moved.grad[a, step] * apart).sum()) > 0
    assert float((-moved.grad[b, step] * apart).sum()) < 0


def test_the_training_penalty_enters_the_loss_and_needs_the_joint_stage(tiny_cache):
    model = DED(replace(tiny_config("ded-joint"), joint=replace(tiny_config("ded-joint").joint,
                                                                overlap_weight=2.0))).train()
    batch = collate_scenes([SceneDataset(tiny_cache, "all", stride=25)[i] for i in range(2)])
    for layer in ("joint.rounds.0.out",):  # a joint stage that moves the paths
        torch.nn.init.normal_(model.get_submodule(layer).weight, std=0.1)
    # the same weights without the penalty (copied before a loss moves the endpoint noise's average)
    plain = DED(tiny_config("ded-joint")).train()
    plain.load_state_dict(model.state_dict())
    torch.manual_seed(3)
    terms = model.loss(batch, "all")
    assert "overlap" in terms.parts and torch.isfinite(terms.parts["overlap"]) and float(terms.parts["overlap"]) > 0
    # the total differs by exactly the weight times the penalty
    torch.manual_seed(3)
    without = plain.loss(batch, "all")
    assert "overlap" not in without.parts
    torch.testing.assert_close(terms.total - without.total, 2.0 * terms.parts["overlap"])
    with pytest.raises(ValueError, match="joint.rounds >= 1"):
        replace(tiny_config("ded-ahead").joint, overlap_weight=1.0)
    with pytest.raises(ValueError, match="overlap_weight must be >= 0"):
        replace(tiny_config("ded-joint").joint, overlap_weight=-1.0)


def test_the_bench_row_trained_apart_is_keyed_apart_and_the_others_keep_their_keys(tiny_cache, tmp_path):
    """``ded-joint-gbt-apart`` trains with the penalty (its own key); a row without it keeps the key it had
    before ``joint.overlap_weight`` existed (``KEYED_ONLY_OFF_DEFAULT``)."""
    from ded.bench.entries import BenchSettings, entry_named
    from ded.bench.plans import Job, plan_job

    settings = BenchSettings(data=tiny_cache.root, out=tmp_path / "out", name="x")
    plain = plan_job(Job(entry_named("ded-joint-gbt"), 0, "ded-joint-gbt"), settings, "k")
    apart = plan_job(Job(entry_named("ded-joint-gbt-apart"), 0, "ded-joint-gbt-apart"), settings, "k")
    assert "overlap_weight" not in plain.inputs["config"]["model"]["joint"]
    assert apart.inputs["config"]["model"]["joint"]["overlap_weight"] == 50 and apart.key != plain.key
    assert apart.run.config.model.joint.overlap_weight == 50
    assert entry_named("ded-joint-gbt-apart-resolved").derived_from == "ded-joint-gbt-apart-tuned"
