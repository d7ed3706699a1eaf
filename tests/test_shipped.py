"""The model shipped in the package: it loads, predicts, and beats constant velocity at 5 s on real and simulated data."""

from __future__ import annotations

import pandas as pd
import pytest

from ded.cli import main
from ded.data.cache import TrajectoryCache, prepare
from ded.evaluation.baselines import build_untrained
from ded.evaluation.evaluate import evaluate
from ded.models.checkpoint import load_model
from ded.models.shipped import shipped_card, shipped_checkpoint


@pytest.fixture(scope="module")
def shipped():
    return load_model(shipped_checkpoint())


def test_it_loads_is_small_and_has_its_card(shipped):
    model, payload = shipped
    assert payload["architecture"] == "ded" and payload["format_version"] == 3
    assert shipped_checkpoint().stat().st_size <= 5 * 1024 * 1024
    card = shipped_card()
    assert card["made_by"] and card["trained_at_commit"]
    assert card["scores"]["real_test"]["ratio_to_cv_5s"] < 1.0


def test_it_beats_cv_on_the_real_test_partition(shipped, partial_csv, tmp_path):
    model, _ = shipped
    prepare([partial_csv], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    ours = evaluate(model, cache, partition="test", stride=1, n_boot=50)
    cv = evaluate(build_untrained("cv", cache), cache, partition="test", stride=1, n_boot=50)
    assert ours["n_targets"] == cv["n_targets"] == 28_994
    assert ours["rmse_m"][-1] < cv["rmse_m"][-1]
    assert ours["nll"] < 3.35  # CV-Kalman's NLL on the same targets (docs/results.md)


def test_it_beats_cv_on_a_seeded_simulated_set(shipped, tmp_path):
    pytest.importorskip("sumo", reason="the sim extra (eclipse-sumo) is not installed")
    model, _ = shipped
    assert main(["simulate", "--out", str(tmp_path / "sim"), "--minutes", "3", "--seed", "11"]) == 0
    prepare(sorted((tmp_path / "sim").glob("*.txt")), tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    ours = evaluate(model, cache, partition="all", stride=5, n_boot=50)
    cv = evaluate(build_untrained("cv", cache), cache, partition="all", stride=5, n_boot=50)
    assert ours["n_targets"] >= 2000
    assert ours["rmse_m"][-1] < cv["rmse_m"][-1]


def test_predict_and_replay_use_it_when_no_checkpoint_is_given(head_txt, tmp_path, capsys):
    out = tmp_path / "preds.parquet"
    assert main(["predict", str(head_txt), "--out", str(out), "--stride", "100"]) == 0
    rows = pd.read_parquet(out)
    assert rows["mode"].nunique() == 6 and len(rows) > 1000
    assert main(["replay", str(head_txt), "--start", "400", "--seconds", "1", "--every", "5"]) == 0
    assert "latency per frame" in capsys.readouterr().out
