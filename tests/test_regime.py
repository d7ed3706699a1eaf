"""DED's step-counted regime, its decoder layouts and priors, heads for the scored agents only,
checkpoint format 2 read as 3, the calibration tuned on val and the diagnostics."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from helpers import small_ded_config

from ded.cli import main
from ded.config import to_dict
from ded.data.scenes import SceneDataset, scene_loader
from ded.evaluation.calibration_tuning import tune_calibration
from ded.evaluation.diagnostics import diagnose
from ded.models.checkpoint import load_model, save_checkpoint, upgrade
from ded.models.ded.config import DecoderConfig, RegimeConfig
from ded.models.ded.model import DED
from ded.models.paths import constant_velocity_path, path_prior
from ded.training.config import RunConfig


def _fitted(tiny_cache, **overrides) -> DED:
    torch.manual_seed(0)
    model = DED(small_ded_config(**overrides))
    model.fit_statistics(scene_loader(SceneDataset(tiny_cache, "train", stride=10), batch_size=8))
    return model


@pytest.fixture(scope="module")
def batch(tiny_cache):
    return next(iter(scene_loader(SceneDataset(tiny_cache, "all", stride=25), batch_size=3)))


def _randomise_head(model: DED) -> None:
    torch.nn.init.normal_(model.decoder.out.weight, std=0.05)


@pytest.mark.parametrize("attention", ["cross", "self"])
def test_decoder_priors(attention):
    """With a zero head the mean is the prior: cv ignores the endpoint, anchored passes through it,
    gated goes half way (g = 0.5 at initialisation)."""
    from ded.models.ded.decoder import TrajectoryDecoder

    torch.manual_seed(0)
    a, k = 4, 3
    features, valid = torch.randn(a, 16, 7), torch.ones(a, 16, dtype=torch.bool)
    guidance, velocity = torch.randn(a, 10), torch.randn(a, 2) * 5
    endpoints = torch.randn(a, k, 2) * 10
    cv = constant_velocity_path(velocity)[:, None].expand(a, k, 25, 2)
    anchored = path_prior(velocity.repeat_interleave(k, 0), endpoints.reshape(-1, 2)).reshape(a, k, 25, 2)
    for prior, expected in (("cv", cv), ("anchored", anchored), ("gated", (cv + anchored) / 2)):
        config = DecoderConfig(d_model=16, heads=2, layers=1, feedforward=32, attention=attention, prior=prior)
        mu, sigma, rho = TrajectoryDecoder(config, 10)(features, valid, guidance, velocity, endpoints)
        assert mu.shape == sigma.shape == (a, k, 25, 2) and rho.shape == (a, k, 25)
        torch.testing.assert_close(mu, expected, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(anchored[:, :, -1], endpoints, atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="queries must divide"):
        DecoderConfig(queries=4)
    with pytest.raises(ValueError, match="unknown decoder prior"):
        DecoderConfig(prior="spline")


def test_cross_attention_decodes_each_mode_from_its_own_endpoint(tiny_cache, batch):
    """K modes in one batch: a mode's trajectory depends on its endpoint only, not on the others'."""
    model = _fitted(tiny_cache).eval()
    _randomise_head(model)
    torch.nn.init.normal_(model.decoder.endpoint.weight)
    inputs = model.encode(batch, batch.agent_valid)
    endpoints = torch.randn(inputs.features.shape[0], 3, 2) * 5
    changed = endpoints.clone()
    changed[:, 2] += 20.0
    with torch.no_grad():
        mu, _, _ = model.decoder(inputs.features, inputs.valid, inputs.guidance, inputs.velocity, endpoints)
        other, _, _ = model.decoder(inputs.features, inputs.valid, inputs.guidance, inputs.velocity, changed)
    torch.testing.assert_close(mu[:, :2], other[:, :2])
    assert (mu[:, 2] - other[:, 2]).abs().max() > 1e-3


def test_heads_run_only_for_the_selected_agents(tiny_cache, batch):
    """forward(batch, select) gives the selected agents what the whole-scene pass gives them (GE still
    sees every agent), and padding elsewhere; deterministic without ED's sampling (variant 2)."""
    model = _fitted(tiny_cache, variant="variant2").eval()
    _randomise_head(model)
    select = batch.agent_valid.clone()
    select[:, ::2] = False
    with torch.no_grad():
        whole, part = model(batch), model(batch, select)
    torch.testing.assert_close(part.trajectories[select], whole.trajectories[select])
    torch.testing.assert_close(part.probs[select], whole.probs[select])
    skipped = batch.agent_valid & ~select
    assert (part.trajectories[skipped] == 0).all()


