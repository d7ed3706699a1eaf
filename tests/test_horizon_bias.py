"""The horizon-bias diagnostic (benchmarks/horizon_bias.py): its signed errors are what they say."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import torch

from ded.data.scenes import SceneDataset, scene_loader
from ded.models.baselines.cv import ConstantVelocity

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "horizon_bias.py"


def _load():
    spec = importlib.util.spec_from_file_location("horizon_bias_benchmark", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_cv_against_itself_and_by_hand(tiny_cache):
    module = _load()
    row = module.bias_of(ConstantVelocity().eval(), tiny_cache, "all", stride=10)
    assert row["model"] == row["cv"] and row["model_minus_cv_y_m"] == [0.0] * 5
    # the 5 s signed mean error along the road, by hand
    errors, count = 0.0, 0
    for batch in scene_loader(SceneDataset(tiny_cache, partition="all", stride=10), batch_size=8):
        mask = batch.target_mask("all")
        path = ConstantVelocity().predict(batch, mask).most_likely()[mask][:, -1, 1].double()
        errors += float((path - batch.future[mask][:, -1, 1].double()).sum())
        count += int(mask.sum())
    assert row["targets"] == count > 0
    assert abs(row["cv"]["mean_error_y_m"][-1] - errors / count) < 1e-3
    for k in range(5):  # a mean error is never larger than the RMSE
        assert abs(row["cv"]["mean_error_y_m"][k]) <= row["cv"]["rmse_m"][k] + 1e-9


def test_the_script_writes_its_json(tiny_cache, tmp_path):
    out = tmp_path / "bias.json"
    _load().main(["--data", str(tiny_cache.root), "--partition", "all", "--stride", "20", "--out", str(out)])
    result = json.loads(out.read_text())
    (row,) = result["caches"].values()
    assert result["model"] == "ded-ahead" and result["git_commit"] and row["targets"] > 0  # the shipped default
    assert len(row["model"]["rmse_m"]) == len(row["cv"]["mean_error_y_m"]) == 5
    assert torch.tensor(row["model"]["rmse_m"]).gt(0).all()
