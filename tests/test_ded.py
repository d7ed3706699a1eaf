"""DED's behaviour, not just its shapes: calibration, EP's isolation, the window, checkpoints, predict."""

from __future__ import annotations

import pickle
from dataclasses import replace

import pandas as pd
import pytest
import torch
from helpers import small_ded_config

from ded.cli import main
from ded.config import load_config, to_dict
from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.errors import DedError
from ded.models.checkpoint import load_checkpoint, load_model, save_checkpoint
from ded.models.ded.calibration import calibrate
from ded.models.ded.config import DEDConfig
from ded.models.ded.model import DED
from ded.training.config import RunConfig, run_config_schema


@pytest.fixture(scope="module")
def model_and_batch(tiny_cache):
    torch.manual_seed(0)
    model = DED(small_ded_config())
    model.fit_statistics(scene_loader(SceneDataset(tiny_cache, "train", stride=10), batch_size=8))
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "all", stride=25), batch_size=3)))
    return model.eval(), batch


def test_calibration_picks_lowest_nll():
    nll = torch.tensor([[3.0, 1.0, 2.0], [0.5, 4.0, -1.0]])
    logits = torch.tensor([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    probs = calibrate(nll, logits, temperature=1.0, logit_weight=0.0)
    assert probs.argmax(-1).tolist() == nll.argmin(-1).tolist() == [1, 2]
    torch.testing.assert_close(probs.sum(-1), torch.ones(2))
    # mixing in EP logits can change the most likely mode; it is still the largest probability
    mixed = calibrate(nll, logits, temperature=1.0, logit_weight=1.0)
    assert mixed.argmax(-1).tolist()[0] == 0
    # a candidate of infinite NLL gets probability 0, and the row stays a distribution
    inf = calibrate(torch.tensor([[float("inf"), 1.0]]), None, 1.0, 0.0)
    assert inf.tolist() == [[0.0, 1.0]]


def test_model_calibration_uses_the_density(model_and_batch):
    model, batch = model_and_batch
    inputs = model.encode(batch, batch.agent_valid)
    torch.manual_seed(3)
    candidates = model.candidates(inputs)
    torch.manual_seed(3)
    proposals, _ = model.proposer(inputs.features, inputs.valid)
    _, density = model.sample_density(inputs, model.config.diffusion.num_samples)
    nll = -density.log_prob(model.decode_endpoint(proposals, inputs.velocity))
    assert candidates.best.tolist() == nll.argmin(-1).tolist()
    assert candidates.best.tolist() == candidates.probs.argmax(-1).tolist()


def test_ep_ignores_the_neighbours(model_and_batch):
    model, batch = model_and_batch
    proposals = model.endpoint_proposals(batch)  # (B, N, K, 2)
    moved = replace(batch, history=batch.history.clone(), position=batch.position.clone())
    moved.history[:, 1:] += torch.randn_like(moved.history[:, 1:])  # every agent but agent 0 changes
    moved.position[:, 1:] += 5.0
    again = model.endpoint_proposals(moved)
    torch.testing.assert_close(again[:, 0], proposals[:, 0])
    assert not torch.allclose(again[:, 1:][batch.agent_valid[:, 1:]], proposals[:, 1:][batch.agent_valid[:, 1:]])


def test_a_neighbour_outside_the_window_changes_nothing(model_and_batch):
    model, batch = model_and_batch
    far = replace(batch, position=batch.position.clone())
    # push agent 0 of scene 0 far down the road, outside everybody's window (30 m, 8 m)
    far.position[0, 0] = batch.position[0, batch.agent_valid[0]].min(0).values - torch.tensor([0.0, 100.0])
    farther = replace(far, position=far.position.clone())
    farther.position[0, 0, 1] -= 250.0  # moving it further away (still outside) changes nothing
    others = batch.agent_valid.clone()
    others[0, 0] = False
    torch.manual_seed(5)
    a = model.predict(far)
    torch.manual_seed(5)
    b = model.predict(farther)
    torch.testing.assert_close(a.trajectories[others], b.trajectories[others])
    torch.testing.assert_close(a.probs[others], b.probs[others])
    with torch.no_grad():
        guidance_far, neighbours_far = model.guidance(*model.guidance_inputs(far))  # (B, N, 2H), (B, N, J)
        guidance_farther, _ = model.guidance(*model.guidance_inputs(farther))
    torch.testing.assert_close(guidance_far[others], guidance_farther[others])

    # inside a window it does change the guidance: agent 0 put next to the agent of scene 0 with the
    # fewest neighbours (fewer than GE keeps, so agent 0 joins them), 12 m, then 4 m ahead of it,
    # then at the edges of its window
    count = neighbours_far[0].sum(-1).masked_fill(~batch.agent_valid[0], 10**6)
    count[0] = 10**6
    target = int(count.argmin())
    assert count[target] < model.config.guidance.max_neighbours

    def placed_by_target(offset_m: list[float]):  # (x across, y along), m
        placed = replace(far, position=far.position.clone())
        placed.position[0, 0] = far.position[0, target] + torch.tensor(offset_m)
        return placed

    near, nearer = placed_by_target([0.5, 12.0]), placed_by_target([0.5, 4.0])  # both inside +-8 m, +-30 m
    with torch.no_grad():
        guidance_near, neighbours_near = model.guidance(*model.guidance_inputs(near))
        guidance_nearer, _ = model.guidance(*model.guidance_inputs(nearer))
    assert int(neighbours_near[0, target].sum()) == int(neighbours_far[0, target].sum()) + 1
    hidden = model.config.guidance.hidden  # gi = (temp, spat): H each
    # its own history is the same (temp); its neighbourhood (spat) changes when 0 arrives and when 0 moves
    torch.testing.assert_close(guidance_near[0, target, :hidden], guidance_far[0, target, :hidden])
    assert (guidance_near[0, target, hidden:] - guidance_far[0, target, hidden:]).abs().max() > 1e-3
    assert (guidance_nearer[0, target, hidden:] - guidance_near[0, target, hidden:]).abs().max() > 1e-3
    # the agents whose window the new place is outside (and the other scenes) see nothing
    unaffected = batch.agent_valid[0] & ~near.neighbour_mask()[0, :, 0]
    unaffected[0] = False
    assert unaffected.any()
    torch.testing.assert_close(guidance_near[0, unaffected], guidance_far[0, unaffected])
    torch.testing.assert_close(guidance_near[1:], guidance_far[1:])
    # the window's edges (+-30 m along, +-8 m across), seen from the target
    for offset_m, inside in (([0.0, 29.0], True), ([0.0, -31.0], False), ([-7.5, 0.0], True), ([8.5, 0.0], False)):
        with torch.no_grad():
            guidance, _ = model.guidance(*model.guidance_inputs(placed_by_target(offset_m)))
        changed = not torch.allclose(guidance[0, target], guidance_far[0, target])
        assert changed == inside, offset_m


def test_checkpoint_round_trip(tmp_path, model_and_batch):
    model, batch = model_and_batch
    run_config = RunConfig(model=model.config)
    save_checkpoint(tmp_path / "m.pt", model.name, model, to_dict(run_config), {"train": {"epoch": 0}})
    loaded, payload = load_model(tmp_path / "m.pt")
    assert payload["git_commit"] and payload["ded_version"]
    torch.manual_seed(7)
    a = model.predict(batch)
    torch.manual_seed(7)
    b = loaded.predict(batch)
    torch.testing.assert_close(a.trajectories, b.trajectories)
    torch.testing.assert_close(loaded.standardiser.std, model.standardiser.std)
    assert load_config(run_config_schema("ded"), payload["config"]).model == model.config


def test_pickled_object_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("this must never run",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "ded-checkpoint", "format_version": 1, "payload": Evil()}, path)
    with pytest.raises(DedError, match="refused"):
        load_checkpoint(path)
    (tmp_path / "junk.pt").write_bytes(pickle.dumps([1, 2, 3]) + b"garbage")
    with pytest.raises(DedError):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(DedError, match="not a ded checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


def test_unknown_config_key_is_an_error(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("model:\n  num_mode: 3\n")
    with pytest.raises(DedError, match="num_mode"):
        load_config(run_config_schema("ded"), path)
    assert load_config(run_config_schema("ded"), "ded-cpu").model.num_modes == 6
    with pytest.raises(ValueError, match="unknown variant"):
        DEDConfig(variant="variant9")


def test_predict_writes_every_agent_with_a_full_history(tmp_path, head_txt, model_and_batch):
    model, _ = model_and_batch
    save_checkpoint(tmp_path / "m.pt", model.name, model, to_dict(RunConfig(model=model.config)))
    raw = pd.read_csv(head_txt, sep=r"\s+", header=None, usecols=[0, 1, 4, 5], names=["v", "f", "x", "y"])
    sliced = raw[(raw.f >= 300) & (raw.f < 340)]  # 40 frames: anchors 330..339 have full histories
    lines = pd.read_csv(head_txt, sep=r"\s+", header=None)
    lines = lines[(lines[1] >= 300) & (lines[1] < 340)]
    source = tmp_path / "slice.txt"
    lines.to_csv(source, sep=" ", header=False, index=False)
    out = tmp_path / "predictions.parquet"
    assert main(["predict", str(source), "--checkpoint", str(tmp_path / "m.pt"), "--out", str(out),
                 "--samples", "8", "--steps", "2"]) == 0
    rows = pd.read_parquet(out)
    k = model.num_modes
    # agents with a full 16-point history at anchor f: present at every frame f-30 .. f
    expected = set()
    for vehicle, frames in sliced.groupby("v")["f"]:
        present = set(frames)
        for anchor in range(330, 340):
            if all(anchor - o in present for o in range(0, 31)):
                expected.add((vehicle, anchor))
    got = set(zip(rows["vehicle_id"], rows["frame_id"], strict=True))
    assert got == expected and len(expected) > 100
    assert len(rows) == len(expected) * k * 25
    assert rows.groupby(["vehicle_id", "frame_id", "step"])["prob"].sum().round(5).eq(1).all()


@pytest.fixture(scope="module")
def overfit(tmp_path_factory):
    """DED trained to memorise 50 scenes of a synthetic highway whose oscillating speeds make
    constant velocity a poor predictor (CV RMSE at 5 s about 20 m on them).

    TP is conditioned on the true endpoints (plus noise) throughout; what is scored below is the
    full inference path: EP's candidates, ED's density, calibration, TP at the chosen endpoint.
    """
    from conftest import synthetic_highway
    from ded.data.cache import TrajectoryCache, prepare
    from ded.models.ded.config import DecoderConfig, EndpointConfig, GuidanceConfig, RegimeConfig
    from ded.models.diffusion import DiffusionConfig

    folder = tmp_path_factory.mktemp("overfit")
    (folder / "s.txt").write_text("\n".join(synthetic_highway(n_vehicles=6, frames=220, seed=1)) + "\n")
    prepare([folder / "s.txt"], folder / "c")
    dataset = SceneDataset(TrajectoryCache.open(folder / "c"), "all", stride=1, max_scenes=50)
    batch = collate_scenes([dataset[i] for i in range(len(dataset))])
    torch.manual_seed(0)
    config = DEDConfig(
        num_modes=3,
        guidance=GuidanceConfig(hidden=32, heads=2, max_neighbours=6),
        diffusion=DiffusionConfig(diffusion_steps=40, sample_steps=4, num_samples=16, hidden=64, depth=2),
        endpoint=EndpointConfig(d_model=32, heads=2, layers=1, feedforward=64),
        decoder=DecoderConfig(d_model=32, heads=2, layers=1, feedforward=64),
        regime=RegimeConfig(own_endpoint_share=0.0, mse_warmup_steps=0),
    )
    model = DED(config)
    model.fit_statistics([batch], partition="all")
    steps = 300
    optimiser = torch.optim.Adam(model.parameters(), lr=4e-3)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=4e-3, total_steps=steps, pct_start=0.15)
    for _ in range(steps):
        loss = model.loss(batch, partition="all").total
        optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimiser.step()
        schedule.step()
    return model.eval(), batch


def _rmse_at_5s(prediction, batch) -> float:
    mask = batch.target_mask("all")
    error = prediction.most_likely()[mask][:, -1] - batch.future[mask][:, -1]
    return float(error.square().sum(-1).mean().sqrt())


def test_ded_overfits_50_scenes(overfit):
    from ded.models.baselines.cv import ConstantVelocity

    model, batch = overfit
    cv = _rmse_at_5s(ConstantVelocity()(batch), batch)
    torch.manual_seed(0)
    ded = _rmse_at_5s(model.predict(batch), batch)
    assert cv > 10.0  # the scenes are hard for constant velocity
    assert ded < 0.3 * cv, f"DED {ded:.2f} m vs CV {cv:.2f} m at 5 s"


def test_true_endpoints_beat_shuffled_ones(overfit):
    """After the overfit, TP's NLL of the truth is lower given the true endpoints than given
    endpoints shuffled between agents: TP really uses its endpoint token."""
    from ded.models.gaussian import bivariate_normal_log_prob

    model, batch = overfit
    mask = batch.target_mask("all")
    inputs = model.encode(batch, mask)
    future = batch.future[mask]
    shuffled = future[torch.randperm(len(future), generator=torch.Generator().manual_seed(0)), -1]
    with torch.no_grad():
        nll = {}
        for name, endpoint in (("true", future[:, -1]), ("shuffled", shuffled)):
            mu, sigma, rho = model.decoder(inputs.features, inputs.valid, inputs.guidance, inputs.velocity,
                                           endpoint[:, None])
            nll[name] = float(-bivariate_normal_log_prob(mu[:, 0], sigma[:, 0], rho[:, 0], future).mean())
    assert nll["true"] + 5.0 < nll["shuffled"], nll


def test_train_evaluate_resume_from_the_command_line(tmp_path, tiny_cache, capsys):
    small = ["--set", "model.guidance.hidden=16", "--set", "model.endpoint.d_model=16",
             "--set", "model.decoder.d_model=16", "--set", "model.diffusion.hidden=32",
             "--set", "model.diffusion.num_samples=8", "--set", "train.val_stride=10"]
    run = tmp_path / "run"
    assert main(["train", "--data", str(tiny_cache.root), "--config", "ded-demo", "--out", str(run),
                 "--max-epochs", "1", "--no-progress", *small]) == 0
    assert "constant velocity scores" in capsys.readouterr().out
    assert (run / "best.pt").is_file() and (run / "logs" / "metrics.csv").is_file()
    assert any((run / "tensorboard").iterdir())
    # a second run into the same folder needs --resume
    assert main(["train", "--data", str(tiny_cache.root), "--out", str(run), "--config", "ded-demo", *small]) == 2
    assert main(["train", "--data", str(tiny_cache.root), "--config", "ded-demo", "--out", str(run),
                 "--max-epochs", "2", "--resume", "--no-progress", *small]) == 0
    summary = pd.read_json(run / "train-summary.json", typ="series")
    assert summary["epochs_run"] == 2
    assert len(pd.read_csv(run / "logs" / "metrics.csv").dropna(subset=["val_rmse_5s"])) == 1  # kept
    assert len(pd.read_csv(run / "logs" / "resume-1" / "metrics.csv").dropna(subset=["val_rmse_5s"])) == 1
    assert main(["evaluate", "--data", str(tiny_cache.root), "--checkpoint", str(run / "best.pt"),
                 "--split", "val", "--json", str(tmp_path / "r.json"), "--bootstrap", "20", "--steps", "3"]) == 0
    result = pd.read_json(tmp_path / "r.json", typ="series")
    assert result["model"] == "ded" and result["k"] == 6 and result["nll"] is not None
    assert result["sampler"]["S"] == 3 and result["checkpoint"].endswith("best.pt")


def test_mirror_augmentation_flips_only_the_lateral_axis(model_and_batch):
    from ded.training.module import mirror_lateral

    _, batch = model_and_batch
    mirrored = mirror_lateral(batch)
    torch.testing.assert_close(mirrored.history[..., 0], -batch.history[..., 0])
    torch.testing.assert_close(mirrored.future[..., 1], batch.future[..., 1])
    torch.testing.assert_close(mirror_lateral(mirrored).position, batch.position)
    assert mirrored.is_target.equal(batch.is_target)
    # lanes are mirrored too: every lane difference in a scene changes sign, unknown lanes stay unknown
    known = batch.lane_id >= 0  # (B, N)
    assert known.any() and mirrored.lane_id[~known].eq(-1).all() and mirrored.lane_id[known].ge(0).all()
    both = known[:, :, None] & known[:, None, :]
    delta = batch.lane_id[:, None, :] - batch.lane_id[:, :, None]  # (B, N, N)
    mirrored_delta = mirrored.lane_id[:, None, :] - mirrored.lane_id[:, :, None]
    assert mirrored_delta[both].equal(-delta[both]) and delta[both].ne(0).any()
    assert mirror_lateral(mirrored).lane_id.equal(batch.lane_id)


def test_fine_tuning_starts_from_a_checkpoint(tmp_path, tiny_cache, model_and_batch):
    model, _ = model_and_batch
    save_checkpoint(tmp_path / "start.pt", model.name, model, to_dict(RunConfig(model=model.config)))
    assert main(["train", "--data", str(tiny_cache.root), "--config", "ded-demo", "--out", str(tmp_path / "ft"),
                 "--init-from", str(tmp_path / "start.pt"), "--max-epochs", "1", "--no-progress",
                 "--set", "train.val_stride=10"]) == 0
    tuned, payload = load_model(tmp_path / "ft" / "best.pt")
    assert tuned.config == model.config  # the starting model's architecture, not the preset's
    torch.testing.assert_close(tuned.standardiser.std, model.standardiser.std)
    assert payload["train"]["endpoint_statistics"]["from_checkpoint"].endswith("start.pt")
    # settings that keep the architecture may change; ones that change it are refused
    assert main(["train", "--data", str(tiny_cache.root), "--config", "ded-demo", "--out", str(tmp_path / "ft2"),
                 "--init-from", str(tmp_path / "start.pt"), "--max-epochs", "1", "--no-progress",
                 "--set", "model.regime.mse_warmup_steps=0", "--set", "train.val_stride=10"]) == 0
    assert load_model(tmp_path / "ft2" / "best.pt")[0].config.regime.mse_warmup_steps == 0
    assert main(["train", "--data", str(tiny_cache.root), "--out", str(tmp_path / "ft3"), "--init-from",
                 str(tmp_path / "start.pt"), "--set", "model.guidance.hidden=24", "--no-progress"]) == 2


def test_a_checkpoint_that_would_run_code_is_refused_without_running_it(tmp_path, capsys):
    """Unpickled, this file would create a marker file; every command that reads checkpoints refuses it first."""
    marker = tmp_path / "it-ran"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    path = tmp_path / "evil.pt"
    torch.save({"format": "ded-checkpoint", "format_version": 3, "architecture": "ded", "state_dict": Payload()}, path)
    with pytest.raises(DedError, match="refused"):
        load_checkpoint(path)
    cache_free = [["predict", str(path), "--checkpoint", str(path), "--out", str(tmp_path / "p.csv")],
                  ["export-model", "--checkpoint", str(path), "--out", str(tmp_path / "m.onnx")]]
    for argv in cache_free:
        assert main(argv) == 2
        assert "refused" in capsys.readouterr().err
    assert not marker.exists()
