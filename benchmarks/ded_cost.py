"""DED's cost per scene: FLOPs, parameters, latency on one CPU thread, and where the time goes.

Usage:
  python benchmarks/ded_cost.py [--config ded-cpu] [--agents 100 150] [--repeats 20]
      [--out benchmarks/out/ded-cost.json]

The model is built from the preset (weights do not change the cost), with the preset's sampler;
the scene is ``ded.data.synthetic.synthetic_scene(N, seed=0)``. FLOPs follow
``ded.evaluation.flops`` (2 x multiply-accumulates, every sampling step included). Latency is the
median of ``--repeats`` inference passes on one thread (``measure_latency``); the stages (GE, EP,
ED's sampling, the kernel density, TP) are timed one by one under ``torch.inference_mode``, median
of the same number of passes. The goal (issue 10): a 150-agent scene in at most 20 ms.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from ded.data.synthetic import synthetic_scene
from ded.evaluation.complexity import count_parameters, measure_latency
from ded.evaluation.flops import count_flops
from ded.io import atomic_path
from ded.models.registry import build
from ded.provenance import provenance
from ded.training.config import resolve_run_config

GOAL_MS_150 = 20.0


def stage_times(model, batch, repeats: int) -> dict[str, float]:
    """Median milliseconds of each stage of one DED pass over every agent of ``batch``."""
    times: dict[str, list[float]] = {k: [] for k in ("ge", "ep", "ed_sampling", "kde", "tp")}
    with torch.inference_mode():
        for _ in range(repeats):
            t0 = time.perf_counter()
            inputs = model.encode(batch, batch.agent_valid)
            t1 = time.perf_counter()
            proposals, _ = model.proposer(inputs.features, inputs.valid)
            endpoints = model.decode_endpoint(proposals, inputs.velocity)
            t2 = time.perf_counter()
            _, density = model.sample_density(inputs, model.config.diffusion.num_samples)
            t3 = time.perf_counter()
            density.log_prob(endpoints)
            t4 = time.perf_counter()
            model.decoder(inputs.features, inputs.valid, inputs.guidance, inputs.velocity, endpoints)
            t5 = time.perf_counter()
            for key, seconds in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                times[key].append(1000.0 * seconds)
    return {k: round(statistics.median(v), 2) for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="ded-cpu")
    parser.add_argument("--agents", type=int, nargs="+", default=[100, 150])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/ded-cost.json"))
    args = parser.parse_args()

    torch.set_num_threads(1)
    config = resolve_run_config("ded", preset=args.config, train_block="sim")
    model = build("ded", config.model).eval()
    rows = []
    for n in args.agents:
        batch = synthetic_scene(n, seed=0)
        flops = count_flops(model, batch)
        latency = measure_latency(model, batch, threads=1, repeats=args.repeats)
        rows.append({"agents": n, "gflops": round(flops.gflops, 4),
                     "gflops_by_submodule": {k: round(v / 1e9, 4) for k, v in flops.to_dict(1)["flops_by_submodule"].items()},
                     "latency_ms": {k: round(latency[k], 2) for k in ("median_ms", "p90_ms", "min_ms")},
                     "stages_ms": stage_times(model, batch, args.repeats)})
        print(f"{n} agents: {flops.gflops:.3f} GFLOPs, median {latency['median_ms']:.1f} ms "
              f"(p90 {latency['p90_ms']:.1f}); stages {rows[-1]['stages_ms']}", flush=True)
    result = {"config": args.config, "sampler": model.sampler_description(), "parameters": count_parameters(model),
              "threads": 1, "torch": torch.__version__, "goal_ms_150_agents": GOAL_MS_150, "rows": rows,
              **provenance()}
    by_agents = {row["agents"]: row for row in rows}
    if 150 in by_agents:
        result["goal_met"] = by_agents[150]["latency_ms"]["median_ms"] <= GOAL_MS_150
    with atomic_path(args.out) as temporary:
        temporary.write_text(json.dumps(result, indent=2) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
