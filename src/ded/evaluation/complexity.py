"""Model complexity for the paper's table II: parameters, FLOPs and CPU latency per scene.

FLOPs are counted by ``ded.evaluation.flops`` (its docstring states the convention and what torch's
counter misses). Latency is measured separately, with the model's ordinary inference path (fast path
as configured), on ``threads`` CPU threads. The scene is ``ded.data.synthetic.synthetic_scene``
unless the caller gives one.
"""

from __future__ import annotations

import torch
from torch import nn

from ded.data.batch import Batch
from ded.data.synthetic import synthetic_scene
from ded.evaluation.flops import count_flops, seeded_inference
from ded.models.base import TrajectoryModel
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
