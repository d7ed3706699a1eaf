"""`ded export-model --format onnx`: DED's inference pass for one scene as an ONNX graph.

The graph takes one scene of N agents (N free): ``history`` (N, 16, 2) agent-relative positions (m),
``history_valid`` (N, 16), ``position`` (N, 2) in the scene's frame (m), and ``noise`` (N, M, 2), the
diffusion's starting noise x_T (DDIM with eta = 0 draws nothing else; the M and S of the model are
fixed in the graph, its sampler unrolled). It returns ``trajectories`` (N, K, 25, 2) agent-relative
means (m), ``probs`` (N, K), ``sigma`` (N, K, 25, 2) and ``rho`` (N, K, 25), every agent predicted.
The same pass in PyTorch is ``SceneGraph(model)(...)``, which equals ``model.predict`` on that scene
with the same noise (a test); the ONNX file is checked against it with onnxruntime.

The kernel density is the one the model uses, written out for 2-D endpoints in closed form (the 2 x 2
Cholesky factor and its triangular solve), since ONNX has neither operator. The neighbour count of
GE's graph is fixed when the graph is traced (the model's ``max_neighbours``), so a scene must have
more agents than that: ``scene_inputs`` pads a smaller one with agents far off the road, outside
every neighbour window (they change nothing; their outputs are dropped). The minimum is stored in
the ONNX file's metadata as ``min_agents``.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from ded.errors import DedError
from ded.io import atomic_path
from ded.models.ded.model import DED, require_full_ded
from ded.models.diffusion.density import DENSITY_DTYPE, sample_covariance, scott_factor
from ded.timing import lap, summary_ms


class GivenNoise:
    """The sampler's noise as a given tensor: x_T only (DDIM with eta = 0 draws nothing after it)."""

    def __init__(self, x_t: Tensor) -> None:
        self.x_t = x_t

    def __len__(self) -> int:
        return self.x_t.shape[0]

    def normal(self, shape, draw: int, dtype=None, device=None) -> Tensor:
        if draw != 0:
            raise ValueError("the exported graph takes x_T only; it needs DDIM with eta = 0")
        return self.x_t.to(dtype=dtype or self.x_t.dtype)


def kde_log_prob_2d(samples: Tensor, points: Tensor, floor: Tensor, max_correlation: float) -> Tensor:
    """``GaussianKDE(samples, floor, max_correlation).log_prob(points)`` for d = 2 in closed form:
    samples (A, M, 2), points (A, P, 2) -> (A, P), computed in float64 like the model's."""
    samples, points = samples.to(DENSITY_DTYPE), points.to(DENSITY_DTYPE)
    m = samples.shape[1]
    cov = sample_covariance(samples) * scott_factor(m, 2) ** 2  # (A, 2, 2)
    sx, sy = cov[:, 0, 0].clamp(min=0).sqrt(), cov[:, 1, 1].clamp(min=0).sqrt()
    outer = sx * sy
    tiny = torch.finfo(DENSITY_DTYPE).tiny
    r = torch.where(outer > 0, cov[:, 0, 1] / outer.clamp(min=tiny), torch.zeros_like(outer))
    r = r.clamp(-max_correlation, max_correlation)
    floor = floor.to(DENSITY_DTYPE)
    sx, sy = torch.maximum(sx, floor[0]), torch.maximum(sy, floor[1])
    # the Cholesky factor of [[sx^2, r sx sy], [r sx sy, sy^2]]: [[sx, 0], [r sy, sy sqrt(1 - r^2)]]
    l22 = sy * (1 - r * r).sqrt()
    diff = points[:, :, None, :] - samples[:, None, :, :]  # (A, P, M, 2)
    w1 = diff[..., 0] / sx[:, None, None]
    w2 = (diff[..., 1] - r[:, None, None] * sy[:, None, None] * w1) / l22[:, None, None]
    log_norm = -math.log(2 * math.pi) - sx.log() - l22.log() - math.log(m)  # (A,)
    return torch.logsumexp(-0.5 * (w1 * w1 + w2 * w2), dim=-1) + log_norm[:, None]


