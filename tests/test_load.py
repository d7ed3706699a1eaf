"""The load benchmark in its short form (benchmarks/load.py, 1 simulated minute): batch prediction and the
streaming predictor over a recording, resident memory sampled, no growth beyond a stated bound."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

LOAD = Path(__file__).resolve().parents[1] / "benchmarks" / "load.py"
GROWTH_BOUND_MB = 150.0  # over the second half of a phase; the model and caches are loaded by then
SECOND_PASS_BOUND_MB = 50.0  # the second batch pass over the recording above the first's peak


def test_load_short_form(tmp_path):
    pytest.importorskip("sumo", reason="the load benchmark simulates its recording")
    spec = importlib.util.spec_from_file_location("load_benchmark", LOAD)
    load = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(load)
    result = load.run(minutes=1.0, stride=10, every=50, work=tmp_path)
    predict, stream = result["predict"], result["stream"]
    assert predict["agents"] > 500 and predict["rows"] > 0
    assert stream["frames"] >= 550 and stream["predicted_frames"] >= 10
    assert stream["counts"]["late"] == stream["counts"]["duplicate"] == 0
    for phase in (predict, stream):
        assert phase["memory"]["samples"] >= 2
        assert phase["memory"]["second_half_growth_mb"] < GROWTH_BOUND_MB, phase["memory"]
    assert stream["memory_points"] <= 200 * 31  # the predictor holds 3 s per vehicle on the road
    # the batch path a second time over the same recording: no higher than the first (no leak)
    assert predict["second_pass_peak_over_first_mb"] < SECOND_PASS_BOUND_MB, predict