def test_warm_up_counts_optimiser_steps_and_survives_a_fine_tune(tiny_cache, batch):
    model = _fitted(tiny_cache, regime=RegimeConfig(mse_warmup_steps=3))
    assert not model.final_regime() and model.steps == 0
    model.trained_steps += 3
    assert model.final_regime() and model.regime_change(3) is not None and model.regime_change(4) is None
    # the count travels with the weights: a model built from the state dict is past its warm-up
    again = DED(model.config)
    again.load_state_dict(model.state_dict())
    assert again.steps == 3 and again.final_regime()


def test_own_endpoints_and_the_fitted_noise(tiny_cache, batch):
    """TP is trained on its own calibrated endpoints for the configured share, the rest on the truth
    plus noise whose size follows the calibrated endpoints' error."""
    model = _fitted(tiny_cache, regime=RegimeConfig(own_endpoint_share=1.0, noise_momentum=0.0,
                                                    endpoint_noise_m=[0.01, 0.01]))
    model.train()
    mask = batch.target_mask("all")
    inputs = model.encode(batch, mask)
    endpoint = batch.future[mask][:, -1]
    torch.manual_seed(1)
    condition, own = model._training_condition(inputs, endpoint)
    assert own.all()
    error = (condition - endpoint).square().mean(0).sqrt()
    # momentum 0: the noise is exactly the RMS error of the endpoints just chosen
    torch.testing.assert_close(model.endpoint_noise, error)
    assert (model.endpoint_noise > 0.05).all()  # an untrained EP is metres off, not 1 cm
    # the candidates were drawn in eval mode; the model is still training afterwards
    assert model.training and model.proposer.training
    # share 0: the truth plus the noise, which stays as it is
    model.config = replace(model.config, regime=RegimeConfig(own_endpoint_share=0.0))
    before = model.endpoint_noise.clone()
    condition, own = model._training_condition(inputs, endpoint)
    assert not own.any() and torch.equal(model.endpoint_noise, before)
    parts = model.loss(batch, "all").parts
    assert float(parts["own_endpoints"]) == 0.0


def test_a_format_2_checkpoint_is_read_with_its_layout(tmp_path, tiny_cache, batch):
    """Format 2 (epoch regimes, self-attention TP with the anchored prior) loads as format 3 with
    that layout written into its config, and predicts exactly as it did."""
    config = small_ded_config(variant="variant2")
    config = replace(config, decoder=replace(config.decoder, attention="self", prior="anchored"))
    model = DED(config)
    _randomise_head(model)
    save_checkpoint(tmp_path / "new.pt", "ded", model, to_dict(RunConfig(model=config)))
    payload = torch.load(tmp_path / "new.pt", weights_only=True)
    old = dict(payload, format_version=2)
    state = dict(payload["state_dict"])
    state.pop("trained_steps"), state.pop("endpoint_noise")
    old["state_dict"] = {**state, "epoch": torch.tensor(3)}
    old_model = old["config"]["model"]
    old_model["decoder"].pop("attention"), old_model["decoder"].pop("prior"), old_model["decoder"].pop("queries")
    for key in ("own_endpoint_share", "fit_noise", "noise_momentum", "mse_warmup_steps"):
        old_model["regime"].pop(key)
    old_model["regime"].update(switch_epoch=2, mse_warmup_epochs=1)
    torch.save(old, tmp_path / "old.pt")
    read, upgraded = load_model(tmp_path / "old.pt")
    assert upgraded["format_version"] == 4 and upgraded["upgraded_from_format"] == 2
    assert read.config.decoder.attention == "self" and read.config.decoder.prior == "anchored"
    assert read.steps == 0
    with torch.no_grad():
        torch.testing.assert_close(read.eval()(batch).trajectories, model.eval()(batch).trajectories)
    assert upgrade(upgraded) is upgraded


