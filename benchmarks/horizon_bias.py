"""Where a model's long-horizon error comes from: the signed mean error of its most likely path, per horizon.

Usage:
  python benchmarks/horizon_bias.py --data CACHE [CACHE ...] [--checkpoint CKPT] [--partition test]
      [--stride 10] [--out benchmarks/out/horizon-bias.json]

For each cache, the model (default: the shipped DED at its stored sampler, keyed noise seed 0) and
constant velocity predict every target of ``--partition`` at every ``--stride``-th anchor; at 1..5 s
the script reports each one's RMSE and its **signed mean error** along the road (predicted minus
true y, m: negative is a prediction that falls short, i.e. traffic assumed slower than it is) and
across it (x), and the model's mean error relative to CV's path (how much slower or faster than
constant velocity it predicts). A model whose 4-5 s error is mostly a bias that CV does not have,
and whose bias changes sign or size between data it was tuned on and data it never saw, carries the
traffic of its tuning period (the road-ahead issue's guess about the shipped model).

Each cache's rows: ``targets``, ``vehicles``, ``model`` / ``cv`` (``rmse_m``, ``mean_error_y_m``,
``mean_error_x_m``; at 1..5 s) and ``model_minus_cv_y_m`` (the mean of the model's y minus CV's y).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, scene_loader
from ded.io import write_result_json
from ded.models.baselines.cv import ConstantVelocity
from ded.models.checkpoint import load_model
from ded.models.shipped import shipped_checkpoint
from ded.provenance import provenance
from ded.units import STEP_DT_S

HORIZONS = (5, 10, 15, 20, 25)  # future points at 1..5 s


def bias_of(model, cache: TrajectoryCache, partition: str, stride: int, batch_size: int = 8) -> dict:
    """The per-horizon RMSE and signed mean errors of ``model`` and CV on one cache (module docstring)."""
    cv = ConstantVelocity().eval()
    index = torch.tensor(HORIZONS) - 1
    sums = {name: {"sq": torch.zeros(5, dtype=torch.float64), "y": torch.zeros(5, dtype=torch.float64),
                   "x": torch.zeros(5, dtype=torch.float64)} for name in ("model", "cv")}
    gap = torch.zeros(5, dtype=torch.float64)
    count, vehicles = 0, set()
    dataset = SceneDataset(cache, partition=partition, stride=stride)
    with torch.no_grad():
        for batch in scene_loader(dataset, batch_size=batch_size):
            mask = batch.target_mask(partition)
            if not mask.any():
                continue
            truth = batch.future[mask][:, index].double()  # (A, 5, 2)
            paths = {}
            for name, m in (("model", model), ("cv", cv)):
                paths[name] = m.predict(batch, mask, noise_seed=0).most_likely()[mask][:, index].double()
                error = paths[name] - truth
                sums[name]["sq"] += error.square().sum(-1).sum(0)
                sums[name]["y"] += error[..., 1].sum(0)
                sums[name]["x"] += error[..., 0].sum(0)
            gap += (paths["model"][..., 1] - paths["cv"][..., 1]).sum(0)
            count += int(mask.sum())
            vehicles.update(batch.vehicle_id[mask].tolist())
    row = {"targets": count, "vehicles": len(vehicles)}
    for name, s in sums.items():
        row[name] = {"rmse_m": [round(float(v), 3) for v in (s["sq"] / count).sqrt()],
                     "mean_error_y_m": [round(float(v), 3) for v in s["y"] / count],
                     "mean_error_x_m": [round(float(v), 3) for v in s["x"] / count]}
    row["model_minus_cv_y_m"] = [round(float(v), 3) for v in gap / count]
    return row


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, nargs="+", required=True, metavar="CACHE")
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped DED")
    parser.add_argument("--partition", default="test")
    parser.add_argument("--stride", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/horizon-bias.json"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    checkpoint = args.checkpoint or shipped_checkpoint()
    model, _ = load_model(checkpoint)
    model.eval()
    began = time.perf_counter()
    rows = {}
    for path in args.data:
        cache = TrajectoryCache.open(path)
        rows[path.name] = {"recordings": [r["name"] for r in cache.meta["recordings"]],
                           **bias_of(model, cache, args.partition, args.stride)}
        r = rows[path.name]
        print(f"{path.name}: {r['targets']} targets; model RMSE {r['model']['rmse_m']} mean y error "
              f"{r['model']['mean_error_y_m']}; CV RMSE {r['cv']['rmse_m']} mean y error {r['cv']['mean_error_y_m']}",
              flush=True)
    result = {"checkpoint": checkpoint.name, "model": model.name, "sampler": model.sampler_description(),
              "partition": args.partition, "stride": args.stride, "horizons_s": [h * STEP_DT_S for h in HORIZONS],
              "seconds": round(time.perf_counter() - began, 1), "caches": rows, **provenance()}
    write_result_json(result, args.out)
    return result


if __name__ == "__main__":
    main()
