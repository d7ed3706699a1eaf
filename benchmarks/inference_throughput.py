"""Batched inference throughput: agents per second of `ded predict` over a whole file, on 1 and 2 threads.

Usage:
  python benchmarks/inference_throughput.py CACHE [--checkpoint CKPT] [--threads 1 2] [--stride 1]
      [--batch-size 16] [--out benchmarks/out/inference-throughput.json]

Runs ``ded.evaluation.predict.predict_cache`` (what `ded predict` runs: every agent with a full history
at every ``--stride``-th anchor, the export written as parquet) with the shipped model (or
``--checkpoint``) once per ``--threads`` value, after one warm-up batch, and reports agents, rows
written and agents per second for each.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch


def run(cache_path: Path, checkpoint: Path | None, threads: list[int], stride: int, batch_size: int) -> dict:
    from ded.data.cache import TrajectoryCache
    from ded.evaluation.predict import predict_cache
    from ded.models.checkpoint import load_model
    from ded.models.shipped import checkpoint_or_shipped
    from ded.provenance import provenance

    cache = TrajectoryCache.open(cache_path)
    path = checkpoint_or_shipped(checkpoint)
    model, payload = load_model(path)
    result = {"cache": str(cache_path), "checkpoint": str(path), "architecture": payload["architecture"],
              "stride": stride, "batch_size": batch_size, "runs": [], **provenance()}
    before = torch.get_num_threads()
    try:
        with tempfile.TemporaryDirectory() as temporary:
            for count in threads:
                torch.set_num_threads(count)
                started = time.perf_counter()
                summary = predict_cache(model, cache, Path(temporary) / f"t{count}.parquet", stride=stride,
                                        batch_size=batch_size)
                seconds = time.perf_counter() - started
                result["runs"].append({"threads": count, **summary, "seconds": round(seconds, 2),
                                       "agents_per_s": round(summary["agents"] / seconds, 1)})
    finally:
        torch.set_num_threads(before)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cache", type=Path)
    parser.add_argument("--checkpoint", type=Path)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--stride", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/inference-throughput.json"))
    args = parser.parse_args()
    from ded.io import write_result_json

    result = run(args.cache, args.checkpoint, args.threads, args.stride, args.batch_size)
    write_result_json(result, args.out)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