def test_calibration_tuning_and_diagnostics(tiny_cache, tmp_path, capsys):
    model = _fitted(tiny_cache).eval()
    _randomise_head(model)
    val = SceneDataset(tiny_cache, "val", stride=5)
    tuning = tune_calibration(model, val, temperatures=(0.5, 1.0), logit_weights=(0.0, 1.0, 4.0))
    assert len(tuning["grid"]) == 6 and tuning["targets"] > 0
    # (true by construction, as the next one: the constructed case below tells the settings apart)
    assert tuning["best"]["val_rmse_5s_m"] <= tuning["paper_rule_val_rmse_5s_m"]
    table = diagnose(model, val)
    rows, n = table["rows"], table["targets"]
    assert n["all"] == n["lane_change"] + n["lane_keep"] == tuning["targets"]
    # the oracle is at least as good as any choice among the same decoded candidates
    for choice in ("calibrated", "ep_logits"):
        assert rows["nearest_candidate"]["all"][-1] <= rows[choice]["all"][-1] + 1e-6
    # the CLI prints the same table and refuses a model without EP and ED
    save_checkpoint(tmp_path / "d.pt", "ded", model, to_dict(RunConfig(model=model.config)))
    assert main(["diagnose", "--checkpoint", str(tmp_path / "d.pt"), "--data", str(tiny_cache.root),
                 "--stride", "5", "--json", str(tmp_path / "d.json")]) == 0
    assert "TP decoded from the true endpoint (oracle)" in capsys.readouterr().out
    variant = DED(small_ded_config(variant="variant3"))
    save_checkpoint(tmp_path / "v.pt", "ded", variant, to_dict(RunConfig(model=variant.config)))
    assert main(["diagnose", "--checkpoint", str(tmp_path / "v.pt"), "--data", str(tiny_cache.root)]) == 2
    assert "need a full DED" in capsys.readouterr().err


WRONG_BY_M = 10.0  # the wrong candidate's distance from the truth at 5 s


def _known_proposals(model: DED, monkeypatch) -> dict[str, int]:
    """Give ``model`` EP / ED outputs whose best calibration is known: of K = 3 candidates, one is the
    true endpoint, one ``WRONG_BY_M`` m along the road from it and one 30 m back. Even-numbered targets
    of a batch ("led astray") have the density favour the wrong one by 3 nats and EP's logits the right
    one by 1; odd-numbered ones ("well served") the density the right one by 6 nats and the logits the
    wrong one by 1. The right one wins for both iff 3 < logit_weight x temperature < 6.
    Returns the counts of both kinds, filled as the model runs."""
    truth: dict[str, torch.Tensor] = {}
    counts = {"led_astray": 0, "well_served": 0}
    encode = model.encode

    def encode_and_keep_the_truth(batch, select, noise_seed=None):
        truth["endpoint"] = batch.future[select][:, -1]  # (A, 2) m
        return encode(batch, select, noise_seed=noise_seed)

    def scored_proposals(inputs):
        endpoint = truth["endpoint"]
        a = len(endpoint)
        along = torch.tensor([0.0, 1.0])
        endpoints = torch.stack([endpoint, endpoint + WRONG_BY_M * along, endpoint - 30.0 * along], 1)  # (A, 3, 2)
        astray = torch.arange(a) % 2 == 0
        nll = torch.where(astray[:, None], torch.tensor([3.0, 0.0, 50.0]), torch.tensor([0.0, 6.0, 50.0]))
        logits = torch.where(astray[:, None], torch.tensor([1.0, 0.0, -20.0]), torch.tensor([0.0, 1.0, -20.0]))
        counts["led_astray"] += int(astray.sum())
        counts["well_served"] += int((~astray).sum())
        return endpoints, logits, nll, endpoints[:, 1:2].expand(a, 8, 2)  # ED's samples: the wrong one

    monkeypatch.setattr(model, "encode", encode_and_keep_the_truth)
    monkeypatch.setattr(model, "scored_proposals", scored_proposals)
    return counts


