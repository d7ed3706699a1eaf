"""The checkpoint format: format 4 at the top level with its checksums, format 1 (commit c8276d5) still
loads and scores exactly as it did, unknown and newer formats are refused with their version."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import small_ded_config

from ded.errors import DedError
from ded.evaluation.evaluate import evaluate
from ded.models.base import TrajectoryModel
from ded.models.checkpoint import FORMAT_VERSION, load_checkpoint, load_model, save_checkpoint
from ded.models.ded.config import CalibrationConfig
from ded.models.ded.model import DED
from ded.models.diffusion import SamplerChange

FIXTURES = Path(__file__).parent / "data" / "checkpoints-c8276d5"
EXPECTED = json.loads((FIXTURES / "expected.json").read_text())
METRICS = ("rmse_m", "rmse_ci95_m", "ade_m", "fde_m", "min_ade_m", "min_fde_m", "k", "mr_2m", "nll", "n_targets",
           "n_vehicles", "n_scenes")


class AsAtC8276d5(TrajectoryModel):
    """A model predicted as ded did at c8276d5: every agent of each scene (whatever is selected), its
    noise from torch's global generator (which ``evaluate`` seeds once), never keyed per prediction."""

    def __init__(self, model: TrajectoryModel) -> None:
        super().__init__()
        self.model = model
        self.name, self.most_likely = model.name, model.most_likely

    def predict(self, batch, select=None, noise_seed=None):
        return self.model.predict(batch, None, noise_seed=None)

    def describe(self) -> dict:
        return self.model.describe()

    def diffusion_settings(self):
        return self.model.diffusion_settings()


@pytest.mark.parametrize("name", ["ded", "mid", "pecnet"])
def test_a_format_1_checkpoint_scores_as_it_did_at_c8276d5(tiny_cache, name):
    raw = torch.load(FIXTURES / f"{name}.pt", weights_only=True)
    assert raw["format_version"] == 1 and "architecture" not in raw  # really the old layout
    model, payload = load_model(FIXTURES / f"{name}.pt")
    assert payload["format_version"] == FORMAT_VERSION and payload["architecture"] == name
    assert payload["upgraded_from_format"] == 1
    call = EXPECTED[name]["evaluate"]
    as_then = AsAtC8276d5(model)  # as then: every agent, one global generator
    assert sum(p.numel() for p in as_then.parameters()) == sum(p.numel() for p in model.parameters())
    result = evaluate(as_then, tiny_cache, call["partition"], stride=call["stride"], batch_size=call["batch_size"],
                      n_boot=call["n_boot"], seed=call["seed"])
    for key in METRICS:
        expected = EXPECTED[name][key]
        if expected is None:
            assert result[key] is None, key
        else:
            np.testing.assert_allclose(result[key], expected, rtol=1e-6, atol=1e-9, err_msg=key)
    if name != "pecnet":
        assert result["sampler"]["sampler"] == "ddim" and result["sampler"]["S"] == 10


def test_format_4_is_written_with_the_architecture_on_top_and_checksums(tmp_path):
    model = DED(small_ded_config(variant="variant2"))
    save_checkpoint(tmp_path / "m.pt", "ded", model, {"model": {}, "train": {}})
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    assert payload["format_version"] == 4 and payload["architecture"] == "ded"
    assert set(payload["checksums"]["state_dict"]) == set(payload["state_dict"])
    assert set(payload["checksums"]["fields"]) == set(payload) - {"state_dict", "checksums"}
    assert payload["model"] == "ded-variant2"
    assert "standardiser.mean" in payload["state_dict"] and "trained_steps" in payload["state_dict"]


@pytest.mark.parametrize("version, message", [(FORMAT_VERSION + 1, f"newer than the format {FORMAT_VERSION}"),
                                              ("x", f"'x' is not the format {FORMAT_VERSION}")])
def test_unknown_and_newer_formats_are_refused(tmp_path, version, message):
    payload = torch.load(FIXTURES / "pecnet.pt", weights_only=True)
    payload["format_version"] = version
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(DedError, match=message):
        load_checkpoint(tmp_path / "future.pt")


