"""`ded score`: a predictions file in the export format, scored like `ded evaluate` scores the model."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import build

from ded.cli import main
from ded.data.scenes import SceneDataset, scene_loader
from ded.errors import DedError
from ded.evaluation.evaluate import evaluate
from ded.evaluation.export import read_predictions
from ded.evaluation.score import score_predictions
from ded.models.baselines.cv import ConstantVelocity

METRICS = ("rmse_m", "ade_m", "fde_m", "min_ade_m", "min_fde_m", "mr_2m")


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_score_of_an_export_equals_evaluate(tiny_cache, tmp_path, suffix):
    """A multi-mode DED export scores to evaluate's own metrics and intervals (NLL n/a: no Gaussians)."""
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    model = build("ded:full", batches).eval()
    export = tmp_path / f"ded{suffix}"
    expected = evaluate(model, tiny_cache, partition="val", stride=3, export=export, n_boot=50)
    assert expected["k"] == 3
    scored = score_predictions(export, tiny_cache, partition="val", stride=3, n_boot=50)
    for key in METRICS:
        assert scored[key] == pytest.approx(expected[key], abs=1e-4), key
    assert np.asarray(scored["rmse_ci95_m"]) == pytest.approx(np.asarray(expected["rmse_ci95_m"]), abs=1e-4)
    assert (scored["n_targets"], scored["n_vehicles"], scored["k"]) == (
        expected["n_targets"], expected["n_vehicles"], expected["k"])
    assert scored["nll"] is None and scored["coverage95"] is None
    assert scored["predictions"]["targets_not_scored"] == 0


def test_rows_of_other_agents_are_ignored_and_missing_targets_are_errors(tiny_cache, tmp_path):
    export = tmp_path / "cv.parquet"
    full = evaluate(ConstantVelocity(), tiny_cache, partition="val", stride=1, export=export, n_boot=20)
    # scored at a coarser stride, the other anchors' rows are counted and ignored
    coarse = score_predictions(export, tiny_cache, partition="val", stride=4, n_boot=20)
    reference = evaluate(ConstantVelocity(), tiny_cache, partition="val", stride=4, n_boot=20)
    assert coarse["rmse_m"] == pytest.approx(reference["rmse_m"], abs=1e-6)
    assert coarse["predictions"]["targets_not_scored"] == full["n_targets"] - reference["n_targets"]

    rows = read_predictions(export)
    first = rows.iloc[0]
    dropped = rows[~((rows.vehicle_id == first.vehicle_id) & (rows.frame_id == first.frame_id))]
    dropped.to_parquet(tmp_path / "short.parquet")
    with pytest.raises(DedError, match=rf"no prediction for 1 of the val targets.*vehicle {first.vehicle_id}, "
                                       rf"frame {first.frame_id}"):
        score_predictions(tmp_path / "short.parquet", tiny_cache, partition="val")


@pytest.mark.parametrize("damage, message", [
    (lambda rows: rows.drop(columns=["prob"]), "missing column.*prob"),
    (lambda rows: rows.assign(recording="elsewhere"), "recording.*elsewhere.*not in the cache"),
    (lambda rows: rows.iloc[1:], "rows; expected every target to have K modes x 25 steps"),
    (lambda rows: rows.assign(step=rows["step"].where(rows.index != 3, 1)), "modes 0..0 each with steps 1..25"),
    (lambda rows: rows.assign(x=rows["x"].where(rows.index != 7, float("nan"))), "row 8: column x is not a finite"),
    (lambda rows: rows.assign(y=rows["y"].astype(str) + "ft"), "column y holds string; expected numbers"),
])
def test_bad_prediction_files_name_what_is_wrong(tiny_cache, tmp_path, damage, message):
    export = tmp_path / "cv.parquet"
    evaluate(ConstantVelocity(), tiny_cache, partition="val", stride=4, export=export, n_boot=10)
    damage(pd.read_parquet(export)).reset_index(drop=True).to_parquet(tmp_path / "bad.parquet")
    with pytest.raises(DedError, match=message):
        score_predictions(tmp_path / "bad.parquet", tiny_cache, partition="val", stride=4)


def test_score_cli_prints_the_table_and_writes_json(tiny_cache, tmp_path, capsys):
    export = tmp_path / "cv.csv"
    assert main(["evaluate", "--data", str(tiny_cache.root), "--model", "cv", "--split", "test",
                 "--export", str(export), "--json", str(tmp_path / "eval.json"), "--bootstrap", "50"]) == 0
    capsys.readouterr()
    assert main(["score", str(export), "--data", str(tiny_cache.root), "--split", "test", "--bootstrap", "50",
                 "--json", str(tmp_path / "score.json")]) == 0
    out = capsys.readouterr().out
    assert "RMSE (m)" in out and "K=1" in out
    evaluated, scored = (json.loads((tmp_path / name).read_text()) for name in ("eval.json", "score.json"))
    assert scored["rmse_m"] == pytest.approx(evaluated["rmse_m"], abs=1e-6)
    assert scored["test_evaluations"] == 1  # the file's own count, beside the model's
    assert main(["score", str(tmp_path / "absent.csv"), "--data", str(tiny_cache.root)]) == 2
    assert "absent.csv: no such predictions file" in capsys.readouterr().err


def test_a_truncated_predictions_file_is_refused(tiny_cache, tmp_path):
    export = tmp_path / "cv.parquet"
    evaluate(ConstantVelocity(), tiny_cache, partition="val", stride=4, export=export, n_boot=10)
    data = export.read_bytes()
    (tmp_path / "cut.parquet").write_bytes(data[: len(data) // 2])
    with pytest.raises(DedError, match="cut.parquet: not a readable predictions file"):
        score_predictions(tmp_path / "cut.parquet", tiny_cache, partition="val", stride=4)
