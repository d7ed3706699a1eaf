"""`ded-joint`: the joint stage over the neighbours' decoded futures and the scene-consistent endpoint sampler."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from ded.config import load_preset
from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.errors import DedError
from ded.evaluation.calibration_tuning import tune_calibration
from ded.evaluation.diagnostics import diagnose
from ded.models.ded.config import JointConfig
from ded.models.ded.joint import JointRefiner, scene_neighbours
from ded.models.ded.model import DED
from ded.models.diffusion import SamplerChange
from ded.models.registry import tiny_config

JOINT_LAYERS = ("joint.rounds.0.out", "diffusion.denoiser.output", "diffusion.denoiser.scene_blocks.0.out")


def _scenes(tiny_cache, partition="all", stride=25, count=4):
    dataset = SceneDataset(tiny_cache, partition, stride=stride)
    return [dataset[i] for i in range(count)]


def _fitted(tiny_cache, name="ded-joint", randomise=JOINT_LAYERS, **joint) -> DED:
    """A tiny model of ``name``, its statistics fitted, the layers that start at zero drawn at random."""
    torch.manual_seed(0)
    config = tiny_config(name)
    if joint:
        config = replace(config, joint=replace(config.joint, **joint))
    model = DED(config)
    model.fit_statistics(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    for layer in randomise:
        torch.nn.init.normal_(model.get_submodule(layer).weight, std=0.1)
    return model.eval()


def _subset(scene, keep):
    """The scene with only the agents at ``keep`` (indices), in that order."""
    fields = ("history", "history_valid", "future", "future_valid", "anchor_position", "is_target", "partition",
              "lane_id", "vehicle_id", "track", "length_m", "width_m", "vehicle_class")
    return replace(scene, **{f: getattr(scene, f)[keep] for f in fields if getattr(scene, f) is not None})


def test_shapes_loss_and_description(tiny_cache):
    model = _fitted(tiny_cache)
    batch = collate_scenes(_scenes(tiny_cache))
    prediction = model.predict(batch, noise_seed=0)
    b, n = batch.agent_valid.shape
    k = model.num_modes
    assert prediction.trajectories.shape == (b, n, k, 25, 2) and prediction.sigma.shape == (b, n, k, 25, 2)
    valid = batch.agent_valid
    assert torch.isfinite(prediction.trajectories[valid]).all()
    assert (prediction.sigma[valid] >= model.config.decoder.min_sigma_m).all()
    model.train()
    terms = model.loss(batch, "all")
    assert torch.isfinite(terms.total) and terms.targets == int(batch.target_mask("all").sum())
    assert model.name == "ded-joint"
    assert model.describe()["joint"] == {"rounds": 1, "scene_sampling": True, "resolve_overlaps": False}
    assert "joint" not in DED(tiny_config("ded-ahead")).describe()  # ded-ahead's description as it was


@pytest.mark.parametrize("joint", [{}, {"rounds": 2}, {"scene_sampling": False}, {"rounds": 0}])
def test_a_fresh_joint_stage_gives_ded_aheads_output(tiny_cache, joint):
    """With the refinement and the scene attention at their zero initialisation, ded-joint's output is
    ded-ahead's with the same weights (round 0 is the decoder's output), for every agent and for the targets."""
    ahead = _fitted(tiny_cache, "ded-ahead", randomise=("diffusion.denoiser.output",))
    fresh = DED(replace(tiny_config("ded-joint"), joint=replace(tiny_config("ded-joint").joint, **joint))).eval()
    missing, unexpected = fresh.load_state_dict(ahead.state_dict(), strict=False)
    assert not unexpected
    assert all(key.startswith(("joint.", "diffusion.denoiser.scene_blocks.")) for key in missing)
    batch = collate_scenes(_scenes(tiny_cache))
    for select in (None, batch.target_mask("val")):
        ours, theirs = fresh.predict(batch, select, noise_seed=2), ahead.predict(batch, select, noise_seed=2)
        keep = batch.agent_valid if select is None else select
        torch.testing.assert_close(ours.trajectories[keep], theirs.trajectories[keep], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(ours.sigma[keep], theirs.sigma[keep], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(ours.probs[keep], theirs.probs[keep], atol=1e-5, rtol=1e-5)


def test_an_agent_alone_in_its_scene_is_independent_of_other_scenes(tiny_cache):
    """No agent of another scene is a neighbour, even one at the same place in its own scene's frame: the
    lone agent's prediction is the same alone and beside any other scene; and the agents of a scene
    predicted in another order are the same predictions in that order."""
    model = _fitted(tiny_cache)
    scenes = _scenes(tiny_cache)
    crowded = max(scenes, key=lambda s: s.num_agents)
    assert crowded.num_agents >= 4
    lone = _subset(crowded, [0])
    alone = model.predict(collate_scenes([lone]), noise_seed=1)
    # the other scene: the crowded one pressed into 5 % of its length, so that in its own frame every agent
    # stands inside the lone agent's window in the lone one's (both centred on their agents' mean)
    centre = crowded.anchor_position.mean(0)
    around = replace(crowded, anchor_position=centre + 0.05 * (crowded.anchor_position - centre))
    for other in (crowded, around, _subset(crowded, list(range(crowded.num_agents))[::-1])):
        beside = model.predict(collate_scenes([lone, other]), noise_seed=1)
        torch.testing.assert_close(beside.trajectories[0, :1], alone.trajectories[0, :1], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(beside.probs[0, :1], alone.probs[0, :1], atol=1e-5, rtol=1e-5)
    order = np.random.default_rng(0).permutation(crowded.num_agents)
    straight = model.predict(collate_scenes([crowded]), noise_seed=1)
    permuted = model.predict(collate_scenes([_subset(crowded, order)]), noise_seed=1)
    torch.testing.assert_close(permuted.trajectories[0], straight.trajectories[0, order], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(permuted.probs[0], straight.probs[0, order], atol=1e-5, rtol=1e-5)


def _two_scenes():
    """Scene 0: agents 0 and 1 on one lane, 1 leads 0 by 20 m; scene 1: agent 2 at agent 0's place (its own
    scene's frame) and agent 3 far from it."""
    position = torch.tensor([[[0.0, 0.0], [0.0, 20.0]], [[0.0, 0.0], [0.0, 500.0]]])  # (B=2, N=2, 2) m
    velocity = torch.tensor([[[0.0, 20.0], [0.0, 18.0]], [[0.0, 20.0], [0.0, 25.0]]])
    return position, velocity, torch.ones(2, 2, dtype=torch.bool)