def test_only_sampling_settings_of_a_trained_model_may_be_overridden():
    model, _ = load_model(FIXTURES / "ded.pt", SamplerChange(sample_steps=3, num_samples=4))
    assert model.sampler_description()["S"] == 3 and model.sampler_description()["M"] == 4
    # a structural change cannot be written: the typed change holds the sampling fields only
    with pytest.raises(TypeError, match="diffusion_steps"):
        load_model(FIXTURES / "ded.pt", SamplerChange(diffusion_steps=50))
    with pytest.raises(TypeError, match="num_modes"):
        load_model(FIXTURES / "ded.pt", SamplerChange(num_modes=3))
    with pytest.raises(TypeError, match="a SamplerChange.*not key=value strings"):  # the old form, refused
        load_model(FIXTURES / "ded.pt", ["diffusion.num_samples=4"])
    with pytest.raises(DedError, match="no diffusion sampler"):
        load_model(FIXTURES / "pecnet.pt", SamplerChange(sample_steps=3))
    # S is DDIM's: asking for it with DDPM is an error, not silently ignored
    with pytest.raises(DedError, match="DDIM's S, but this model samples with DDPM"):
        load_model(FIXTURES / "ded.pt", SamplerChange(sampler="ddpm", sample_steps=3))
    # a bad value is refused once, where the change is applied, with the field (and the file) named
    with pytest.raises(DedError, match="ded.pt: num_samples must be positive, got 0"):
        load_model(FIXTURES / "ded.pt", SamplerChange(num_samples=0))
    # DED's calibration changes no weights and may be set too
    tuned, _ = load_model(FIXTURES / "ded.pt", calibration=CalibrationConfig(logit_weight=0.5, temperature=2))
    assert (tuned.config.calibration.logit_weight, tuned.config.calibration.temperature) == (0.5, 2.0)
    with pytest.raises(DedError, match="only sampling settings"):
        load_model(FIXTURES / "mid.pt", calibration=CalibrationConfig(logit_weight=0.5))
    with pytest.raises(ValueError, match="temperature must be positive"):
        CalibrationConfig(temperature=0.0)


@pytest.mark.parametrize("name", ["ded", "mid"])
def test_a_change_at_load_time_is_the_same_as_set_sampler(tiny_cache, name):
    from ded.data.scenes import SceneDataset, scene_loader

    change = SamplerChange(num_samples=5, sample_steps=4, eta=0.5)
    at_load, _ = load_model(FIXTURES / f"{name}.pt", change)
    afterwards, _ = load_model(FIXTURES / f"{name}.pt")
    assert afterwards.sampler_description() != at_load.sampler_description()
    afterwards.set_sampler(change)
    assert afterwards.config == at_load.config
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "val", stride=20), batch_size=4)))
    mask = batch.target_mask("val")
    first, second = at_load.predict(batch, mask, noise_seed=3), afterwards.predict(batch, mask, noise_seed=3)
    torch.testing.assert_close(first.trajectories, second.trajectories, rtol=0, atol=0)
    torch.testing.assert_close(first.probs, second.probs, rtol=0, atol=0)
    # and evaluate names the sampler it ran at, the model's own
    result = evaluate(at_load, tiny_cache, "val", stride=20, n_boot=10, seed=3)
    assert result["sampler"] == at_load.sampler_description() and result["sampler"]["M"] == 5


def test_a_format_1_run_is_not_resumed_but_can_be_fine_tuned(tiny_cache, tmp_path):
    from ded.training.train import plan_run

    run = tmp_path / "old-run"
    (run / "lightning").mkdir(parents=True)
    (run / "best.pt").write_bytes((FIXTURES / "mid.pt").read_bytes())
    (run / "lightning" / "last.ckpt").write_bytes(b"")
    with pytest.raises(DedError, match="older ded.*--init-from"):
        plan_run(tiny_cache.root, run, resume=True)
    plan = plan_run(tiny_cache.root, tmp_path / "new-run", init_from=run / "best.pt")
    assert plan.architecture == "mid" and "diffusion.denoiser.out.weight" in plan.init_state


def test_resume_keeps_the_run_config_unless_a_block_or_preset_is_named(tiny_cache, tmp_path):
    from ded.config import to_dict
    from ded.training.config import resolve_run_config
    from ded.training.train import plan_run

    run = tmp_path / "run"
    config = resolve_run_config("ded", preset="ded-demo", overrides=["train.max_epochs=1", "model.num_modes=2"])
    save_checkpoint(run / "best.pt", "ded", DED(config.model), to_dict(config))
    kept = plan_run(tiny_cache.root, run, resume=True).config
    assert kept.train.max_epochs == 1 and kept.model.num_modes == 2
    blocked = plan_run(tiny_cache.root, run, resume=True, train_block="real").config
    assert blocked.train.max_steps == 3000 and blocked.model.num_modes == 2  # the run's model, the real block
    preset = plan_run(tiny_cache.root, run, resume=True, preset="ded-demo").config
    assert preset.train.max_epochs == 6 and preset.model.num_modes == 6  # the preset, as a new run
