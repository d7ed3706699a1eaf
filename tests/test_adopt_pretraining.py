"""benchmarks/adopt_pretraining.py: a finished run on the simulated cache, the same run as a bench's
planned pretraining, is kept as that pretraining; any other run is refused and nothing is written."""

from __future__ import annotations

import json

from helpers import benchmark_module

from conftest import synthetic_highway
from ded.cli import main
from ded.data.cache import prepare

adopt = benchmark_module("adopt_pretraining")


def _other_cache(tmp_path):
    source = tmp_path / "highway.txt"
    source.write_text("\n".join(synthetic_highway(n_vehicles=24, frames=320, seed=3)) + "\n")
    prepare([source], tmp_path / "cache")
    return tmp_path / "cache"


def test_a_finished_run_of_the_same_plan_is_kept_as_the_pretraining(tiny_cache, tmp_path, capsys):
    sim = ["bench", "--data", str(tiny_cache.root), "--out", str(tmp_path / "sim"), "--name", "sim", "--quick",
           "--test-stride", "8", "--models", "vlstm", "--results", str(tmp_path / "sim.md")]
    assert main(sim) == 0
    data = _other_cache(tmp_path)
    common = ["--data", str(data), "--out", str(tmp_path / "real"), "--pretrain-data", str(tiny_cache.root)]
    assert adopt.main([*common, "--quick", "--entry", "vlstm", "--run", str(tmp_path / "sim" / "runs" / "vlstm")]) == 0
    kept = tmp_path / "real" / "pretrain" / "vlstm"
    assert (kept / "best.pt").read_bytes() == (tmp_path / "sim" / "runs" / "vlstm" / "best.pt").read_bytes()
    capsys.readouterr()
    real = ["bench", *common, "--name", "real", "--quick", "--test-stride", "8", "--models", "vlstm",
            "--results", str(tmp_path / "real.md")]
    assert main(real) == 0
    out = capsys.readouterr().out
    assert "training vlstm (pretraining on" not in out
    assert "vlstm (pretraining on cache): its run with this key finished earlier, kept" in out
    summary = json.loads((tmp_path / "real" / "runs" / "vlstm" / "train-summary.json").read_text())
    assert summary["init_from"] == str(kept / "best.pt")


def test_another_run_is_refused_with_its_differences(tiny_cache, tmp_path, capsys):
    sim = ["bench", "--data", str(tiny_cache.root), "--out", str(tmp_path / "sim"), "--name", "sim", "--quick",
           "--test-stride", "8", "--models", "vlstm", "--results", str(tmp_path / "sim.md")]
    assert main(sim) == 0
    data = _other_cache(tmp_path)
    run = str(tmp_path / "sim" / "runs" / "vlstm")
    # without --quick the planned budget is the bench's default, not the run's
    argv = ["--data", str(data), "--out", str(tmp_path / "real"), "--pretrain-data", str(tiny_cache.root),
            "--entry", "vlstm", "--run", run]
    assert adopt.main(argv) == 1
    err = capsys.readouterr().err
    assert "not adopted" in err and "train.max_steps" in err
    assert not (tmp_path / "real").exists()
    # the pretraining cache must be the run's own
    assert adopt.main([*argv[:4], "--pretrain-data", str(data), *argv[6:], "--quick"]) == 1
    assert "cache key" in capsys.readouterr().err
    assert not (tmp_path / "real").exists()
    # an untrained entry has no pretraining to adopt
    assert adopt.main([*argv[:6], "--entry", "gbt", "--run", run, "--quick"]) == 1
    assert "does not pretrain it" in capsys.readouterr().err
