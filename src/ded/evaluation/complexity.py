"""Model complexity for the paper's table II: parameters, FLOPs and CPU latency per scene.

FLOPs are counted by ``ded.evaluation.flops`` (its docstring states the convention and what torch's
counter misses). Latency is measured separately, with the model's ordinary inference path (fast path
as configured), on ``threads`` CPU threads. The scene is ``ded.data.synthetic.synthetic_scene``
unless the caller gives one.
"""

from __future__ import annotations

import os

import torch
from torch import nn

from ded.data.batch import Batch
from ded.data.synthetic import synthetic_scene
from ded.evaluation.flops import count_flops, seeded_inference
from ded.models.base import TrajectoryModel
from ded.provenance import provenance
from ded.timing import summary_ms, time_repeated


# ----------------------------------------------------------------------------- parameters
def count_parameters(model: nn.Module, trainable_only: bool = True) -> int:
    """Number of parameters (trainable ones only by default; buffers never count)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


# ----------------------------------------------------------------------------- latency
def measure_latency(
    model: nn.Module, batch: Batch, threads: int = 1, repeats: int = 20, warmup: int = 3, seed: int | None = 0
) -> dict:
    """Wall-clock time of one inference forward pass per scene, on ``threads`` CPU threads.

    ``torch.set_num_threads(threads)`` during the measurement, restored afterwards; the model's
    ordinary inference path (eval, no_grad, the attention fast path as configured). Returns
    milliseconds per scene (the batch's time divided by its number of scenes): median, p90, mean,
    min, with the settings.
    """
    if repeats < 1 or warmup < 0 or threads < 1:
        raise ValueError(f"need repeats >= 1, warmup >= 0 and threads >= 1, got {repeats}, {warmup}, {threads}")
    scenes = batch.num_scenes if isinstance(batch, Batch) else 1
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(threads)
        with seeded_inference(model, seed):
            times = time_repeated(lambda: model(batch), repeats, warmup, per=scenes)
    finally:
        torch.set_num_threads(before)
    figures = summary_ms(times)
    return {**{key: figures[key] for key in ("median_ms", "p90_ms", "mean_ms", "min_ms")},
            "repeats": repeats, "warmup": warmup, "threads": threads, "scenes": scenes}


# ----------------------------------------------------------------------------- table II
def complexity_report(
    model: TrajectoryModel,
    num_agents: int = 100,
    seed: int = 0,
    threads: int = 1,
    repeats: int = 20,
    warmup: int = 3,
    depth: int = 1,
    batch: Batch | None = None,
) -> dict:
    """Parameters, FLOPs per scene (total and per submodule) and CPU latency per scene, with the settings.

    The scene is ``synthetic_scene(num_agents, seed)`` unless ``batch`` is given. JSON-ready.
    """
    batch = synthetic_scene(num_agents, seed=seed) if batch is None else batch
    flops = count_flops(model, batch, seed=seed)
    latency = measure_latency(model, batch, threads=threads, repeats=repeats, warmup=warmup, seed=seed)
    describe = model.describe()
    scenes = batch.num_scenes
    return {
        "model": model.name,
        "parameters": count_parameters(model),
        "flops_per_scene": flops.total / scenes,
        "gflops_per_scene": flops.gflops / scenes,
        **flops.to_dict(depth),
        "modules_not_run": [name for name in flops.top_level if not flops.used(name)],
        "zero_flop_modules": flops.zero_flop_modules(depth),
        "latency_ms_per_scene": latency,
        "settings": {
            "agents_per_scene": int(batch.agent_valid.sum()) // max(scenes, 1),
            "scenes": scenes,
            "threads": threads,
            "seed": seed,
            "torch": torch.__version__,
            "sampler": (describe or {}).get("sampler") if isinstance(describe, dict) else None,
            "describe": describe,
        },
    }


__all__ = ["complexity_report", "count_parameters", "measure_latency"]


def latency_goal_result(what: str, checkpoint, payload: dict, model: TrajectoryModel, repeats: int, rows: list[dict],
                        goal_ms_150: float, load_before: tuple[float, ...], warmup: int = 5) -> dict:
    """A latency benchmark's JSON (``benchmarks/gbt_cost.py``, ``idm_latency.py``): its ``rows`` (each with
    ``agents``, ``median_ms`` and ``cpu_median_ms``), whether the 150-agent row meets ``goal_ms_150``, the
    machine's load average before (``load_before``) and now, and the provenance."""
    load_after = os.getloadavg()
    at_150 = next((row for row in rows if row["agents"] == 150), None)
    return {
        "what": what,
        "checkpoint": str(checkpoint),
        "checkpoint_commit": payload.get("git_commit"),
        "model": model.describe(),
        "repeats": repeats,
        "warmup": warmup,
        "threads": 1,
        "rows": rows,
        "goal_ms_150_agents": goal_ms_150,
        "meets_goal_wall_median": None if at_150 is None else at_150["median_ms"] < goal_ms_150,
        "meets_goal_cpu_median": None if at_150 is None else at_150["cpu_median_ms"] < goal_ms_150,
        "load_average_1_5_15_min": {"before": [round(v, 2) for v in load_before],
                                    "after": [round(v, 2) for v in load_after]},
        "cpu_count": os.cpu_count(),
        **provenance(),
    }
