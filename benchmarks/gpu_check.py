"""Train DED for a few hundred steps on whatever device there is, and time a 150-agent scene there.

Usage (``benchmarks/gpu_check.sh`` wraps it):
  python benchmarks/gpu_check.py [--steps 300] [--precision 32-true|bf16-mixed] [--agents 150]
      [--minutes 3] [--work DIR] [--out benchmarks/out/gpu-check.json]

Needs no data file and no simulator: it writes a synthetic recording
(``ded.data.synthetic.write_synthetic_recording``, classic NGSIM layout), prepares it, and trains DED
(the ``ded-cpu`` preset under the ``real`` train block) through ``ded train``'s own path
(``ded.training.train.train``: Lightning, the sharded loaders, pinned memory on a GPU) for
``--steps`` optimiser steps with one validation at the end. Reports the device, training steps per
second (validation excluded) and the latency of one ``--agents``-agent scene (median of 20 passes
after 5 warm-ups, synchronised on a GPU), in a JSON file. A check of the code path, not a result:
the recording is synthetic.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from ded.timing import summary_ms, time_repeated


def device_name() -> str:
    if torch.cuda.is_available():
        return f"cuda: {torch.cuda.get_device_name(0)}"
    return "cpu"


def latency_ms(model, agents: int, device: torch.device, repeats: int = 20, warmup: int = 5) -> dict:
    """Median / p90 milliseconds of one inference pass over a synthetic scene of ``agents`` agents."""
    from ded.data.synthetic import synthetic_scene

    batch = synthetic_scene(agents, seed=0).to(device)
    model = model.to(device).eval()
    synchronize = torch.cuda.synchronize if device.type == "cuda" else None
    with torch.inference_mode():
        times = time_repeated(lambda: model(batch, noise_seed=0), repeats, warmup, synchronize=synchronize)
    figures = summary_ms(times)
    return {"agents": agents, "median_ms": round(figures["median_ms"], 2), "p90_ms": round(figures["p90_ms"], 2),
            "repeats": repeats}


def run(steps: int, precision: str, agents: int, minutes: float, work: Path) -> dict:
    from ded.data.cache import prepare
    from ded.data.synthetic import write_synthetic_recording
    from ded.models.checkpoint import load_model
    from ded.provenance import provenance
    from ded.training.config import TrainBudget
    from ded.training.hardware import Hardware
    from ded.training.train import plan_run, train

    began = time.perf_counter()
    rows = write_synthetic_recording(work / "synthetic.txt", minutes=minutes, seed=0)
    prepare([work / "synthetic.txt"], work / "cache", force=True)
    data_s = time.perf_counter() - began
    plan = plan_run(work / "cache", work / "run", model="ded", train_block="real",
                    budget=TrainBudget(max_steps=steps, val_every_steps=steps, val_max_scenes=32, lr_warmup_steps=10))
    summary = train(plan, progress=False, hardware=Hardware(precision=precision))
    trained_s = summary["train_seconds"] - summary["val_seconds"]
    model, _ = load_model(work / "run" / "best.pt")
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return {
        "device": device_name(), "torch": torch.__version__, "precision": precision,
        "cpu_threads": torch.get_num_threads(),
        "data": {"synthetic_rows": rows, "minutes": minutes, "seconds": round(data_s, 1)},
        "train": {"steps": summary["optimiser_steps"], "batch_size": plan.config.train.batch_size,
                  "seconds_without_validation": round(trained_s, 1),
                  "steps_per_s": round(summary["optimiser_steps"] / max(trained_s, 1e-9), 2),
                  "val_rmse_5s_m": summary["best_val_rmse_5s_m"]},
        "latency": latency_ms(model, agents, device),
        **provenance(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--precision", default="32-true", choices=("32-true", "bf16-mixed"))
    parser.add_argument("--agents", type=int, default=150)
    parser.add_argument("--minutes", type=float, default=3.0, help="synthetic recorded minutes")
    parser.add_argument("--work", type=Path, help="working folder (default: a temporary one)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/gpu-check.json"))
    args = parser.parse_args()
    from ded.io import write_result_json

    with tempfile.TemporaryDirectory() as temporary:
        result = run(args.steps, args.precision, args.agents, args.minutes, args.work or Path(temporary))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_result_json(result, args.out)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
