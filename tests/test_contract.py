"""The one contract every model answers: a Batch of scenes in, K modes with probabilities out."""

from __future__ import annotations

import pytest
import torch
from helpers import build

from ded.data.scenes import SceneDataset, scene_loader
from ded.models.ded.config import VARIANTS
from ded.models.registry import ARCHITECTURES

MODELS = [name for name in ARCHITECTURES if name != "ded"] + [f"ded:{v}" for v in VARIANTS]


@pytest.mark.parametrize("name", MODELS)
def test_model_contract(tiny_cache, name):
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    val_batches = list(scene_loader(SceneDataset(tiny_cache, "val", stride=20), batch_size=4))
    model = build(name, batches, val_batches)
    batch = batches[0]
    torch.manual_seed(1)
    first = model.predict(batch)
    b, n = batch.agent_valid.shape
    k = model.num_modes  # K as the model states it (its config: DED's num_modes, CS-LSTM(M)'s 6 manoeuvres, ...)
    assert k >= 1 and first.num_modes == k and model.describe().get("k", 1) == k
    assert first.trajectories.shape == (b, n, k, 25, 2)
    assert first.probs.shape == (b, n, k)
    torch.testing.assert_close(first.probs.sum(-1), torch.ones(b, n))
    assert (first.probs >= 0).all()
    valid = batch.agent_valid
    assert torch.isfinite(first.trajectories[valid]).all()
    if first.sigma is not None:
        assert (first.sigma[valid] > 0).all() and torch.isfinite(first.sigma[valid]).all()
        assert (first.rho[valid].abs() < 1).all()
    # the same seed gives the same output
    torch.manual_seed(1)
    second = model.predict(batch)
    torch.testing.assert_close(first.trajectories, second.trajectories)
    torch.testing.assert_close(first.probs, second.probs)
    # the most likely mode is the largest probability
    index = first.probs.argmax(-1)
    picked = first.trajectories.gather(2, index[..., None, None, None].expand(b, n, 1, 25, 2)).squeeze(2)
    torch.testing.assert_close(first.most_likely(), picked)
