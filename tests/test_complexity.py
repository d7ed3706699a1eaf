"""Table II's counts: parameters, FLOPs (what torch's counter misses made up for) and latency."""

from __future__ import annotations

from dataclasses import fields

import pytest
import torch
from helpers import small_ded_config
from torch import nn

from ded.data.batch import Batch
from ded.data.synthetic import synthetic_scene
from ded.evaluation.complexity import complexity_report, count_parameters, measure_latency
from ded.evaluation.flops import count_flops, format_flops, rnn_flops
from ded.models.baselines.mid import MIDConfig, MIDDenoiserConfig, MIDStyle
from ded.models.baselines.pecnet import PECNetConfig, PECNetStyle
from ded.models.ded.config import GuidanceConfig
from ded.models.ded.model import DED
from ded.models.diffusion import DiffusionConfig, SamplerChange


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
        model.set_sampler(SamplerChange(sample_steps=steps))
        counts[steps] = count_flops(model, batch).inclusive[denoiser]
    # every step costs the same (ED's terms of the condition alone are computed once per run, so the
    # count is affine in S rather than proportional: the same increment per step)
    per_step = counts[2] - counts[1]
    assert per_step > 0.5 * counts[1]
    assert counts[4] - counts[2] == pytest.approx(2 * per_step, rel=1e-6)


def _twice(scene: Batch) -> Batch:
    """The same scene twice: a batch of B = 2 identical scenes."""
    return Batch(**{f.name: None if getattr(scene, f.name) is None else torch.cat([getattr(scene, f.name)] * 2)
                    for f in fields(Batch)})


def test_report_and_latency():
    """The report's parameters, FLOPs and latency are those of the model and the scene, measured on
    the threads asked for (restored afterwards), over the repeats asked for, in inference mode."""
    model = small_models()["pecnet"].train()
    passes = []  # (threads, training, inference mode) of every forward pass

    def probe(module, inputs) -> None:
        passes.append((torch.get_num_threads(), module.training, torch.is_inference_mode_enabled()))

    handle = model.register_forward_pre_hook(probe)
    before = torch.get_num_threads()
    asked = 1 if before > 1 else 2
    rng = torch.random.get_rng_state()
    try:
        report = complexity_report(model, num_agents=10, threads=asked, repeats=4, warmup=2)
    finally:
        handle.remove()
        threads_after = torch.get_num_threads()
        torch.set_num_threads(before)  # a broken restore must not slow the rest of the session
    assert threads_after == before
    # one pass under the FLOP counter, then warm-up + repeats timed passes on the threads asked for
    assert len(passes) == 1 + 2 + 4
    assert [threads for threads, _, _ in passes[1:]] == [asked] * 6
    assert not any(training for _, training, _ in passes) and all(inference for _, _, inference in passes)
    assert model.training and torch.equal(torch.random.get_rng_state(), rng)  # the caller's state is back

    # parameters: every trainable parameter, no buffer (the standardiser's are not weights)
    assert report["parameters"] == sum(p.numel() for p in model.parameters()) > 0
    assert sum(b.numel() for b in model.buffers()) > 0
    frozen = sum(p.numel() for p in model.predictor.parameters())
    model.predictor.requires_grad_(False)
    assert count_parameters(model) == report["parameters"] - frozen
    assert count_parameters(model, trainable_only=False) == report["parameters"]

    # FLOPs: those of one counted pass over the same scene, all charged to a submodule or the model
    scene = synthetic_scene(10, seed=0)
    flops = count_flops(model, scene, seed=0)
    assert report["flops"] == report["flops_per_scene"] == flops.total > 0
    assert report["gflops_per_scene"] == pytest.approx(flops.total / 1e9)
    assert sum(report["flops_by_submodule"].values()) == flops.total
    assert report["modules_not_run"] == ["encode_latent"] and report["zero_flop_modules"] == []
    settings = report["settings"]
    assert settings["agents_per_scene"] == 10 and settings["scenes"] == 1 and settings["threads"] == asked

    # latency: positive order statistics of the timed passes, with the settings echoed
    latency = report["latency_ms_per_scene"]
    assert 0 < latency["min_ms"] <= latency["median_ms"] <= latency["p90_ms"]
    assert latency["min_ms"] <= latency["mean_ms"]
    assert (latency["repeats"], latency["warmup"], latency["threads"], latency["scenes"]) == (4, 2, asked, 1)

    # per scene: two copies of the scene cost twice the FLOPs of one, the same per scene
    two = complexity_report(model, batch=_twice(scene), repeats=1, warmup=0)
    assert two["flops"] == 2 * flops.total and two["flops_per_scene"] == flops.total
    assert two["settings"]["scenes"] == two["latency_ms_per_scene"]["scenes"] == 2
    assert two["settings"]["agents_per_scene"] == 10
    assert format_flops(1.23e9) == "1.23 GFLOPs" and format_flops(0) == "0 FLOPs"


class _Clock:
    """A stand-in for ``time``: the clock moves only when a pass says so."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def perf_counter(self) -> float:
        return self.now_s


class _Timed(nn.Module):
    """Forward passes that take the given milliseconds on ``clock``, one after the other."""

    def __init__(self, clock: _Clock, durations_ms: list[float]) -> None:
        super().__init__()
        self.clock, self.durations_ms, self.calls = clock, durations_ms, 0

    def forward(self, batch):
        self.clock.now_s += 1e-3 * self.durations_ms[self.calls]
        self.calls += 1


def test_latency_is_per_scene_over_the_timed_repeats(monkeypatch):
    """With a clock the test controls (no real timing): warm-up passes are left out, each timed pass is
    divided by the scenes, and median, p90, mean and min are those of the timed passes."""
    import ded.timing as timing

    clock = _Clock()
    monkeypatch.setattr(timing, "time", clock)  # the one timing loop of the project
    model = _Timed(clock, [1.0, 4.0, 36.0, 9.0, 49.0, 16.0, 25.0, 100.0])  # two warm-up passes, five timed
    latency = measure_latency(model, _twice(synthetic_scene(3)), repeats=5, warmup=2)
    assert model.calls == 2 + 5
    # per scene, the timed passes are 18, 4.5, 24.5, 8 and 12.5 ms
    assert latency["median_ms"] == pytest.approx(12.5)
    assert latency["mean_ms"] == pytest.approx(13.5)
    assert latency["min_ms"] == pytest.approx(4.5)
    assert latency["p90_ms"] == pytest.approx(18.0 + 0.6 * (24.5 - 18.0))  # numpy's linear interpolation
    assert latency["scenes"] == 2 and latency["repeats"] == 5 and latency["warmup"] == 2


def test_latency_refuses_bad_settings_and_restores_the_threads_after_a_failure():
    class Failing(nn.Module):
        def forward(self, batch):
            raise RuntimeError("the model failed")

    batch = synthetic_scene(2)
    for bad in ({"repeats": 0}, {"warmup": -1}, {"threads": 0}):
        with pytest.raises(ValueError):
            measure_latency(Failing(), batch, **bad)
    before = torch.get_num_threads()
    model = Failing().train()
    try:
        with pytest.raises(RuntimeError, match="the model failed"):
            measure_latency(model, batch, threads=1 if before > 1 else 2)
        assert torch.get_num_threads() == before and model.training
    finally:
        torch.set_num_threads(before)