def test_the_refinement_reads_its_neighbours_futures_and_no_one_elses():
    config = JointConfig(rounds=2, d_model=16, heads=2, feedforward=32, max_neighbours=4)
    position, velocity, agents = _two_scenes()
    neighbours = scene_neighbours(position, velocity, agents, config)
    assert neighbours.valid.tolist() == [[True], [True], [False], [False]]  # J = 1 here: the other agent
    assert neighbours.index[:2, 0].tolist() == [1, 0] and neighbours.scene.tolist() == [0, 0, 1, 1]
    torch.manual_seed(0)
    refiner = JointRefiner(config, guidance_dim=8, min_sigma_m=0.05)
    for step in refiner.rounds:
        torch.nn.init.normal_(step.out.weight, std=0.1)
    k = 3
    cv = velocity.reshape(4, 1, 1, 2) * torch.linspace(0.2, 5.0, 25)[None, None, :, None]  # (A, 1, 25, 2)
    mu = (cv + 0.3 * torch.randn(4, k, 25, 2)).requires_grad_(True)
    sigma = torch.rand(4, k, 25, 2) + 0.1
    rho = torch.zeros(4, k, 25)
    probs = torch.softmax(torch.randn(4, k), -1)
    refined, refined_sigma, refined_rho = refiner(mu, sigma, rho, probs, torch.randn(4, 8), velocity.reshape(4, 2),
                                                  neighbours)
    assert refined.shape == mu.shape and (refined_sigma > 0.05).all() and refined_rho is rho
    assert not torch.allclose(refined, mu)
    # agent 0's refined paths depend on its leader's decoded paths, not on agent 2's (another scene, same place)
    gradient, = torch.autograd.grad(refined[0].sum(), mu, retain_graph=True)
    assert gradient[1].abs().sum() > 0 and gradient[2].abs().sum() == 0 and gradient[3].abs().sum() == 0
    # and an agent without a neighbour in its scene is refined from its own paths alone
    gradient, = torch.autograd.grad(refined[2].sum(), mu)
    assert gradient[2].abs().sum() > 0 and gradient[[0, 1, 3]].abs().sum() == 0


def test_gradients_flow_through_every_joint_part(tiny_cache):
    model = _fitted(tiny_cache).train()
    batch = collate_scenes(_scenes(tiny_cache))
    model.trained_steps.fill_(model.config.regime.mse_warmup_steps)  # the exact NLL
    model.loss(batch, "all").total.backward()
    for name in ("joint.rounds.0.gap.0", "joint.rounds.0.neighbour", "joint.rounds.0.query", "joint.rounds.0.own",
                 "diffusion.denoiser.scene_blocks.0.key_value", "diffusion.denoiser.scene_blocks.0.relation.0",
                 "decoder.out", "guidance.query"):
        grad = model.get_submodule(name).weight.grad
        assert grad is not None and grad.abs().sum() > 0, name


class GivenStart:
    """x_T given for every agent (the sampler's noise; DDIM with eta = 0 draws nothing else)."""

    def __init__(self, x_t):
        self.x_t = x_t

    def __len__(self):
        return self.x_t.shape[0]

    def normal(self, shape, draw, dtype=None, device=None):
        assert draw == 0
        return self.x_t.to(dtype=dtype or self.x_t.dtype)


