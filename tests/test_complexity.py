"""Table II's counts: parameters, FLOPs (what torch's counter misses made up for) and latency."""

from __future__ import annotations

import pytest
import torch
from test_contract import small_ded_config
from torch import nn

from ded.data.synthetic import synthetic_scene
from ded.evaluation.complexity import complexity_report, count_parameters, measure_latency
from ded.evaluation.flops import count_flops, format_flops, rnn_flops
from ded.models.baselines.mid import MIDConfig, MIDDenoiserConfig, MIDStyle
from ded.models.baselines.pecnet import PECNetConfig, PECNetStyle
from ded.models.ded import DED
from ded.models.ded_config import GuidanceConfig
from ded.models.diffusion import DiffusionConfig


class Linear(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.layer = nn.Linear(7, 5)

    def forward(self, x):
        return self.layer(x)


class Recurrent(nn.Module):
    def __init__(self, cls=nn.LSTM) -> None:
        super().__init__()
        self.rnn = cls(3, 8, num_layers=2, batch_first=True)
        self.head = nn.Linear(8, 2)

    def forward(self, x):
        out, _ = self.rnn(x)
        return self.head(out[:, -1])


class Attention(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.encoder = nn.TransformerEncoder(
            nn.TransformerEncoderLayer(16, 2, dim_feedforward=32, batch_first=True), num_layers=1,
            enable_nested_tensor=False,
        )

    def forward(self, x):
        return self.encoder(x)


def test_linear_flops_are_two_macs():
    report = count_flops(Linear(), torch.zeros(4, 7))
    assert report.total == 2 * 4 * 7 * 5
    assert report.inclusive["layer"] == report.total


@pytest.mark.parametrize("cls,gates", [(nn.LSTM, 4), (nn.GRU, 3)])
def test_rnn_counted_once_analytically_or_by_the_counter(cls, gates):
    model = Recurrent(cls)
    batch, steps = 5, 6
    report = count_flops(model, torch.zeros(batch, steps, 3))
    expected_rnn = 2 * batch * steps * gates * 8 * ((3 + 8) + (8 + 8))  # two layers
    assert rnn_flops(model.rnn, (torch.zeros(batch, steps, 3),)) == expected_rnn
    assert report.inclusive["rnn"] == pytest.approx(expected_rnn, rel=0.05)  # GRU: the counter's own mm
    assert report.inclusive["head"] == 2 * batch * 8 * 2
    if cls is nn.LSTM:  # the counter alone sees 0 for nn.LSTM on CPU: the hook fills it in
        assert report.analytic["rnn"] == expected_rnn
        assert "aten.mkldnn_rnn_layer" not in report.uncounted_ops


def test_attention_in_eval_mode_is_counted_and_fast_path_restored():
    model = Attention()
    report = count_flops(model, torch.zeros(2, 10, 16))
    per_token = 2 * (16 * 48 + 16 * 16 + 16 * 32 + 32 * 16)  # in-proj, out-proj, feed-forward
    attention = 2 * 2 * (10 * 10 * 16)  # Q K^T and A V
    assert report.total == 2 * 10 * per_token + 2 * attention
    assert torch.backends.mha.get_fastpath_enabled()


def test_synthetic_scene_is_one_full_scene_of_targets():
    batch = synthetic_scene(100, seed=3)
    assert batch.num_scenes == 1 and int(batch.agent_valid.sum()) == 100
    assert bool(batch.history_valid.all()) and int(batch.target_mask("test").sum()) == 100
    again = synthetic_scene(100, seed=3)
    assert torch.equal(batch.history, again.history)
    with pytest.raises(ValueError):
        synthetic_scene(0)


def small_models():
    torch.manual_seed(0)
    ded = DED(small_ded_config())
    pecnet = PECNetStyle(PECNetConfig(num_modes=3))
    mid = MIDStyle(MIDConfig(guidance=GuidanceConfig(hidden=16, heads=2, max_neighbours=6),
                             diffusion=DiffusionConfig(diffusion_steps=40, sample_steps=4, num_samples=4),
                             denoiser=MIDDenoiserConfig(d_model=16, heads=2, layers=1, feedforward=32)))
    return {"ded": ded, "pecnet": pecnet, "mid": mid}


@pytest.mark.parametrize("name", ["ded", "pecnet", "mid"])
def test_every_submodule_that_runs_is_charged(name):
    model = small_models()[name]
    report = count_flops(model, synthetic_scene(12))
    assert report.total > 0
    assert report.zero_flop_modules(depth=1) == []
    for child in report.top_level:
        if report.used(child):
            assert report.inclusive[child] > 0, child
    # only the training-time posterior encoder of the CVAE may stay idle at inference
    idle = [child for child in report.top_level if not report.used(child)]
    assert idle == (["encode_latent"] if name == "pecnet" else [])


@pytest.mark.parametrize("name", ["ded", "mid"])
def test_diffusion_flops_include_every_sampling_step(name):
    model = small_models()[name]
    batch = synthetic_scene(8)
    denoiser = "diffusion"  # the one Gaussian diffusion, whose denoiser runs at every step
    counts = {}
    for steps in (1, 2, 4):
        model.set_sampler(sample_steps=steps)
        counts[steps] = count_flops(model, batch).inclusive[denoiser]
    # every step costs the same (ED's terms of the condition alone are computed once per run, so the
    # count is affine in S rather than proportional: the same increment per step)
    per_step = counts[2] - counts[1]
    assert per_step > 0.5 * counts[1]
    assert counts[4] - counts[2] == pytest.approx(2 * per_step, rel=1e-6)


def test_report_and_latency():
    model = small_models()["pecnet"]
    report = complexity_report(model, num_agents=10, repeats=2, warmup=0)
    assert report["parameters"] == count_parameters(model) > 0
    assert report["flops_per_scene"] > 0 and report["settings"]["agents_per_scene"] == 10
    latency = report["latency_ms_per_scene"]
    assert latency["threads"] == 1 and 0 < latency["min_ms"] <= latency["median_ms"]
    assert torch.get_num_threads() >= 1
    with pytest.raises(ValueError):
        measure_latency(model, synthetic_scene(2), repeats=0)
    assert format_flops(1.23e9) == "1.23 GFLOPs" and format_flops(0) == "0 FLOPs"
