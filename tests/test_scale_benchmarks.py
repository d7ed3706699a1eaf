"""The loader and inference-throughput benchmarks of issue 12 in their short forms (the figures are in
docs/results.md; these check that the scripts run and report what they say)."""

from __future__ import annotations

import pytest
from helpers import benchmark_module

from ded.data.scenes import default_workers


def test_loader_throughput_short_form(tiny_cache):
    result = benchmark_module("loader_throughput").run(tiny_cache.root, workers=[0], batches=3, steps=1, threads=1)
    assert result["delivered_scenes_per_s"]["0"] > 0
    assert set(result["consumed_scenes_per_s"]) == {"ded", "cslstm"}
    assert all(v > 0 for v in result["consumed_scenes_per_s"].values())


def test_inference_throughput_short_form(tiny_cache):
    result = benchmark_module("inference_throughput").run(tiny_cache.root, None, threads=[1, 2], stride=20, batch_size=4)
    assert [r["threads"] for r in result["runs"]] == [1, 2]
    assert result["runs"][0]["agents"] == result["runs"][1]["agents"] > 0
    assert all(r["agents_per_s"] > 0 for r in result["runs"])


@pytest.mark.parametrize(("gpu", "cores", "expected"), [(False, 2, 0), (False, 16, 0), (True, 16, 8), (True, 2, 1),
                                                         (True, 64, 8)])
def test_default_workers(gpu, cores, expected):
    assert default_workers(gpu, cores) == expected


def test_ded_cost_profile_attributes_the_operators_to_their_stages():
    from ded.data.synthetic import synthetic_scene
    from ded.models.registry import build
    from ded.training.config import resolve_run_config

    cost = benchmark_module("ded_cost")
    model = build("ded", resolve_run_config("ded", preset="ded-cpu", train_block="sim").model).eval()
    batch = synthetic_scene(12, seed=0)
    times = cost.stage_times(model, batch, repeats=2)
    profiled = cost.stage_profile(model, batch, passes=2, top=3)
    assert set(times) == set(profiled) == set(cost.STAGES)
    for stage, entry in profiled.items():
        assert entry["total_ms"] > 0 and len(entry["top_ms"]) <= 3, stage
        assert entry["total_ms"] >= sum(entry["top_ms"].values()) - 1e-6
    everything = cost.stage_profile(model, batch, passes=1, top=1000)
    assert any("lstm" in op or "rnn" in op for op in everything["ge"]["top_ms"])  # GE's LSTM, in GE only
    assert not any("lstm" in op or "rnn" in op for stage in STAGES_BUT_GE for op in everything[stage]["top_ms"])
    assert any("mm" in op for op in everything["ed_sampling"]["top_ms"])


STAGES_BUT_GE = ("ep", "ed_sampling", "kde", "tp")
