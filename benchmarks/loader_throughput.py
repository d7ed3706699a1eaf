"""Does data loading starve training? Scenes per second the loader delivers against what DED and CS-LSTM consume.

Usage:
  python benchmarks/loader_throughput.py CACHE [--workers 0 1 2] [--batches 60] [--steps 15]
      [--threads 1] [--out benchmarks/out/loader-throughput.json]

Delivered: ``scene_loader`` over the train partition (shuffled, the train block's batch size and
stride), ``--batches`` batches after 5 warm-up batches, for each ``--workers``. Consumed: training
steps (forward, backward, AdamW step) of DED and CS-LSTM (their ``-cpu`` presets) on batches already
in memory, ``--steps`` steps after 3 warm-ups, on ``--threads`` torch threads. The loader starves a
model when it delivers fewer scenes per second than the model consumes; ``train.num_workers``'s
default (-1: ``ded.data.scenes.default_workers``) follows from the figures.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch


def delivered(dataset, batch_size: int, workers: int, batches: int) -> float:
    from ded.data.scenes import scene_loader

    loader = scene_loader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers, seed=0)
    iterator = iter(loader)
    for _ in range(5):
        next(iterator)
    started, scenes = time.perf_counter(), 0
    for _ in range(batches):
        scenes += next(iterator).num_scenes
    return scenes / (time.perf_counter() - started)


def consumed(model_name: str, cache, dataset, batch_size: int, steps: int) -> float:
    from ded.data.scenes import SceneDataset, scene_loader
    from ded.models.registry import build
    from ded.training.config import resolve_run_config

    config = resolve_run_config(model_name, recording_names=cache.recording_names)
    model = build(model_name, config.model)
    model.fit_statistics(scene_loader(SceneDataset(cache, "train", stride=50), batch_size=32))
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)
    loader = iter(scene_loader(dataset, batch_size=batch_size, shuffle=True, seed=1))
    batches = [next(loader) for _ in range(steps + 3)]
    model.train()
    started = 0.0
    for index, batch in enumerate(batches):
        if index == 3:
            started = time.perf_counter()
        terms = model.loss(batch, partition="train")
        optimiser.zero_grad()
        terms.total.backward()
        optimiser.step()
        model.trained_steps += 1
    return steps * batch_size / (time.perf_counter() - started)


def run(cache_path: Path, workers: list[int], batches: int, steps: int, threads: int) -> dict:
    from ded.data.cache import TrajectoryCache
    from ded.data.scenes import SceneDataset, default_workers
    from ded.provenance import provenance
    from ded.training.config import resolve_run_config

    torch.set_num_threads(threads)
    cache = TrajectoryCache.open(cache_path)
    train_cfg = resolve_run_config("ded", recording_names=cache.recording_names).train
    dataset = SceneDataset(cache, "train", stride=train_cfg.train_stride)
    result = {"cache": str(cache_path), "train_scenes": len(dataset), "batch_size": train_cfg.batch_size,
              "threads": threads, "cpu_count": __import__("os").cpu_count(),
              "default_workers_here": default_workers(accelerator_is_gpu=False),
              "delivered_scenes_per_s": {}, "consumed_scenes_per_s": {}, **provenance()}
    for count in workers:
        result["delivered_scenes_per_s"][str(count)] = round(delivered(dataset, train_cfg.batch_size, count, batches), 1)
    for model_name in ("ded", "cslstm"):
        result["consumed_scenes_per_s"][model_name] = round(
            consumed(model_name, cache, dataset, train_cfg.batch_size, steps), 1)
    slowest = min(result["delivered_scenes_per_s"].values())
    result["loader_over_fastest_model"] = round(slowest / max(result["consumed_scenes_per_s"].values()), 1)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cache", type=Path)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--batches", type=int, default=60)
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/loader-throughput.json"))
    args = parser.parse_args()
    from ded.io import write_result_json

    result = run(args.cache, args.workers, args.batches, args.steps, args.threads)
    write_result_json(result, args.out)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
