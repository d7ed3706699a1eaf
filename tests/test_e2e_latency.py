"""The end-to-end latency benchmark of issue 21 in its short form (the figures are in docs/results.md; this
checks that the script runs and reports what it says, never how fast)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ded.data.readers import read_ngsim
from ded.models.shipped import shipped_card

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "e2e_latency.py"


def _load():
    spec = importlib.util.spec_from_file_location("e2e_latency_benchmark", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


def test_crowded_recording_holds_every_vehicle_in_every_frame(tmp_path):
    path = tmp_path / "crowded.txt"
    rows = _load().crowded_recording(path, agents=12, frames=40)
    (recording,) = read_ngsim(path)
    assert rows == recording.num_rows == 12 * 40
    frames, counts = np.unique(recording.frame, return_counts=True)
    assert len(frames) == 40 and (counts == 12).all()


def test_e2e_latency_short_form(tmp_path):
    out = tmp_path / "e2e.json"
    _load().main(["--quick", "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["threads"] == 1 and result["torch"] and result["git_commit"]
    assert len(result["load_average_start"]) == len(result["load_average_end"]) == 3
    (row,) = result["rows"]
    assert row["agents"] == row["agents_per_scene"] == 20
    stored = shipped_card()["model_details"]["sampler"]  # the shipped model's stored sampler
    assert row["sampler_settings"]["M"] == stored["M"] and row["sampler_settings"]["S"] == stored["S"]
    assert "stored" in row["sampler"]
    assert set(row["paths_ms"]) == {"predict", "predict_batch16", "streaming", "model_only"}
    assert row["paths_ms"]["streaming"]["agents_per_frame"] == 20
    for name, timing in [*row["paths_ms"].items(), ("file_write", row["file_write_ms_per_scene"])]:
        assert 0 < timing["median_ms"] <= timing["p90_ms"], name
        assert timing["n"] >= 3, name
    assert row["cache_build_ms"] > 0 and row["read_ms_excluded"] > 0


def test_e2e_latency_compares_presets(tmp_path):
    """``--presets``: fresh models at their CPU presets, one row each, the shipped rows dropped by ``none``."""
    out = tmp_path / "e2e.json"
    _load().main(["--agents", "12", "--repeats", "3", "--warmup", "1", "--samplers", "none",
                  "--presets", "ded", "ded-ahead", "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["presets"] == ["ded", "ded-ahead"]
    labels = [row["sampler"] for row in result["rows"]]
    assert len(labels) == 2 and labels[0].startswith("ded preset") and labels[1].startswith("ded-ahead preset")
    assert result["rows"][0]["sampler_settings"] == result["rows"][1]["sampler_settings"]  # the same sampler
    for row in result["rows"]:
        assert row["agents_per_scene"] == 12 and 0 < row["paths_ms"]["predict"]["median_ms"]


def test_e2e_latency_pairs_two_models_scene_by_scene(tmp_path):
    """``--pair``: two models interleaved on the same scenes, SECOND's time over FIRST's with an interval;
    a checkpoint with ``@resolved`` is loaded with its overlaps resolved."""
    from ded.config import to_dict
    from ded.models.checkpoint import save_checkpoint

    module = _load()
    checkpoint, model = tmp_path / "ded-ahead.pt", module.preset_model("ded-ahead")
    save_checkpoint(checkpoint, "ded-ahead", model, {"model": to_dict(model.config), "train": {}})
    out = tmp_path / "pair.json"
    module.main(["--pair", "ded-ahead", f"{checkpoint}@resolved", "--agents", "12", "--repeats", "4", "--warmup", "1",
                 "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["pair"]["first"].startswith("ded-ahead preset") and "overlaps resolved" in result["pair"]["second"]
    (row,) = result["rows"]
    assert row["agents_per_scene"] == 12 and set(row["paths_ms"]) == {"predict", "model_only"}
    for timing in row["paths_ms"].values():
        ratio = timing["second_over_first"]
        assert ratio["n"] == 4 and ratio["ci95"][0] <= ratio["median_ratio"] <= ratio["ci95"][1]
        assert 0 < timing["first"]["median_ms"] and 0 < timing["second"]["median_ms"]
    figures = module.ratio_figures([1.0, 2.0, 3.0], [3.0, 2.0, 9.0])  # ratios 3, 1, 3; medians 2 and 3
    assert figures["median_ratio"] == 3.0 and figures["ratio_of_medians"] == 1.5
    label, loaded = module.pair_model(f"{checkpoint}@resolved")
    assert loaded.config.joint.resolve_overlaps and not module.pair_model(str(checkpoint))[1].config.joint.resolve_overlaps
    assert loaded.config.joint.resolve_modes == "most-likely"
    label, loaded = module.pair_model(f"{checkpoint}@resolved-all")
    assert loaded.config.joint.resolve_modes == "all" and "every sample" in label
    with pytest.raises(SystemExit, match="@resolved needs a checkpoint"):
        module.pair_model("ded-ahead@resolved")


def test_the_pair_is_timed_in_alternating_order_on_the_same_scenes(tmp_path, monkeypatch):
    """Each scene is predicted by both models, FIRST then SECOND on even scenes, the other way on odd ones."""
    module = _load()
    calls = []

    class Recording(torch.nn.Module):
        def __init__(self, name, model):
            super().__init__()
            self.name, self.model = name, model

        def predict(self, batch, select, noise_seed=None):
            calls.append((self.name, int(batch.time_key[0])))
            return self.model.predict(batch, select, noise_seed=noise_seed)

        def forward(self, batch):
            return self.model(batch)

    base = module.preset_model("ded-ahead")
    path = tmp_path / "crowded.txt"
    module.crowded_recording(path, 6, 40)
    cache, _ = module.build_cache(path, tmp_path / "cache")
    scene = module.collate_scenes([module.SceneDataset(cache, "all", stride=1, require_future=False)[0]])
    module.time_pair(Recording("a", base), Recording("b", base), cache, scene, tmp_path, warmup=1, repeats=3)
    assert [name for name, _ in calls] == ["a", "b", "b", "a", "a", "b", "b", "a"]
    assert [key for _, key in calls[0::2]] == [key for _, key in calls[1::2]]  # both on the same scene
