"""V-LSTM: trains through the same command as DED, uses only the agent's own history, checkpoints."""

from __future__ import annotations

import json
from dataclasses import replace

import torch

from ded.cli import main
from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.models.baselines.cv import ConstantVelocity
from ded.models.baselines.vlstm import VanillaLSTM, VLSTMConfig
from ded.models.checkpoint import load_model


def test_untrained_vlstm_is_constant_velocity(tiny_cache):
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "all", stride=30), batch_size=2)))
    model = VanillaLSTM(VLSTMConfig())
    valid = batch.agent_valid
    torch.testing.assert_close(model.predict(batch).trajectories[valid], ConstantVelocity()(batch).trajectories[valid])


def test_vlstm_ignores_neighbours_and_learns(tiny_cache):
    dataset = SceneDataset(tiny_cache, "all", stride=4, max_scenes=20)
    batch = collate_scenes([dataset[i] for i in range(len(dataset))])
    torch.manual_seed(0)
    model = VanillaLSTM(VLSTMConfig(encoder_hidden=32, decoder_hidden=64, mse_warmup_steps=0))
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        terms = model.loss(batch, partition="all")
        first = first if first is not None else float(terms.total)
        optimiser.zero_grad()
        terms.total.backward()
        optimiser.step()
    assert float(terms.total) < first - 0.5  # the NLL falls
    moved = replace(batch, position=batch.position + 7.0, history=batch.history.clone())
    moved.history[:, 1:] += 1.0  # every other agent changes
    with torch.no_grad():
        torch.testing.assert_close(model(moved).trajectories[:, 0], model(batch).trajectories[:, 0])


def test_train_and_evaluate_vlstm_from_the_command_line(tmp_path, tiny_cache):
    run = tmp_path / "run"
    assert main(["train", "--data", str(tiny_cache.root), "--model", "vlstm", "--out", str(run), "--max-epochs", "2",
                 "--no-progress", "--set", "train.val_stride=10", "--set", "train.train_stride=5"]) == 0
    model, payload = load_model(run / "best.pt")
    assert isinstance(model, VanillaLSTM) and payload["train"]["architecture"] == "vlstm"
    assert main(["evaluate", "--data", str(tiny_cache.root), "--checkpoint", str(run / "best.pt"), "--split", "val",
                 "--json", str(tmp_path / "r.json"), "--bootstrap", "20"]) == 0
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["model"] == "vlstm" and result["k"] == 1 and result["nll"] is not None
    assert result["parameters"] == sum(p.numel() for p in model.parameters())
