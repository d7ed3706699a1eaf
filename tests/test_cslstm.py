"""CS-LSTM's social grid and its training through the common command."""

from __future__ import annotations

from dataclasses import replace

import torch

from ded.cli import main
from ded.data.batch import Batch
from ded.models.baselines.cslstm import GRID_COLUMNS, ConvSocialLSTM, CSLSTMConfig, grid_cells
from ded.models.checkpoint import load_model
from ded.training.module import mirror_lateral
from ded.units import FEET_TO_METRES


def test_grid_cells_by_lane_and_by_offset():
    ft = FEET_TO_METRES
    # agent 0 at the origin in lane 2; 1: same lane 20 ft ahead; 2: lane 3 (right) 40 ft behind;
    # 3: 120 ft ahead (outside); 4: unknown lane, 11 ft to the right and level
    position = torch.tensor([[[0.0, 0.0], [0.0, 20 * ft], [12 * ft, -40 * ft], [0.0, 120 * ft], [11 * ft, 0.0]]])
    lane = torch.tensor([[2, 2, 3, 2, -1]])
    cells = grid_cells(position, lane, torch.ones(1, 5, dtype=torch.bool))[0, 0]
    row = lambda dy_ft: int((dy_ft / 15 + 6.5) // 1)  # noqa: E731 - 13 rows of 15 ft, row 6 is level
    assert cells.tolist() == [-1, row(20) * 3 + 1, row(-40) * 3 + 2, -1, row(0) * 3 + 2]


def _scene(position: torch.Tensor, lane: list[int]) -> Batch:
    """One scene of N agents at ``position`` (N, 2) m with lanes ``lane``; histories and futures at rest."""
    n = len(lane)
    return Batch(
        history=torch.zeros(1, n, 16, 2), history_valid=torch.ones(1, n, 16, dtype=torch.bool),
        future=torch.zeros(1, n, 25, 2), future_valid=torch.ones(1, n, 25, dtype=torch.bool),
        position=position[None].float(), scene_origin=torch.zeros(1, 2, dtype=torch.float64),
        agent_valid=torch.ones(1, n, dtype=torch.bool), is_target=torch.ones(1, n, dtype=torch.bool),
        partition=torch.zeros(1, n, dtype=torch.int64), lane_id=torch.tensor([lane]),
        vehicle_id=torch.arange(n)[None], track=torch.arange(n)[None], recording=torch.zeros(1, dtype=torch.int64),
        frame=torch.zeros(1, dtype=torch.int64),
    )


def test_mirrored_neighbour_moves_from_the_left_column_to_the_right():
    ft = FEET_TO_METRES
    # agent 0 in lane 3; agent 1 in lane 2 (to its left: NGSIM lanes count from the left), 12 ft left
    # and 30 ft ahead; agent 2 of unknown lane 11 ft to the right (the 12 ft column fallback)
    batch = _scene(torch.tensor([[0.0, 0.0], [-12 * ft, 30 * ft], [11 * ft, 0.0]]), [3, 2, -1])
    left, own, right = 0, 1, 2
    row = lambda dy_ft: int((dy_ft / 15 + 6.5) // 1)  # noqa: E731 - 13 rows of 15 ft, row 6 is level
    before = grid_cells(batch.position, batch.lane_id, batch.agent_valid)[0]
    assert before[0].tolist() == [-1, row(30) * 3 + left, row(0) * 3 + right]
    assert before[1, 0] == row(-30) * 3 + right  # and agent 0 is to the right of agent 1

    mirrored = mirror_lateral(batch)
    assert mirrored.lane_id.tolist() == [[2, 3, -1]]  # 3 + 2 - lane over the lanes present; unknown stays -1
    after = grid_cells(mirrored.position, mirrored.lane_id, mirrored.agent_valid)[0]
    assert after[0].tolist() == [-1, row(30) * 3 + right, row(0) * 3 + left]
    assert after[1, 0] == row(-30) * 3 + left
    assert own == 1 and mirror_lateral(mirrored).lane_id.equal(batch.lane_id)


def test_mirroring_a_real_batch_swaps_the_left_and_right_columns_of_every_grid(tiny_cache):
    from ded.data.scenes import SceneDataset, scene_loader

    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "all", stride=7), batch_size=8)))
    assert (batch.lane_id >= 0).any() and batch.lane_id[batch.agent_valid].unique().numel() > 1
    before = grid_cells(batch.position, batch.lane_id, batch.agent_valid)  # (B, N, N)
    mirrored = mirror_lateral(batch)
    after = grid_cells(mirrored.position, mirrored.lane_id, mirrored.agent_valid)
    column = before % GRID_COLUMNS
    swapped = torch.where(before >= 0, before - column + (GRID_COLUMNS - 1 - column), before)
    assert after.equal(swapped)
    assert ((column == 0) & (before >= 0)).any() and ((column == 2) & (before >= 0)).any()  # both sides occur