class SceneGraph(nn.Module):
    """A full DED's inference pass over every agent of one scene, with its noise as an input."""

    def __init__(self, model: DED) -> None:
        super().__init__()
        cfg = require_full_ded(model, "ONNX export needs").config
        if cfg.base != "none":
            raise DedError(f"ONNX export takes the network alone; this model refines a fitted base ({cfg.base}), "
                           "which runs outside torch. Serve it with `ded predict` or the streaming Predictor.")
        if cfg.road_context:
            raise DedError("ONNX export takes a scene's histories and positions alone; this model (ded-ahead) also "
                           "reads the road context from lane ids, which the exported graph has no input for. "
                           "Serve it with `ded predict` or the streaming Predictor.")
        if cfg.joint.scene_wide:
            what = ("(ded-joint) reads its neighbours' decoded futures or draws" if cfg.joint.reads_neighbours else
                    "resolves the overlaps of the scene's futures (joint.resolve_overlaps)")
            raise DedError(f"ONNX export takes each agent's own pass; this model {what}, which the exported graph "
                           "has no form for. Serve it with `ded predict` or the streaming Predictor.")
        diffusion = cfg.diffusion
        if diffusion.sampler != "ddim" or diffusion.eta != 0:
            raise DedError("ONNX export unrolls DDIM with eta = 0 (its noise is x_T alone); this model samples "
                           f"with {diffusion.sampler}, eta {diffusion.eta}.")
        self.model = model.eval()

    def forward(self, history: Tensor, history_valid: Tensor, position: Tensor, noise: Tensor):
        """The model's public steps on one scene (``DED.encode_scene``, ``propose``, ``sample_endpoints``,
        ``calibrated_probs``, ``decode``), its density in closed form (``kde_log_prob_2d``)."""
        model = self.model
        agent_valid = torch.ones_like(history_valid[:, 0])[None]  # (1, N)
        inputs = model.encode_scene(history[None], history_valid[None], position[None], agent_valid,
                                    noise=GivenNoise(noise))
        endpoints, logits = model.propose(inputs)  # (N, K, 2) m, (N, K)
        samples_m = model.sample_endpoints(inputs)  # (N, M, 2) m
        floor = torch.as_tensor(model.config.diffusion.bandwidth_floor_m, dtype=DENSITY_DTYPE).expand(2)
        nll = -kde_log_prob_2d(samples_m, endpoints, floor, 0.99).to(endpoints.dtype)
        probs = model.calibrated_probs(nll, logits)
        mu, sigma, rho = model.decode(inputs, endpoints, probs)
        return mu, probs, sigma, rho


FAR_M = 1.0e5  # where padding agents stand: outside every neighbour window


def min_agents(model: DED) -> int:
    """The fewest agents the traced graph takes (its neighbour count is fixed at ``max_neighbours``)."""
    neighbours = model.config.guidance.max_neighbours
    return 2 if neighbours <= 0 else neighbours + 1


def scene_inputs(batch, scene: int, noise: Tensor, minimum: int) -> tuple[dict, int]:
    """The graph's inputs (numpy) for the valid agents of scene ``scene`` of ``batch``, padded to ``minimum``
    agents, and the number of real agents (the first rows of every output)."""
    valid = batch.agent_valid[scene]
    history, history_valid = batch.history[scene][valid], batch.history_valid[scene][valid]
    position = batch.position[scene][valid]
    n = history.shape[0]
    if n < minimum:
        extra = minimum - n
        history = torch.cat([history, torch.zeros(extra, *history.shape[1:])])
        history_valid = torch.cat([history_valid, torch.ones(extra, history_valid.shape[1], dtype=torch.bool)])
        far = torch.stack([torch.full((extra,), FAR_M), FAR_M * (1 + torch.arange(extra, dtype=torch.float32))], -1)
        position = torch.cat([position, far])
        noise = torch.cat([noise, torch.zeros(extra, *noise.shape[1:])])
    feed = {"history": history.numpy(), "history_valid": history_valid.numpy(), "position": position.numpy(),
            "noise": noise.numpy()}
    return feed, n


