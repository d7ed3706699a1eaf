"""The streaming Predictor: the batch path's predictions frame by frame, and robust to what live feeds do."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from helpers import build

from ded.data.cache import TrajectoryCache, prepare
from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.deploy.streaming import Predictor, stream_frames
from ded.errors import DedError
from ded.models.baselines.cv import ConstantVelocity
from ded.units import FEET_TO_METRES


def raw_rows(path) -> pd.DataFrame:
    """(frame_id, vehicle_id, x, y) in feet, as a live feed would deliver the classic file."""
    return pd.read_csv(path, sep=r"\s+", header=None, usecols=[0, 1, 4, 5], names=["vehicle_id", "frame_id", "x", "y"])


@pytest.fixture(scope="module")
def tiny_txt_rows(tiny_cache):
    return raw_rows(tiny_cache.meta["files"][0])


@pytest.mark.parametrize("name", ["ded:full", "cv-kalman"])
def test_streamed_predictions_equal_the_batch_path(tiny_cache, tiny_txt_rows, name):
    """Every full-history agent at every frame of a stretch: the batch path's scene (one per batch) to 1e-5 m."""
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    model = build(name, batches)
    dataset = SceneDataset(tiny_cache, "all", stride=1, require_future=False)
    frames = sorted(set(dataset.anchor_frame.tolist()))[10:40]
    by_frame = {int(f): i for i, f in enumerate(dataset.anchor_frame)}
    predictor = Predictor(model, units="ft", seed=5)
    compared = 0
    for frame, rows in stream_frames(tiny_txt_rows[tiny_txt_rows.frame_id <= frames[-1]]):
        predictor.update(frame, rows)
        if frame not in frames:
            continue
        streamed = predictor.predict()
        batch = collate_scenes([dataset[by_frame[frame]]])
        full = batch.agent_valid & batch.history_valid.all(dim=-1)
        expected = model.predict(batch, full, noise_seed=5)
        origin = (batch.scene_origin[0] + batch.position[0].double()).numpy()
        ids = batch.vehicle_id[0].numpy()
        assert streamed.vehicle_id.tolist() == sorted(ids.tolist())
        for j in np.flatnonzero(full[0].numpy()):
            row = int(np.flatnonzero(streamed.vehicle_id == ids[j])[0])
            assert streamed.full_history[row]
            want = (origin[j] + expected.trajectories[0, j].double().numpy()) / FEET_TO_METRES
            np.testing.assert_allclose(streamed.modes[row] * FEET_TO_METRES, want * FEET_TO_METRES, atol=1e-5, rtol=0)
            np.testing.assert_allclose(streamed.probs[row], expected.probs[0, j].double().numpy(), atol=1e-5)
            compared += 1
    assert compared > 100
    assert predictor.counts["late"] == predictor.counts["duplicate"] == 0


def test_late_duplicate_missing_frames_and_vehicles_are_handled_and_counted(tiny_cache, tiny_txt_rows):
    predictor = Predictor(ConstantVelocity(), units="ft", forget_after_frames=5)
    frames = list(stream_frames(tiny_txt_rows))
    for frame, rows in frames[:60]:
        assert predictor.update(frame, rows)
    last = frames[59][0]
    assert not predictor.update(last, frames[59][1])  # the same frame again
    assert not predictor.update(last - 3, frames[56][1])  # a late frame
    assert (predictor.counts["duplicate"], predictor.counts["late"]) == (1, 1)
    # a vehicle missing from two frames: a hole in its history, still predicted, counted
    victim = int(frames[60][1][0, 0])
    for frame, rows in frames[60:62]:
        predictor.update(frame, rows[rows[:, 0] != victim])
    predictor.update(*frames[62])
    assert predictor.counts["vehicle_gaps"] >= 1 and victim in predictor.agents
    # a jump of 3 frames
    predictor.update(*frames[66])
    assert predictor.counts["missing_frames"] == 3
    out = predictor.predict()
    assert out.modes.shape[0] == len(predictor.agents) and np.isfinite(out.modes).all()
    assert np.allclose(out.probs.sum(axis=1), 1.0)


def test_agents_enter_and_leave_and_memory_stays_bounded(write_txt, tmp_path):
    """1,000 frames of traffic where vehicles keep coming and going: memory follows the road, not the time."""
    predictor = Predictor(ConstantVelocity(), units="m", forget_after_frames=3)
    rng = np.random.default_rng(0)
    peak = 0
    for frame in range(1000):
        # about 20 vehicles on the road at once, each staying 60 frames
        ids = np.arange(max(0, frame // 3 - 20), frame // 3 + 1)
        rows = np.column_stack([ids, 3.7 * (ids % 3), 30.0 * (frame - 3 * ids) / 10 + rng.normal(0, 0.05, len(ids))])
        predictor.update(frame, rows)
        peak = max(peak, predictor.memory_points())
        if frame % 250 == 249:
            out = predictor.predict()
            assert len(out.vehicle_id) == len(ids)
            assert out.full_history.sum() == (frame - 3 * ids >= 30).sum()
    assert peak <= 22 * 31
    assert predictor.counts["left"] > 300 and predictor.counts["entered"] > 300
    assert predictor.counts["short_history_predictions"] > 0


def test_bad_rows_are_clear_errors():
    predictor = Predictor(ConstantVelocity(), units="m")
    with pytest.raises(DedError, match="frame 3: rows must be \\(vehicle_id, x, y\\) triples"):
        predictor.update(3, np.zeros((2, 2)))
    with pytest.raises(DedError, match="frame 3: row 2 is not finite"):
        predictor.update(3, [[1, 0.0, 0.0], [2, float("nan"), 1.0]])
    with pytest.raises(DedError, match="frame 3: vehicle 1 appears twice"):
        predictor.update(3, [[1, 0.0, 0.0], [1, 1.0, 1.0]])
    with pytest.raises(DedError, match="missing column"):
        predictor.update(3, pd.DataFrame({"id": [1], "x": [0.0], "y": [0.0]}))
    with pytest.raises(DedError, match="no frame yet"):
        predictor.predict()
    with pytest.raises(DedError, match="units 'km'"):
        Predictor(ConstantVelocity(), units="km")


def test_from_checkpoint_predicts(tmp_path, head_txt):
    """A Predictor from a checkpoint file, fed the real NGSIM head file for 4 s, predicts every vehicle."""
    prepare([head_txt], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    batches = list(scene_loader(SceneDataset(cache, "train", stride=50), batch_size=4))
    model = build("ded:full", batches)
    from ded.config import to_dict
    from ded.models.checkpoint import save_checkpoint
    from ded.training.config import RunConfig

    save_checkpoint(tmp_path / "ded.pt", model.name, model, to_dict(RunConfig(model=model.config)), {"train": {}})
    predictor = Predictor.from_checkpoint(tmp_path / "ded.pt")
    rows = raw_rows(head_txt)
    for frame, frame_rows in stream_frames(rows[(rows.frame_id >= 400) & (rows.frame_id < 440)]):
        predictor.update(frame, frame_rows)
    out = predictor.predict()
    assert out.full_history.sum() > 50 and not out.full_history.all()  # vehicles that entered after frame 410 too
    assert out.modes.shape[1:] == (3, 25, 2) and np.isfinite(out.modes).all()
    # in the caller's units (feet): 5 s ahead is tens to hundreds of feet along the road
    ahead = out.most_likely()[:, -1, 1] - rows.set_index(["frame_id", "vehicle_id"]).loc[439].loc[out.vehicle_id, "y"].to_numpy()
    assert np.median(np.abs(ahead)) > 20
