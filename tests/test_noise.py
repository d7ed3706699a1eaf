"""Sampling noise keyed per prediction: no prediction depends on the batch it came in."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import build
from scipy import stats

from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.evaluation.evaluate import evaluate
from ded.models.ded.config import VARIANTS, DEDConfig
from ded.models.noise import KeyedNoise, prediction_keys
from ded.models.registry import STOCHASTIC

# every model whose predictions draw noise (DED as each variant with its ED, which is where DED draws)
NOISY = [f"ded:{v}" for v in VARIANTS if DEDConfig(variant=v).use_ed] + [name for name in STOCHASTIC if name != "ded"]


def test_keyed_normals_are_standard_and_depend_on_the_key_only():
    keys = prediction_keys(torch.tensor([0, 0, 1]), torch.tensor([5, 6, 5]), torch.tensor([100, 100, 100]), seed=0)
    assert len(set(keys.tolist())) == 3
    noise = KeyedNoise(keys)
    block = noise.normal((16, 2), draw=0)
    assert block.shape == (3, 16, 2) and block.dtype == torch.float32
    alone = KeyedNoise(keys[1:2]).normal((16, 2), draw=0)
    torch.testing.assert_close(alone[0], block[1], rtol=0, atol=0)  # the neighbours do not matter
    assert not torch.equal(noise.normal((16, 2), draw=1), block)  # each draw its own numbers
    assert not torch.equal(block[0], block[1])
    other_seed = prediction_keys(torch.tensor([0]), torch.tensor([5]), torch.tensor([100]), seed=1)
    assert other_seed.item() != keys[0].item()
    many = KeyedNoise(torch.arange(400)).normal((250,), draw=3).double().numpy().ravel()
    assert abs(many.mean()) < 0.02 and abs(many.std() - 1) < 0.02
    assert stats.kstest(many, "norm").pvalue > 1e-3


@pytest.mark.parametrize("name", NOISY)
def test_a_prediction_does_not_depend_on_its_batch(tiny_cache, name):
    dataset = SceneDataset(tiny_cache, "val", stride=7)
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    model = build(name, batches).eval()
    scenes = [dataset[i] for i in range(4)]
    together = collate_scenes(scenes)
    mask = together.target_mask("val")
    torch.manual_seed(1)  # the global generator must not matter
    joint = model.predict(together, mask, noise_seed=3)  # equal up to float32 rounding of other batch shapes
    for i, scene in enumerate(scenes):
        alone = collate_scenes([scene])
        torch.manual_seed(100 + i)
        single = model.predict(alone, alone.target_mask("val"), noise_seed=3)
        n = scene.num_agents
        keep = mask[i, :n]
        torch.testing.assert_close(single.trajectories[0][keep], joint.trajectories[i, :n][keep], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(single.probs[0][keep], joint.probs[i, :n][keep], atol=1e-5, rtol=1e-5)
    other = model.predict(together, mask, noise_seed=4)  # another seed: other samples (full DED: other probabilities)
    same = torch.allclose(other.trajectories[mask], joint.trajectories[mask]) and \
        torch.allclose(other.probs[mask], joint.probs[mask])
    assert not same


def test_evaluate_is_the_same_at_any_batch_size(tiny_cache):
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    model = build("ded:full", batches)
    small = evaluate(model, tiny_cache, "val", stride=5, batch_size=1, n_boot=10, seed=2)
    large = evaluate(model, tiny_cache, "val", stride=5, batch_size=16, n_boot=10, seed=2)
    assert np.asarray(small["rmse_m"]) == pytest.approx(np.asarray(large["rmse_m"]), abs=1e-5)
    assert small["min_fde_m"] == pytest.approx(large["min_fde_m"], abs=1e-5)
