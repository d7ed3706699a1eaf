"""The predictions export (PROTOCOL section 5): read back and re-scored, it gives the same RMSE."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ded.data.cache import TrajectoryCache, prepare
from ded.data.readers import read_ngsim
from ded.evaluation.evaluate import evaluate
from ded.evaluation.export import read_predictions
from ded.models.baselines.cv import ConstantVelocity
from ded.units import FEET_TO_METRES


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_export_rescored_gives_the_same_rmse(tmp_path, head_txt, suffix):
    prepare([head_txt], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    export = tmp_path / f"predictions{suffix}"
    result = evaluate(ConstantVelocity(), cache, partition="test", export=export, n_boot=20)
    rows = read_predictions(export)
    assert list(rows.columns) == ["recording", "vehicle_id", "frame_id", "mode", "prob", "step", "t", "x", "y"]
    assert len(rows) == result["n_targets"] * 1 * 25 == result["export"]["rows"]
    assert set(rows["recording"]) == {"us101-0750am-0805am-head"}
    assert rows["t"].to_numpy() == pytest.approx(rows["step"].to_numpy() * 0.2)

    # join back onto the raw file by (vehicle_id, frame_id + 2 * step), as a user would
    raw = pd.read_csv(head_txt, sep=r"\s+", header=None, usecols=[0, 1, 4, 5], names=["vehicle_id", "frame", "x", "y"])
    truth = rows.assign(frame=rows["frame_id"] + 2 * rows["step"]).merge(
        raw, on=["vehicle_id", "frame"], suffixes=("", "_true"), how="left"
    )
    assert truth["x_true"].notna().all()
    squared = ((truth["x"] - truth["x_true"]) ** 2 + (truth["y"] - truth["y_true"]) ** 2) * FEET_TO_METRES**2
    rmse = [np.sqrt(squared[truth["step"] == step].mean()) for step in (5, 10, 15, 20, 25)]
    assert rmse == pytest.approx(result["rmse_m"], abs=1e-4)


def test_export_of_a_failed_run_leaves_nothing(tmp_path, head_txt):
    prepare([head_txt], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")

    class Broken(ConstantVelocity):
        calls = 0

        def forward(self, batch, select=None, noise_seed=None):
            Broken.calls += 1
            if Broken.calls > 2:
                raise RuntimeError("boom")
            return super().forward(batch, select, noise_seed)

    with pytest.raises(RuntimeError, match="boom"):
        evaluate(Broken(), cache, partition="test", export=tmp_path / "p.csv", n_boot=10)
    assert list(tmp_path.glob("*p.csv*")) == []


def test_export_positions_are_in_input_units(tmp_path, head_txt):
    """Step 1 of a CV prediction is the anchor plus one step of the last velocity, in feet."""
    prepare([head_txt], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    evaluate(ConstantVelocity(), cache, partition="test", export=tmp_path / "p.parquet", n_boot=10)
    first = read_predictions(tmp_path / "p.parquet").query("step == 1").iloc[0]
    (recording,) = read_ngsim(head_txt)
    mine = recording.vehicle_id == first["vehicle_id"]
    at = dict(zip(recording.frame[mine].tolist(), recording.y_m[mine].tolist(), strict=True))
    f = int(first["frame_id"])
    expected_ft = (2 * at[f] - at[f - 2]) / FEET_TO_METRES
    assert first["y"] == pytest.approx(expected_ft, abs=1e-3)