def test_the_tuned_calibration_beats_the_paper_rule_where_the_logits_know_better(tiny_cache, monkeypatch):
    """A case where the density misleads on some targets and EP's logits on others: the tuner finds the
    one setting that serves both (temperature 1, logit weight 4, by a strictly lower val RMSE than the
    paper's rule), and the diagnostics' calibrated choice falls short of the nearest candidate until
    the model is given that setting. The head is zero, so TP passes through its endpoint (the
    anchored prior): the errors at 5 s are the candidates' own."""
    model = _fitted(tiny_cache).eval()
    counts = _known_proposals(model, monkeypatch)
    val = SceneDataset(tiny_cache, "val", stride=5)
    tuning = tune_calibration(model, val, temperatures=(0.5, 1.0, 2.0), logit_weights=(0.0, 1.0, 4.0))
    n, astray, served = tuning["targets"], counts["led_astray"], counts["well_served"]
    assert astray + served == n and astray > 0 and served > 0
    rmse = {(row["temperature"], row["logit_weight"]): row["val_rmse_5s_m"] for row in tuning["grid"]}
    paper = WRONG_BY_M * (astray / n) ** 0.5  # the density's choice: wrong for the led-astray targets
    logits_rule = WRONG_BY_M * (served / n) ** 0.5  # weight x temperature 8: the logits' choice
    assert tuning["paper_rule_val_rmse_5s_m"] == pytest.approx(paper, abs=1e-3)
    for setting, value in rmse.items():
        expected = 0.0 if setting == (1.0, 4.0) else logits_rule if setting == (2.0, 4.0) else paper
        assert value == pytest.approx(expected, abs=1e-3), setting
    assert (tuning["best"]["temperature"], tuning["best"]["logit_weight"]) == (1.0, 4.0)
    assert tuning["best"]["val_rmse_5s_m"] < tuning["paper_rule_val_rmse_5s_m"] - 1.0

    # the diagnostics on the same outputs: the paper's rule (the model's calibration) and EP's logits
    # each pick the wrong candidate for one kind of target, the oracle never
    rows = diagnose(model, val)["rows"]
    assert rows["nearest_candidate"]["all"][-1] == pytest.approx(0.0, abs=1e-3)
    assert rows["tp_true_endpoint"]["all"][-1] == pytest.approx(0.0, abs=1e-3)
    assert rows["calibrated"]["all"][-1] == pytest.approx(paper, abs=1e-3)
    assert rows["ep_logits"]["all"][-1] == pytest.approx(logits_rule, abs=1e-3)
    assert rows["nearest_candidate"]["all"][-1] < rows["calibrated"]["all"][-1] - 1.0
    assert rows["ed_mean"]["all"][-1] == pytest.approx(WRONG_BY_M, abs=1e-3)
    # given the tuned setting, the model's calibrated choice is the nearest candidate
    model.config = replace(model.config, calibration=replace(model.config.calibration, temperature=1.0,
                                                             logit_weight=4.0))
    assert diagnose(model, val)["rows"]["calibrated"]["all"][-1] == pytest.approx(0.0, abs=1e-3)


