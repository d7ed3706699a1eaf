"""The shipped DED's scene latency on one CPU thread: onnxruntime against PyTorch, on synthetic scenes.

Usage:
  python benchmarks/onnx_latency.py [--agents 100 150] [--repeats 30] [--samples M --steps S]
      [--out benchmarks/out/onnx-latency.json]

The scene is ``ded.data.synthetic.synthetic_scene(N, seed=0)`` (as in ded_cost.py), every agent
predicted; the ONNX file is ``ded export-model``'s (``export_onnx``) of the shipped model; the noise
is the keyed x_T of seed 0 for both. Median of ``--repeats`` passes after 3 warm-up passes.
``--samples`` and ``--steps`` override the shipped model's sampler (M, S) for both runtimes.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from ded.data.synthetic import synthetic_scene
from ded.deploy.onnx_export import SceneGraph, export_onnx, scene_inputs
from ded.io import write_result_json
from ded.models.checkpoint import load_model
from ded.models.diffusion import SamplerChange
from ded.models.noise import KeyedNoise, batch_keys
from ded.models.shipped import shipped_checkpoint
from ded.provenance import provenance
from ded.timing import summary_ms, time_repeated


def timed(function, repeats: int) -> float:
    """Median ms of ``function()`` over ``repeats`` calls after 3 untimed ones."""
    return summary_ms(time_repeated(function, repeats, warmup=3))["median_ms"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, nargs="+", default=[100, 150])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--samples", type=int, help="ED samples per agent M (default: the shipped model's)")
    parser.add_argument("--steps", type=int, help="DDIM steps S (default: the shipped model's)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/onnx-latency.json"))
    args = parser.parse_args()
    import numpy as np
    import onnxruntime as ort

    torch.set_num_threads(1)
    model, _ = load_model(shipped_checkpoint(), SamplerChange(num_samples=args.samples, sample_steps=args.steps))
    graph = SceneGraph(model)
    rows = []
    with tempfile.TemporaryDirectory() as work:
        path = export_onnx(model, Path(work) / "ded.onnx")
        options = ort.SessionOptions()
        options.intra_op_num_threads, options.inter_op_num_threads = 1, 1
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        for n in args.agents:
            batch = synthetic_scene(n, seed=0)
            noise = KeyedNoise(batch_keys(batch, 0)[0][batch.agent_valid[0]]).normal(
                (model.config.diffusion.num_samples, 2), 0)
            feed, _ = scene_inputs(batch, 0, noise, 0)
            inputs = [torch.from_numpy(feed[k]) for k in ("history", "history_valid", "position", "noise")]

            def run_torch(inputs=inputs):
                with torch.inference_mode():
                    return graph(*inputs)

            def run_onnx(feed=feed):
                return session.run(None, feed)

            difference = float(np.abs(run_onnx()[0] - run_torch()[0].numpy()).max())
            rows.append({"agents": n, "onnxruntime_ms": round(timed(run_onnx, args.repeats), 2),
                         "pytorch_ms": round(timed(run_torch, args.repeats), 2), "max_abs_difference_m": difference})
            print(rows[-1])
    write_result_json({"threads": 1, "sampler": model.sampler_description(), "rows": rows, **provenance()}, args.out)


if __name__ == "__main__":
    main()
