"""DED's sampling trade-off on a validation subset: DDIM at several S, and DDPM with all steps.

Usage: python benchmarks/sampler_tradeoff.py CKPT CACHE [--stride 20] [--steps 2 5 10 20 50]
Writes benchmarks/out/sampler_tradeoff.json: per sampler, RMSE at 1..5 s, minFDE@K, NLL and the
wall time per scene (one thread). Validation only: the test partition is never touched here.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, scene_loader
from ded.evaluation.evaluate import score_loader
from ded.io import write_result_json
from ded.models.checkpoint import load_model
from ded.models.diffusion import SamplerChange
from ded.provenance import provenance

REPO = Path(__file__).resolve().parents[1]


def score(model, loader, seed: int = 0) -> dict:
    """Metrics of ``model`` over the val targets of ``loader``, and seconds per scene."""
    torch.manual_seed(seed)
    started = time.perf_counter()
    result = score_loader(model, loader, "val")
    elapsed = time.perf_counter() - started
    scenes = sum(batch.num_scenes for batch in loader)
    return {"rmse_m": result["rmse_m"], "min_fde_m": result["min_fde_m"], "nll": result["nll"],
            "n_targets": result["n_targets"], "seconds_per_scene": elapsed / scenes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("cache", type=Path)
    parser.add_argument("--stride", type=int, default=20)
    parser.add_argument("--steps", type=int, nargs="+", default=[2, 5, 10, 20, 50])
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, _ = load_model(args.checkpoint)
    loader = list(scene_loader(SceneDataset(TrajectoryCache.open(args.cache), "val", stride=args.stride), batch_size=8))
    base = model.config.diffusion
    rows = []
    for steps in args.steps:
        model.set_sampler(SamplerChange(sampler="ddim", sample_steps=steps, eta=0.0))
        rows.append({"sampler": "ddim", "S": steps, **score(model, loader)})
        print(rows[-1], flush=True)
    model.set_sampler(SamplerChange(sampler="ddpm", sample_steps=base.diffusion_steps))
    rows.append({"sampler": f"ddpm ({base.ddpm_variance})", "S": base.diffusion_steps, **score(model, loader)})
    print(rows[-1], flush=True)
    out = REPO / "benchmarks" / "out"
    out.mkdir(parents=True, exist_ok=True)
    report = {"checkpoint": str(args.checkpoint), "cache": str(args.cache), "partition": "val",
              "anchor_stride": args.stride, "M": base.num_samples, "threads": 1, "rows": rows, **provenance()}
    write_result_json(report, out / "sampler_tradeoff.json")


if __name__ == "__main__":
    main()