def test_no_checkpoint_with_worse_gaussians_than_cv_kalman_is_selected(tmp_path, tiny_cache, monkeypatch, capsys):
    """The checkpoint rule: a validation whose NLL is worse than CV-Kalman's on the same val subset is
    never selected; if none meets it, best.pt holds the final weights and says so."""
    import ded.training.train as training

    small = ["--set", "model.guidance.hidden=16", "--set", "model.endpoint.d_model=16",
             "--set", "model.decoder.d_model=16", "--set", "model.diffusion.hidden=32",
             "--set", "model.regime.mse_warmup_steps=0", "--set", "train.val_stride=10"]
    argv = ["train", "--data", str(tiny_cache.root), "--config", "ded-demo", "--max-steps", "4",
            "--set", "train.val_every_steps=2", "--no-progress", *small]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    summary = __import__("json").loads((tmp_path / "a" / "train-summary.json").read_text())
    assert summary["cv_kalman_val_nll"] is not None and summary["trained_steps"] == 4
    monkeypatch.setattr(training, "kalman_val_nll", lambda *args: -1e9)  # a bar no model meets
    capsys.readouterr()
    assert main([*argv, "--out", str(tmp_path / "b")]) == 0
    assert "no validation had an NLL at most CV-Kalman's" in capsys.readouterr().out
    _, payload = load_model(tmp_path / "b" / "best.pt")
    assert "not a selection" in payload["train"]["selection_note"] and payload["train"]["optimiser_steps"] == 4


