"""DED's cost per scene: FLOPs, parameters, latency on one CPU thread, and where the time goes.

Usage:
  python benchmarks/ded_cost.py [--config ded-cpu] [--agents 100 150] [--repeats 20]
      [--profile-agents 150] [--out benchmarks/out/ded-cost.json]

The model is built from the preset (weights do not change the cost), with the preset's sampler;
the scene is ``ded.data.synthetic.synthetic_scene(N, seed=0)``. FLOPs follow
``ded.evaluation.flops`` (2 x multiply-accumulates, every sampling step included). Latency is the
median of ``--repeats`` inference passes on one thread (``measure_latency``); the stages (GE, EP,
ED's sampling, the kernel density, TP) are timed one by one under ``torch.inference_mode``, median
of the same number of passes. The profile (``--profile-agents``, torch.profiler over 5 passes of
that scene) gives each stage's operators by self CPU time, in milliseconds per pass: where the
time goes, beside the stage times. The goal (issue 10): a 150-agent scene in at most 20 ms.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function

from ded.data.synthetic import synthetic_scene
from ded.evaluation.complexity import count_parameters, measure_latency
from ded.evaluation.flops import count_flops
from ded.io import write_result_json
from ded.models.registry import build
from ded.provenance import provenance
from ded.training.config import resolve_run_config

GOAL_MS_150 = 20.0


STAGES = ("ge", "ep", "ed_sampling", "kde", "tp")


def staged_pass(model, batch) -> list[float]:
    """One DED pass over every agent of ``batch``, stage by stage (each under its profiler label):
    the seconds of each stage."""
    marks = [time.perf_counter()]
    with record_function("ge"):
        inputs = model.encode(batch, batch.agent_valid)
    marks.append(time.perf_counter())
    with record_function("ep"):
        proposals, _ = model.proposer(inputs.features, inputs.valid)
        endpoints = model.decode_endpoint(proposals, inputs.velocity)
    marks.append(time.perf_counter())
    with record_function("ed_sampling"):
        _, density = model.sample_density(inputs, model.config.diffusion.num_samples)
    marks.append(time.perf_counter())
    with record_function("kde"):
        density.log_prob(endpoints)
    marks.append(time.perf_counter())
    with record_function("tp"):
        model.decoder(inputs.features, inputs.valid, inputs.guidance, inputs.velocity, endpoints)
    marks.append(time.perf_counter())
    return [b - a for a, b in zip(marks[:-1], marks[1:], strict=True)]


def stage_times(model, batch, repeats: int) -> dict[str, float]:
    """Median milliseconds of each stage of one DED pass over every agent of ``batch``."""
    times: dict[str, list[float]] = {k: [] for k in STAGES}
    with torch.inference_mode():
        for _ in range(repeats):
            for key, seconds in zip(STAGES, staged_pass(model, batch), strict=True):
                times[key].append(1000.0 * seconds)
    return {k: round(statistics.median(v), 2) for k, v in times.items()}


def stage_profile(model, batch, passes: int = 5, top: int = 8) -> dict[str, dict]:
    """Each stage's operators by self CPU time (torch.profiler), ms per pass: its ``top`` heaviest and
    the rest summed; an operator counts for the stage whose label encloses it."""
    with torch.inference_mode():
        staged_pass(model, batch)  # warm-up
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(passes):
                staged_pass(model, batch)
    events = prof.events()
    labels = [e for e in events if e.name in STAGES]
    by_stage: dict[str, dict[str, float]] = {k: {} for k in STAGES}
    for event in events:
        if event.name in STAGES:
            continue
        start, end = event.time_range.start, event.time_range.end
        stage = next((s.name for s in labels if s.time_range.start <= start and end <= s.time_range.end), None)
        if stage is not None:
            ops = by_stage[stage]
            ops[event.name] = ops.get(event.name, 0.0) + event.self_cpu_time_total / 1000.0 / passes
    out = {}
    for stage, ops in by_stage.items():
        ranked = sorted(ops.items(), key=lambda kv: -kv[1])
        out[stage] = {"total_ms": round(sum(ops.values()), 3), "top_ms": {k: round(v, 3) for k, v in ranked[:top]},
                      "rest_ms": round(sum(v for _, v in ranked[top:]), 3)}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="ded-cpu")
    parser.add_argument("--agents", type=int, nargs="+", default=[100, 150])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--profile-agents", type=int, default=150, help="the scene profiled (0: none)")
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
    profiled = {}
    if args.profile_agents > 0:
        profiled = {"agents": args.profile_agents, "passes": 5,
                    "stages": stage_profile(model, synthetic_scene(args.profile_agents, seed=0))}
        for stage, entry in profiled["stages"].items():
            top = ", ".join(f"{k.removeprefix('aten::')} {v:.2f}" for k, v in list(entry["top_ms"].items())[:5])
            print(f"  profile {stage}: {entry['total_ms']:.2f} ms of operators ({top}, ...)")
    result = {"config": args.config, "profile": profiled, "sampler": model.sampler_description(), "parameters": count_parameters(model),
              "threads": 1, "torch": torch.__version__, "goal_ms_150_agents": GOAL_MS_150, "rows": rows,
              **provenance()}
    by_agents = {row["agents"]: row for row in rows}
    if 150 in by_agents:
        result["goal_met"] = by_agents[150]["latency_ms"]["median_ms"] <= GOAL_MS_150
    write_result_json(result, args.out)
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
