"""The one contract every model answers: a Batch of scenes in, K modes with probabilities out."""

from __future__ import annotations

import pytest
import torch

from ded.data.scenes import SceneDataset, scene_loader
from ded.models.baselines.cslstm import ConvSocialLSTM, CSLSTMConfig
from ded.models.baselines.cv import ConstantVelocity
from ded.models.baselines.cv_kalman import CVKalman
from ded.models.baselines.mid import MIDConfig, MIDDenoiserConfig, MIDStyle
from ded.models.baselines.pecnet import PECNetConfig, PECNetStyle
from ded.models.baselines.vlstm import VanillaLSTM, VLSTMConfig
from ded.models.ded import DED
from ded.models.ded_config import DEDConfig, GuidanceConfig
from ded.models.diffusion import DiffusionConfig


def small_ded_config(**overrides) -> DEDConfig:
    """A DED small enough for unit tests."""
    from ded.models.ded_config import DecoderConfig, EndpointConfig, GuidanceConfig

    return DEDConfig(
        num_modes=overrides.pop("num_modes", 3),
        guidance=GuidanceConfig(hidden=16, heads=2, max_neighbours=6),
        diffusion=DiffusionConfig(diffusion_steps=40, sample_steps=4, num_samples=8, hidden=32, depth=1),
        endpoint=EndpointConfig(d_model=16, heads=2, layers=1, feedforward=32),
        decoder=DecoderConfig(d_model=16, heads=2, layers=1, feedforward=32),
        **overrides,
    )


def build(name: str, batches) -> torch.nn.Module:
    if name == "cv":
        return ConstantVelocity()
    if name == "cv-kalman":
        return CVKalman.fit(batches, partition="train")
    if name in ("cslstm", "cslstm-m"):
        torch.manual_seed(0)
        model = ConvSocialLSTM(CSLSTMConfig(encoder_hidden=16, decoder_hidden=32, conv1=8, conv2=4,
                                            manoeuvres=name == "cslstm-m"))
        torch.nn.init.normal_(model.out.weight, std=0.1)
        return model
    if name == "vlstm":
        torch.manual_seed(0)
        model = VanillaLSTM(VLSTMConfig(encoder_hidden=16, decoder_hidden=32))
        torch.nn.init.normal_(model.out.weight, std=0.1)  # not the zero init: a real, non-trivial output
        return model
    if name == "pecnet":
        torch.manual_seed(0)
        model = PECNetStyle(PECNetConfig(num_modes=3, past_hidden=[32, 16], decoder_hidden=[32], predictor_hidden=[32],
                                         latent_hidden=[32], pooling_dim=16, pooling_rounds=1))
        model.fit_endpoint_statistics(batches)
        torch.nn.init.normal_(model.predictor[-1].weight, std=0.1)
        return model
    if name == "mid":
        torch.manual_seed(0)
        model = MIDStyle(MIDConfig(guidance=GuidanceConfig(hidden=16, heads=2, max_neighbours=6),
                                   diffusion=DiffusionConfig(diffusion_steps=40, sample_steps=4, num_samples=8),
                                   denoiser=MIDDenoiserConfig(d_model=16, heads=2, layers=1, feedforward=32)))
        model.fit_endpoint_statistics(batches)
        torch.nn.init.normal_(model.denoiser.out.weight, std=0.1)
        return model
    variant = name.split(":")[1]
    torch.manual_seed(0)
    model = DED(small_ded_config(variant=variant))
    model.fit_endpoint_statistics(batches)
    return model


MODELS = ["cv", "cv-kalman", "vlstm", "cslstm", "cslstm-m", "pecnet", "mid", "ded:full", "ded:variant1", "ded:variant2", "ded:variant3"]


@pytest.mark.parametrize("name", MODELS)
def test_model_contract(tiny_cache, name):
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    model = build(name, batches)
    batch = batches[0]
    torch.manual_seed(1)
    first = model.predict(batch)
    b, n = batch.agent_valid.shape
    k = first.num_modes
    expected_k = {"cv": 1, "cv-kalman": 1, "vlstm": 1, "cslstm": 1, "cslstm-m": 6, "mid": 1,
                  "ded:variant3": 1}.get(name, 3)
    assert k == expected_k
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