def test_a_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path, tiny_cache, monkeypatch,
                                                                               capsys):
    from ded.models.baselines.vlstm import VanillaLSTM as VLSTM

    original, calls = VLSTM.loss, {"n": 0}

    def loss(self, batch, partition="train"):
        terms = original(self, batch, partition)
        calls["n"] += 1
        if calls["n"] >= 4 and self.training:  # the 4th training step diverges
            terms.total = terms.total * float("nan")
        return terms

    monkeypatch.setattr(VLSTM, "loss", loss)
    out = tmp_path / "run"
    code = main(["train", "--data", str(tiny_cache.root), "--model", "vlstm", "--out", str(out), "--max-steps", "8",
                 "--set", "train.val_every_steps=2", "--set", "train.nll_rule=false", "--set", "train.val_stride=10",
                 "--set", "model.encoder_hidden=16", "--set", "model.decoder_hidden=32",
                 "--set", "model.mse_warmup_steps=0", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert "the training loss is nan at optimiser step 4" in err and "training stopped" in err
    _, payload = load_model(out / "best.pt")  # the validation at step 2, intact
    assert payload["train"]["optimiser_steps"] == 2
    assert not list(out.glob(".*tmp"))


def test_extreme_but_finite_positions_give_finite_predictions(tmp_path, write_txt):
    """Vehicles at the edge of what the cache keeps to 1 mm (16 km down the road and across, ``ded.data.ranges``):
    every model's predictions stay finite; a million feet down the road is refused where it enters."""
    from helpers import build

    from conftest import straight_vehicle
    from ded.data.cache import TrajectoryCache, prepare
    from ded.data.ranges import MAX_POSITION_M
    from ded.data.scenes import SceneDataset, scene_loader
    from ded.errors import InputFileError
    from ded.units import FEET_TO_METRES

    edge_ft = 0.97 * MAX_POSITION_M / FEET_TO_METRES  # 52,000 ft, with room for 120 frames of travel

    def far(x_ft: float, y_ft: float) -> list[str]:
        lines = []
        for vehicle in range(1, 9):
            lines += straight_vehicle(vehicle, first=0, count=120, speed_ft_s=40.0 + vehicle,
                                      x_ft=x_ft + 12.0 * (vehicle % 3), y0_ft=y_ft + 60.0 * vehicle)
        return lines

    with pytest.raises(InputFileError, match="float32 keeps 1 mm"):
        prepare([write_txt(far(1e5, 1e6), "farther.txt")], tmp_path / "refused")
    prepare([write_txt(far(edge_ft, edge_ft - 1000.0), "far.txt")], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    batches = list(scene_loader(SceneDataset(cache, "all", stride=10), batch_size=4))
    for name in ("cv-kalman", "cslstm", "ded:full", "mid"):
        model = build(name, batches)
        prediction = model.predict(batches[0], batches[0].agent_valid, noise_seed=0)
        assert torch.isfinite(prediction.trajectories).all(), name
        assert torch.isfinite(prediction.probs).all(), name


def test_the_same_seed_gives_the_same_training_and_metrics(tmp_path, tiny_cache):
    """Two DED runs with one seed on the CPU: the same weights, val curve and test metrics, bit for bit."""
    import json

    from ded.evaluation.evaluate import evaluate

    small = ["--set", "model.guidance.hidden=16", "--set", "model.endpoint.d_model=16",
             "--set", "model.decoder.d_model=16", "--set", "model.diffusion.hidden=32", "--set", "train.val_stride=10"]
    results = []
    for name in ("a", "b"):
        assert main(["train", "--data", str(tiny_cache.root), "--config", "ded-demo", "--max-steps", "6",
                     "--set", "train.val_every_steps=3", "--set", "train.seed=7", "--no-progress", *small,
                     "--out", str(tmp_path / name)]) == 0
        model, _ = load_model(tmp_path / name / "best.pt")
        summary = json.loads((tmp_path / name / "train-summary.json").read_text())
        results.append((model.state_dict(), summary["best_val_rmse_5s_m"],
                        evaluate(model, tiny_cache, "val", stride=5, n_boot=20, seed=3)))
    (weights_a, val_a, metrics_a), (weights_b, val_b, metrics_b) = results
    assert all(torch.equal(weights_a[k], weights_b[k]) for k in weights_a)
    assert val_a == val_b
    for key in ("rmse_m", "nll", "min_fde_m", "rmse_ci95_m"):
        assert metrics_a[key] == metrics_b[key], key


def test_a_run_killed_with_sigkill_resumes_losing_at_most_the_checkpoint_interval(tmp_path, tiny_cache):
    """A real `ded train` process, killed with SIGKILL between validations, resumes with --resume from its
    periodic last.ckpt (written every train.checkpoint_minutes) and finishes its step budget."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    command = [sys.executable, "-m", "ded.cli", "train", "--data", str(tiny_cache.root), "--model", "vlstm",
               "--out", str(out), "--max-steps", "400", "--no-progress",
               "--set", "train.val_every_steps=1000", "--set", "train.checkpoint_minutes=0.01",
               "--set", "model.encoder_hidden=16", "--set", "model.decoder_hidden=32", "--set", "train.threads=1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    last = out / "lightning" / "last.ckpt"
    deadline = time.monotonic() + 240
    while not last.is_file() and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.2)
    time.sleep(1.5)  # a few more periodic writes
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert last.is_file(), process.stderr.read().decode()
    assert not (out / "best.pt").exists()  # killed before any validation: only the periodic checkpoint
    import torch

    saved_step = torch.load(last, weights_only=False, map_location="cpu")["global_step"]
    assert 0 < saved_step < 400
    assert not list((out / "lightning").glob(".*tmp"))  # never a half-written checkpoint in its place
    # starting again without --resume is refused; with it, the run goes on from the saved step to its budget
    again = subprocess.run(command, env=env, capture_output=True, text=True)
    assert again.returncode == 2 and "interrupted run" in again.stderr
    resumed = subprocess.run([*command, "--resume"], env=env, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads((out / "train-summary.json").read_text())
    assert summary["optimiser_steps"] == 400 and (out / "best.pt").is_file()