def test_neighbours_in_the_grid_change_the_prediction(tiny_cache):
    from ded.data.scenes import SceneDataset, scene_loader

    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "all", stride=30), batch_size=1)))
    torch.manual_seed(0)
    model_config = CSLSTMConfig()
    model = ConvSocialLSTM(model_config)
    torch.nn.init.normal_(model.out.weight, std=0.1)
    cells = grid_cells(batch.position, batch.lane_id, batch.agent_valid)[0, 0]
    assert model_config.encoder_hidden == 64 and (cells >= 0).any()
    alone = batch.agent_valid.clone()
    alone[0, 1:] = False
    with torch.no_grad():
        together = model(batch).trajectories[0, 0]
        by_itself = model(replace(batch, agent_valid=alone)).trajectories[0, 0]
    assert not torch.allclose(together, by_itself)


def test_train_cslstm_from_the_command_line(tmp_path, tiny_cache):
    run = tmp_path / "run"
    assert main(["train", "--data", str(tiny_cache.root), "--model", "cslstm", "--out", str(run), "--max-epochs", "1",
                 "--no-progress", "--set", "train.val_stride=10", "--set", "train.train_stride=5"]) == 0
    model, payload = load_model(run / "best.pt")
    assert isinstance(model, ConvSocialLSTM) and payload["train"]["architecture"] == "cslstm"


def test_manoeuvre_labels():
    from ded.models.baselines.cslstm import manoeuvre_labels

    t = torch.arange(1, 26) * 0.2
    history = torch.zeros(3, 16, 2)
    history[:, :, 1] = torch.linspace(-30.0, 0.0, 16)  # 10 m/s over the last 3 s
    future = torch.zeros(3, 25, 2)
    future[0, :, 1] = 10.0 * t  # keep lane, same speed: (keep, normal) = 0
    future[1, :, 1] = 6.0 * t  # braking: mean speed 6 < 0.8 x 10 -> (keep, braking) = 1
    future[1, :, 0] = -2.5 * t / 5  # and 2.5 m to the left -> lateral 1
    future[2, :, 1] = 10.0 * t
    future[2, :, 0] = 3.0 * t / 5  # 3 m to the right -> lateral 2
    assert manoeuvre_labels(history, future, 1.8, 0.8).tolist() == [0, 1 * 2 + 1, 2 * 2 + 0]


def test_cslstm_m_trains_and_predicts_six_manoeuvre_modes(tmp_path, tiny_cache):
    run = tmp_path / "run"
    assert main(["train", "--data", str(tiny_cache.root), "--model", "cslstm-m", "--out", str(run), "--max-epochs",
                 "1", "--no-progress", "--set", "train.val_stride=10", "--set", "train.train_stride=5"]) == 0
    model, payload = load_model(run / "best.pt")
    assert model.name == "cslstm-m" and payload["train"]["architecture"] == "cslstm-m"
    from ded.data.scenes import SceneDataset, scene_loader

    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "all", stride=30), batch_size=2)))
    prediction = model.predict(batch)
    assert prediction.num_modes == 6
    torch.testing.assert_close(prediction.probs.sum(-1), torch.ones_like(prediction.probs[..., 0]))


def test_the_authors_neighbour_rule():
    """neighbours: authors — one vehicle a cell (the nearest), a full 3 s history required, histories
    relative to the target: moving the farther of two vehicles in one cell, or changing a neighbour
    with a partial history, changes nothing; moving the nearest does."""
    ft = FEET_TO_METRES
    torch.manual_seed(0)
    model = ConvSocialLSTM(CSLSTMConfig(encoder_hidden=16, decoder_hidden=32, conv1=8, conv2=4,
                                        neighbours="authors"))
    torch.nn.init.normal_(model.out.weight, std=0.1)
    model.eval()
    # agent 0; agents 1 and 2 in the same cell ahead in its lane (1 nearer); agent 3 in the left lane
    # with only 1 s of history
    position = torch.tensor([[0.0, 0.0], [0.0, 31 * ft], [0.0, 34 * ft], [-12 * ft, 0.0]])
    batch = _scene(position, [2, 2, 2, 1])
    batch.history[0, :, :, 1] = torch.linspace(-20, 0, 16)  # everybody moving at about 7 m/s
    batch.history_valid[0, 3, :11] = False

    def predict(b):
        with torch.no_grad():
            return model(b).trajectories[0, 0]

    reference = predict(batch)
    farther = replace(batch, history=batch.history.clone())
    farther.history[0, 2] *= 1.5  # the farther vehicle of the shared cell
    partial = replace(batch, history=batch.history.clone())
    partial.history[0, 3, 11:] += 0.5  # the neighbour without the full 3 s
    torch.testing.assert_close(predict(farther), reference)
    torch.testing.assert_close(predict(partial), reference)
    nearer = replace(batch, history=batch.history.clone())
    nearer.history[0, 1] *= 1.5
    assert (predict(nearer) - reference).abs().max() > 1e-6
    # the default rule sums the cell and takes partial histories
    model.config = replace(model.config, neighbours="positions")
    assert (predict(farther) - predict(batch)).abs().max() > 1e-6
