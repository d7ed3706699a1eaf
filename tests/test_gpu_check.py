"""benchmarks/gpu_check.sh on this machine's CPU: the script a GPU machine runs (issue 12) trains DED
through `ded train`'s path on a synthetic recording and times a scene, with no data file or simulator."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_check.sh"


def test_gpu_check_runs_on_the_cpu_and_reports_steps_and_latency(tmp_path):
    out = tmp_path / "gpu-check.json"
    done = subprocess.run(["bash", str(SCRIPT), "--steps", "4", "--minutes", "0.3", "--agents", "20", "--out", str(out)],
                          env={**os.environ, "PYTHON": sys.executable, "OMP_NUM_THREADS": "1"},
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["device"] == "cpu" and result["train"]["steps"] == 4
    assert result["train"]["steps_per_s"] > 0 and result["latency"]["agents"] == 20
    assert 0 < result["latency"]["median_ms"] <= result["latency"]["p90_ms"]


def test_gpu_check_names_what_is_missing(tmp_path):
    """An interpreter without site-packages (python -S) lacks torch and the rest: exit 2, each named."""
    bare = tmp_path / "python"
    bare.write_text(f"#!/bin/sh\nexec {sys.executable} -S \"$@\"\n")
    bare.chmod(0o755)
    done = subprocess.run(["bash", str(SCRIPT)], env={**os.environ, "PYTHON": str(bare)}, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2
    assert "missing Python packages" in done.stderr and "torch" in done.stderr and "omegaconf" in done.stderr