def test_one_draw_is_one_future_of_the_scene(tiny_cache):
    """With the scene sampler, draw m of an agent is a function of draw m of its neighbours (one joint
    draw of the scene): a change of one neighbour's x_T at draw m moves the agent's draw m only, and no
    agent of another scene; without it, every agent's draws are its own."""
    scenes = _scenes(tiny_cache)
    crowded = sorted(scenes, key=lambda s: -s.num_agents)[:2]
    batch = collate_scenes(crowded)
    for scene_sampling in (True, False):
        model = _fitted(tiny_cache, scene_sampling=scene_sampling,
                        randomise=[layer for layer in JOINT_LAYERS if scene_sampling or "scene" not in layer])
        inputs = model.encode(batch, batch.agent_valid)
        neighbours = inputs.neighbours
        agent = int(neighbours.valid.any(1).nonzero()[0, 0])  # an agent with a neighbour, and its nearest
        neighbour = int(neighbours.index[agent, 0])
        m = model.config.diffusion.num_samples
        x_t = torch.randn(len(neighbours), m, 2, generator=torch.Generator().manual_seed(0))
        moved = x_t.clone()
        moved[neighbour, 3] += 2.0
        # the clamp of the predicted x_0 off: a random denoiser's predictions saturate it at every draw
        with torch.no_grad(), model.sampling(SamplerChange(clip_denoised=0.0)):
            samples = model.sample_endpoints(replace(inputs, noise=GivenStart(x_t)))
            again = model.sample_endpoints(replace(inputs, noise=GivenStart(moved)))
        changed = (again - samples).abs().amax(-1) > 1e-6  # (A, M)
        other_scene = neighbours.scene != neighbours.scene[neighbour]
        assert changed[neighbour, 3] and not changed[neighbour, :3].any() and not changed[other_scene].any()
        if scene_sampling:
            assert changed[agent, 3] and not changed[agent, :3].any() and not changed[agent, 4:].any()
        else:
            assert changed.sum() == 1


def test_the_diagnostics_and_the_tuning_take_a_joint_model(tiny_cache):
    model = _fitted(tiny_cache)
    val = SceneDataset(tiny_cache, "val", stride=10)
    table = diagnose(model, val)
    tuning = tune_calibration(model, val, temperatures=(1.0,), logit_weights=(0.0, 1.0))
    assert table["targets"]["all"] == tuning["targets"] > 0
    assert all(np.isfinite(table["rows"]["calibrated"]["all"]))


def test_the_preset_is_ded_aheads_with_the_joint_stages():
    joint, ahead = load_preset("ded-joint-cpu"), load_preset("ded-ahead-cpu")
    stages = joint["model"].pop("joint")
    assert joint == ahead  # nothing else differs: the preset inherits ded-ahead-cpu's
    assert stages["rounds"] >= 1 and stages["scene_sampling"] is True


def test_bad_joint_settings_and_the_onnx_export_are_refused():
    from ded.deploy.onnx_export import SceneGraph

    with pytest.raises(ValueError, match="joint.rounds"):
        JointConfig(rounds=-1)
    with pytest.raises(ValueError, match="full DED"):
        replace(tiny_config("ded-joint"), variant="variant2")
    with pytest.raises(DedError, match="ded-joint"):
        SceneGraph(DED(replace(tiny_config("ded-joint"), road_context=False, road_context_last_second=False)))
    plain = replace(tiny_config("ded"), road_context=False, road_context_last_second=False)
    with pytest.raises(DedError, match="resolves the overlaps"):
        SceneGraph(DED(replace(plain, joint=replace(plain.joint, resolve_overlaps=True))))


def test_the_scene_denoiser_reuses_its_relation_terms_to_the_same_numbers():
    from ded.models.diffusion import Denoiser

    position, velocity, agents = _two_scenes()
    neighbours = scene_neighbours(position, velocity, agents, JointConfig(max_neighbours=4))
    torch.manual_seed(0)
    denoiser = Denoiser(8, hidden=16, depth=2, scene_attention=True, scene_heads=2, scene_width=8)
    for layer in ("output", "scene_blocks.0.out", "scene_blocks.1.out"):
        torch.nn.init.normal_(denoiser.get_submodule(layer).weight, std=0.1)
    e, cond, k = torch.randn(4, 5, 2), torch.randn(4, 1, 8), torch.tensor(7)
    direct = denoiser(e, k, cond, scene=neighbours)
    sampler = denoiser.on_scene(neighbours).conditioned(cond)  # the terms of cond and relations computed once
    torch.testing.assert_close(sampler(e, k), direct)
    torch.testing.assert_close(sampler(e, k), direct)
    with pytest.raises(ValueError, match="scene"):
        denoiser(e, k, cond)
    with pytest.raises(ValueError, match="scene"):
        Denoiser(8, hidden=16, depth=2)(e, k, cond, scene=neighbours)
