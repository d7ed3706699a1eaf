"""Where the batch path's resident memory goes: `ded predict`'s loop over one recording, several passes.

Usage:
  python benchmarks/memory_trace.py [--minutes 10] [--passes 3] [--stride 10] [--no-writer]
      [--mmap-threshold BYTES] [--work DIR] [--out benchmarks/out/memory-trace.json]

Simulates ``--minutes`` of the default scenario (seed 0; kept in ``--work`` for a re-run), then runs
``predict_cache`` (or, with ``--no-writer``, the same loop without the export) ``--passes`` times over
it in one process. A thread samples, every 0.2 s, the anonymous and the file-backed resident memory
(``RssAnon``, ``RssFile``: the cache's memory-mapped pages are file-backed) and Arrow's allocated
bytes; each pass is cut into 8 windows whose lowest and highest anonymous memory are reported, with
the pass's seconds. A later pass that peaks no higher than the first shows that the growth inside the
first is the allocator reaching the working set of the largest batches, not a leak.
``--mmap-threshold`` sets glibc's ``M_MMAP_THRESHOLD`` (allocations above it are mapped and returned
at free; it also turns off glibc's adaptive threshold) to measure that alternative's cost.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import time
from pathlib import Path

import numpy as np

M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter


def _status() -> dict[str, float]:
    import pyarrow as pa

    from ded.io import resident_mb

    return {**resident_mb("RssAnon", "RssFile"), "arrow": pa.total_allocated_bytes() / 2**20}


def run(minutes: float, passes: int, stride: int, writer: bool, mmap_threshold: int | None, work: Path) -> dict:
    import torch

    from ded.data.cache import TrajectoryCache, prepare
    from ded.data.scenes import SceneDataset, scene_loader
    from ded.evaluation.predict import predict_cache
    from ded.io import MemorySampler, release_memory
    from ded.models.checkpoint import load_model
    from ded.models.shipped import shipped_checkpoint
    from ded.provenance import provenance
    from ded.sim.simulator import simulate

    torch.set_num_threads(1)
    if mmap_threshold is not None:
        ctypes.CDLL("libc.so.6").mallopt(M_MMAP_THRESHOLD, int(mmap_threshold))
    cache_dir = work / f"cache-{minutes:g}min"
    if not (cache_dir / "meta.json").is_file():
        prepare(simulate(work / f"sim-{minutes:g}min", recordings=1, minutes=minutes, seed=0), cache_dir)
    cache = TrajectoryCache.open(cache_dir)
    model, _ = load_model(shipped_checkpoint())
    result = {"minutes": minutes, "rows": int(cache.meta["counts"]["rows"]), "stride": stride, "writer": writer,
              "mmap_threshold": mmap_threshold, "threads": 1, "passes": [], **provenance()}
    for index in range(passes):
        with MemorySampler(sample=_status) as sampler:
            began = time.perf_counter()
            if writer:
                predict_cache(model, cache, work / f"preds-{index}.parquet", stride=stride, batch_size=16)
            else:
                dataset = SceneDataset(cache, partition="all", stride=stride, require_future=False)
                with torch.inference_mode():
                    for number, batch in enumerate(scene_loader(dataset, batch_size=16)):
                        model.predict(batch, batch.agent_valid & batch.history_valid.all(dim=-1), noise_seed=0)
                        if number % 10 == 9:
                            release_memory()
            seconds = time.perf_counter() - began
        samples = sampler.samples
        anonymous = np.array([s.get("RssAnon", 0.0) for s in samples] or [0.0])
        windows = np.array_split(anonymous, 8)
        result["passes"].append({
            "seconds": round(seconds, 1),
            "anonymous_window_low_mb": [round(float(w.min()), 0) for w in windows if len(w)],
            "anonymous_window_high_mb": [round(float(w.max()), 0) for w in windows if len(w)],
            "anonymous_peak_mb": round(float(anonymous.max()), 1),
            "file_backed_mb": [round(samples[0].get("RssFile", 0.0), 1), round(samples[-1].get("RssFile", 0.0), 1)]
            if samples else None,
            "arrow_peak_mb": round(max((s["arrow"] for s in samples), default=0.0), 1),
        })
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--stride", type=int, default=10)
    parser.add_argument("--no-writer", action="store_true", help="the loop without the export")
    parser.add_argument("--mmap-threshold", type=int)
    parser.add_argument("--work", type=Path, default=Path("/tmp/ded-memory-trace"))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/memory-trace.json"))
    args = parser.parse_args()
    from ded.io import write_result_json

    args.work.mkdir(parents=True, exist_ok=True)
    result = run(args.minutes, args.passes, args.stride, not args.no_writer, args.mmap_threshold, args.work)
    write_result_json(result, args.out)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
