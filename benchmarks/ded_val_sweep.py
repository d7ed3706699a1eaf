"""A trained DED on val: RMSE at several sampler settings (M, S) with their FLOPs per 100-agent
scene, the calibration tuned on val, and the diagnostics table.

Usage:
  python benchmarks/ded_val_sweep.py CKPT CACHE OUT.json [--stride 20] [--settings 32,10 16,5 8,3] [--sweep-only]

Val only (the test partition is never touched). Each setting is scored by ``evaluate`` on the val
targets at ``--stride`` (200 bootstrap resamples), its FLOPs counted on ``synthetic_scene(100)``;
each row names the sampler it ran at (``evaluate``'s, the model's own description).
The results behind docs/results.md, "DED's cost", are benchmarks/out/ded-val-sweep-*.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset
from ded.data.synthetic import synthetic_scene
from ded.evaluation.calibration_tuning import tune_calibration
from ded.evaluation.diagnostics import diagnose, format_diagnostics
from ded.evaluation.evaluate import evaluate
from ded.evaluation.flops import count_flops
from ded.io import write_result_json
from ded.models.checkpoint import load_model
from ded.models.ded.model import is_full_ded
from ded.models.diffusion import SamplerChange
from ded.provenance import provenance


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("cache", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--stride", type=int, default=20)
    parser.add_argument("--settings", nargs="+", default=["32,10", "16,10", "32,5", "16,5", "8,5", "8,3"],
                        help="M,S pairs")
    parser.add_argument("--sweep-only", action="store_true", help="the sampler settings only: no tuning, no diagnostics")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    model, _ = load_model(args.checkpoint)
    cache = TrajectoryCache.open(args.cache)
    scene = synthetic_scene(100, seed=0)
    result = {"checkpoint": str(args.checkpoint), "stride": args.stride, "sweep": [], **provenance()}
    for setting in args.settings:
        m, s = (int(x) for x in setting.split(","))
        with model.sampling(SamplerChange(num_samples=m, sample_steps=s)):
            started = time.perf_counter()
            scores = evaluate(model, cache, "val", stride=args.stride, batch_size=8, n_boot=200, seed=0)
            flops = count_flops(model, scene).total
        row = {"M": m, "S": s, "sampler": scores["sampler"], "rmse_m": scores["rmse_m"], "nll": scores["nll"], "coverage95": scores["coverage95"],
               "n_targets": scores["n_targets"], "gflops_100": flops / 1e9, "seconds": time.perf_counter() - started}
        print(json.dumps(row), flush=True)
        result["sweep"].append(row)
    if is_full_ded(model) and not args.sweep_only:
        val = SceneDataset(cache, "val", stride=args.stride)
        result["tuning"] = tune_calibration(model, val)
        print("tuned:", json.dumps(result["tuning"]["best"]), "paper rule:", result["tuning"]["paper_rule_val_rmse_5s_m"])
        result["diagnostics"] = diagnose(model, val)
        print(format_diagnostics(result["diagnostics"]), flush=True)
    write_result_json(result, args.out)


if __name__ == "__main__":
    main()
