"""The `gbt` baseline's cost per scene: one-thread predict latency, and where the time goes.

Usage:
  python benchmarks/gbt_cost.py --checkpoint RUN/best.pt [--agents 50 100 150 300] [--repeats 50]
      [--out benchmarks/out/gbt-cost.json]

The model is a fitted checkpoint (the cost depends on its trees, which the file records); the scene
is ``ded.data.synthetic.synthetic_scene(N, seed=0)``, every agent predicted. Latency is
``measure_latency`` on one thread (``model(batch)`` under inference mode, the model's ordinary path):
median and p90 over ``--repeats`` passes after 5 warm-ups. The stages (the feature function, the
trees; the rest is the spline, the CV path and the padding) are timed the same way, median. The
machine's load average is recorded before and after: on a busy machine (more runnable threads than
cores) every wall-clock figure is slower than on an idle one, so the thread's own CPU time per pass
(``time.thread_time``, median; LightGBM predicts in the calling thread with one thread) is recorded
beside it: what the pass costs when the core is its own.
The goal (issue 22): a 150-agent scene in under 10 ms.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch

from ded.data.synthetic import synthetic_scene
from ded.evaluation.complexity import latency_goal_result, measure_latency
from ded.io import write_result_json
from ded.models.baselines.gbt_features import scene_features, scene_rows
from ded.models.checkpoint import load_model
from ded.timing import lap, summary_ms, time_repeated

GOAL_MS_150 = 10.0


def stage_times(model, batch, repeats: int) -> dict[str, float]:
    """Median milliseconds of the feature function and of the trees over every agent of ``batch`` (with the
    scene's rounds, ``GBTConfig.scene_rounds``: the rows and every round's trees)."""
    features_ms, trees_ms = [], []
    with torch.inference_mode():
        for index in range(repeats + 5):
            kept_features, kept_trees = (features_ms, trees_ms) if index >= 5 else ([], [])  # 5 warm-ups
            if model.reads_scene:  # the scene's rounds: every agent a row, each round's trees in turn
                with lap(kept_features):
                    rows, _ = scene_rows(batch)
                with lap(kept_trees):
                    model.scene_knots(rows)
                continue
            with lap(kept_features):
                features = scene_features(batch)[batch.agent_valid].double().numpy()
            with lap(kept_trees):
                model.knot_residuals(features)
    return {"features_ms": round(summary_ms(features_ms)["median_ms"], 3),
            "trees_ms": round(summary_ms(trees_ms)["median_ms"], 3)}


def cpu_times(model, batch, repeats: int) -> dict[str, float]:
    """Median and p90 of the calling thread's CPU milliseconds per ``model(batch)`` pass (one thread)."""
    with torch.inference_mode():
        figures = summary_ms(time_repeated(lambda: model(batch), repeats, warmup=5, clock=time.thread_time))
    return {"cpu_median_ms": round(figures["median_ms"], 3), "cpu_p90_ms": round(figures["p90_ms"], 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, type=Path, help="a fitted gbt run's best.pt")
    parser.add_argument("--agents", type=int, nargs="+", default=[50, 100, 150, 300])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/gbt-cost.json"))
    args = parser.parse_args(argv)
    model, payload = load_model(args.checkpoint)
    if payload["architecture"] != "gbt":
        print(f"{args.checkpoint}: holds a {payload['architecture']} model, not gbt", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    load_before = os.getloadavg()
    rows = []
    for agents in args.agents:
        batch = synthetic_scene(agents, seed=0)
        latency = measure_latency(model, batch, threads=1, repeats=args.repeats, warmup=5)
        stages = stage_times(model, batch, args.repeats)
        cpu = cpu_times(model, batch, args.repeats)
        rows.append({"agents": agents, "median_ms": round(latency["median_ms"], 3), "p90_ms": round(latency["p90_ms"], 3),
                     "min_ms": round(latency["min_ms"], 3), **cpu, **stages})
        print(f"{agents:4d} agents: median {latency['median_ms']:.2f} ms, p90 {latency['p90_ms']:.2f} ms, CPU "
              f"{cpu['cpu_median_ms']:.2f} ms (features {stages['features_ms']:.2f} ms, trees {stages['trees_ms']:.2f} ms)",
              flush=True)
    what = "gbt predict latency per scene, one CPU thread, synthetic_scene(N, seed=0), every agent predicted"
    result = latency_goal_result(what, args.checkpoint, payload, model, args.repeats, rows, GOAL_MS_150, load_before)
    write_result_json(result, args.out)
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
