"""The house: one registry, one config path, one sampler interface, one standardiser, inference
without Lightning."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from helpers import small_ded_config

from ded.cli import build_parser
from ded.errors import DedError
from ded.models.baselines.mid import MIDStyle
from ded.models.ded.model import DED
from ded.models.diffusion import SAMPLER_FIELDS, DiffusionConfig, SamplerChange
from ded.models.registry import ARCHITECTURES, TRAINED, UNTRAINED, tiny_config
from ded.models.standardiser import ResidualStandardiser
from ded.training.config import default_train_block, resolve_run_config, train_block_names


def _choices(command: str) -> tuple[str, ...]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return tuple(next(a for a in sub._actions if a.dest == "model").choices)


def test_model_choices_come_from_the_registry():
    assert _choices("train") == TRAINED and _choices("evaluate") == UNTRAINED
    assert set(TRAINED) | set(UNTRAINED) == set(ARCHITECTURES)
    assert {"ded", "mid", "pecnet", "vlstm", "cslstm", "cslstm-m"} <= set(TRAINED)


def test_inference_never_imports_lightning(tiny_cache):
    code = (
        "import sys\nfrom ded.cli import main\n"
        f"assert main(['evaluate', '--data', {str(tiny_cache.root)!r}, '--model', 'cv-kalman', '--stride', '20',"
        " '--bootstrap', '10']) == 0\n"
        "assert 'lightning' not in sys.modules and 'ded.training' not in sys.modules, 'lightning was imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_train_block_is_chosen_by_the_data_and_shared_by_every_model():
    assert {"real", "sim", "demo", "full"} <= set(train_block_names())
    assert default_train_block(["us101-like-v1-seed0-rec0", "us101-like-v1-seed3-rec1"]) == "sim"
    assert default_train_block(["us101-0750am-0805am-partial"]) == "real"
    assert default_train_block(["us101-like-v1-seed0-rec0", "trajectories-0750am-0805am"]) == "real"
    blocks = {name: resolve_run_config(name, recording_names=["x"]).train for name in TRAINED}
    assert len({repr(block) for block in blocks.values()}) == 1  # the same block under every preset
    real = blocks["ded"]
    assert (real.learning_rate, real.max_steps, real.lr_schedule, real.threads) == (5e-4, 3000, "cosine", 1)
    demo = resolve_run_config("ded", preset="ded-demo", recording_names=["x"]).train  # the preset names it
    assert (demo.max_minutes, demo.max_train_scenes) == (3.0, 300)
    named = resolve_run_config("mid", train_block="demo", recording_names=["x"]).train
    assert named == demo
    with pytest.raises(DedError, match="unknown train block 'nope'.*real"):
        resolve_run_config("ded", train_block="nope")


def test_every_override_goes_through_one_validated_merge():
    config = resolve_run_config("ded", overrides=["model.diffusion.num_samples=8", "train.max_minutes=2"])
    assert config.model.diffusion.num_samples == 8 and config.train.max_minutes == 2
    base = {"model": {"num_modes": 3}, "train": {"seed": 4}}
    resumed = resolve_run_config("ded", base=base, overrides=["train.patience=1"])
    assert (resumed.model.num_modes, resumed.train.seed, resumed.train.patience) == (3, 4, 1)
    with pytest.raises(DedError, match="sample_steps must be in"):
        resolve_run_config("ded", overrides=["model.diffusion.sample_steps=500"])
    with pytest.raises(DedError, match="num_mode"):
        resolve_run_config("ded", overrides=["model.num_mode=3"])
    with pytest.raises(DedError, match="unknown variant"):
        resolve_run_config("ded", overrides=["model.variant=variant9"])


def test_the_sampler_interface_changes_sampling_fields_only():
    for model in (DED(small_ded_config()), MIDStyle(tiny_config("mid"))):
        configured = model.diffusion_settings()
        with model.sampling(SamplerChange(sampler="ddpm", num_samples=3)) as described:
            assert described["sampler"] == "ddpm" and described["S"] == configured.diffusion_steps
            assert described["M"] == 3 and model.config.diffusion.num_samples == 3
        assert model.diffusion_settings() == configured  # restored
        # a structural or unknown field cannot even be written: the change holds the sampling fields only
        assert "diffusion_steps" not in SAMPLER_FIELDS and "schedule" not in SAMPLER_FIELDS
        with pytest.raises(TypeError, match="diffusion_steps"):
            model.set_sampler(SamplerChange(diffusion_steps=10))
        with pytest.raises(TypeError, match="steps"):
            model.set_sampler(SamplerChange(steps=3))
        with pytest.raises(ValueError, match="sample_steps"):
            model.set_sampler(SamplerChange(sample_steps=configured.diffusion_steps + 1))
        assert model.diffusion_settings() == configured
    no_ed = DED(small_ded_config(variant="variant2"))
    assert no_ed.sampler_description() is None
    with pytest.raises(ValueError, match="no diffusion sampler"):
        no_ed.set_sampler(SamplerChange(num_samples=4))


def test_a_sampler_change_is_typed_and_validated_once_where_it_is_applied():
    settings = DiffusionConfig(diffusion_steps=40, sample_steps=4, num_samples=8)
    changed = SamplerChange(num_samples=3, eta=1).apply(settings)
    assert (changed.num_samples, changed.eta, changed.sample_steps) == (3, 1.0, 4) and isinstance(changed.eta, float)
    assert settings.num_samples == 8  # replaced, never changed in place
    assert SamplerChange().apply(settings) == settings
    # a value of the wrong type is refused when the change is written, with the field named
    for bad, field in ((dict(num_samples="8"), "num_samples"), (dict(sample_steps=True), "sample_steps"),
                       (dict(eta="0"), "eta")):
        with pytest.raises(TypeError, match=f"SamplerChange.{field}"):
            SamplerChange(**bad)
    # an out-of-range value when it is applied, by DiffusionConfig.validate, with the field named
    for bad, message in ((dict(num_samples=0), "num_samples must be positive"),
                         (dict(sample_steps=41), "sample_steps must be in"), (dict(eta=-1.0), "eta"),
                         (dict(sampler="euler"), "unknown sampler 'euler'"),
                         (dict(clip_denoised=-1.0), "clip_denoised")):
        with pytest.raises(ValueError, match=message):
            SamplerChange(**bad).apply(settings)
    # S is DDIM's: with DDPM (all T steps) any other S is refused, T itself is allowed
    ddpm = SamplerChange(sampler="ddpm").apply(settings)
    with pytest.raises(ValueError, match="DDIM's S, but this model samples with DDPM"):
        SamplerChange(sample_steps=4).apply(ddpm)
    assert SamplerChange(sample_steps=40).apply(ddpm).sample_steps == 40


@pytest.mark.parametrize("event, shape", [("endpoint", (2,)), ("path", (25, 2))])
def test_the_standardiser_round_trips_with_sample_axes(event, shape):
    torch.manual_seed(0)
    standardiser = ResidualStandardiser(event)
    standardiser.mean.copy_(torch.randn(shape))
    standardiser.std.copy_(torch.rand(shape) + 0.5)
    velocity = torch.randn(4, 2) * 10
    x = torch.randn(4, *shape) * 3
    z = standardiser.encode(x, velocity)
    torch.testing.assert_close(standardiser.decode(z, velocity), x)
    # samples (A, M, *E) decode against one velocity per agent
    samples = torch.stack([z, 2 * z, -z], dim=1)
    decoded = standardiser.decode(samples, velocity)
    torch.testing.assert_close(decoded[:, 0], x)
    torch.testing.assert_close(decoded[:, 1], standardiser.decode(2 * z, velocity))
    absolute = ResidualStandardiser(event, from_constant_velocity=False)
    torch.testing.assert_close(absolute.encode(x, velocity), x)


def test_a_step_budget_stops_inside_an_epoch_and_validates_the_last_steps(tiny_cache, tmp_path):
    from ded.training.train import plan_run, train

    plan = plan_run(tiny_cache.root, tmp_path / "run", model="vlstm", overrides=[
        "model.encoder_hidden=8", "model.decoder_hidden=16", "train.max_steps=3", "train.batch_size=2",
        "train.max_minutes=0", "train.train_stride=4", "train.val_stride=20", "train.threads=1"])
    summary = train(plan, progress=False)
    assert summary["optimiser_steps"] == 3 and summary["train_scenes"] > 3 * 2  # stopped inside the first epoch
    assert (tmp_path / "run" / "best.pt").is_file() and summary["best_val_rmse_5s_m"] < float("inf")