def export_onnx(model: DED, path: str | Path, example_agents: int = 32, opset: int = 17) -> Path:
    """Write ``SceneGraph(model)`` as ONNX (the agent axis free) and return the path."""

    path = Path(path)
    graph = SceneGraph(model)
    m = model.config.diffusion.num_samples
    example_agents = max(example_agents, min_agents(model))
    g = torch.Generator().manual_seed(0)
    example = (torch.randn(example_agents, 16, 2, generator=g).cumsum(1), torch.ones(example_agents, 16, dtype=torch.bool),
               torch.randn(example_agents, 2, generator=g) * 20, torch.randn(example_agents, m, 2, generator=g))
    names = ["history", "history_valid", "position", "noise"]
    outputs = ["trajectories", "probs", "sigma", "rho"]
    axes = {name: {0: "agents"} for name in names + outputs}
    previous = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)  # the fused kernel has no ONNX form (for a model that uses torch's)
    try:
        with atomic_path(path, keep_suffix=True) as temporary, torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the tracer's notes on Python values frozen into the graph
            torch.onnx.export(graph, example, str(temporary), input_names=names, output_names=outputs,
                              dynamic_axes=axes, opset_version=opset, dynamo=False)
            _stamp(str(temporary), {"min_agents": str(min_agents(model)), "num_samples": str(m),
                                    "sample_steps": str(model.config.diffusion.sample_steps),
                                    "num_modes": str(model.config.num_modes), "producer": "ded export-model"})
    finally:
        torch.backends.mha.set_fastpath_enabled(previous)
    return path


def _stamp(path: str, metadata: dict) -> None:
    """Add ``metadata`` to the ONNX file's metadata_props."""
    import onnx

    graph = onnx.load(path)
    for key, value in metadata.items():
        entry = graph.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(graph, path)


def onnx_metadata(path: str | Path) -> dict:
    import onnx

    return {entry.key: entry.value for entry in onnx.load(str(path)).metadata_props}


def check_onnx(model: DED, path: str | Path, batches, noise_seed: int = 0, threads: int = 1) -> dict:
    """Run the ONNX file with onnxruntime and ``SceneGraph(model)`` on every scene of ``batches`` with the
    same keyed noise; returns the largest differences (trajectories and sigma in m, probs) and the median
    latency per scene of each (ms, ``threads`` threads)."""

    import numpy as np
    import onnxruntime as ort

    from ded.models.noise import KeyedNoise, batch_keys

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    minimum = int(onnx_metadata(path).get("min_agents", min_agents(model)))
    graph = SceneGraph(model)
    m = model.config.diffusion.num_samples
    worst = {"trajectories_m": 0.0, "probs": 0.0, "sigma_m": 0.0}
    onnx_ms, torch_ms, agents = [], [], []
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for batch in batches:
            keys = batch_keys(batch, noise_seed)
            for scene in range(batch.agent_valid.shape[0]):
                noise = KeyedNoise(keys[scene][batch.agent_valid[scene]]).normal((m, 2), 0)
                feed, n = scene_inputs(batch, scene, noise, minimum)
                with lap(onnx_ms):
                    out = session.run(None, feed)
                inputs = [torch.from_numpy(feed[name]) for name in ("history", "history_valid", "position", "noise")]
                with lap(torch_ms), torch.inference_mode():
                    mu, probs, sigma, _ = graph(*inputs)
                agents.append(n)
                for key, ours, theirs in (("trajectories_m", mu, out[0]), ("probs", probs, out[1]),
                                          ("sigma_m", sigma, out[2])):
                    worst[key] = max(worst[key], float(np.abs(ours.numpy()[:n] - theirs[:n]).max()))
    finally:
        torch.set_num_threads(previous)
    return {"scenes": len(agents), "agents_median": float(np.median(agents)), "max_abs_difference": worst,
            "onnx_ms_median": summary_ms(onnx_ms)["median_ms"], "torch_ms_median": summary_ms(torch_ms)["median_ms"],
            "threads": threads}
