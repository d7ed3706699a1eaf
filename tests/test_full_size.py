"""benchmarks/full_size.py in its short form (synthetic recordings, no SUMO): both layouts prepared in fresh
processes with their phase times and peak memory, the other site skipped, a training process on the cache."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "full_size.py"


def test_full_size_short_form(tmp_path):
    spec = importlib.util.spec_from_file_location("full_size_benchmark", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    result = bench.run(recordings=2, minutes=0.4, other=1, other_minutes=0.3, train_steps=2, work=tmp_path,
                       synthetic=True)
    classic, csv = result["prepare_classic"], result["prepare_csv"]
    assert classic["rows"] == csv["rows"] > 0 and classic["recordings"] == csv["recordings"] == 2
    assert result["other_location_rows_skipped"] > 0  # the lankershim rows are in the csv, not in the cache
    for form in (classic, csv):
        assert form["read_rows_per_s"] > 0 and form["build_rows_per_s"] > 0 and form["peak_rss_mb"] > 0
        assert form["cache_mb"] > 0
        phases = form["phase_peak_rss_mb"]  # what bounds the peak, phase by phase
        assert set(phases) == {"read", "build", "write"} and 0 < max(phases.values()) <= form["peak_rss_mb"] + 1
    assert result["train"]["steps"] == 2 and result["train"]["peak_rss_mb"] > 0
