"""What the bench measures of a model beyond its test score: DDIM against DDPM with all steps on a
subsample (a sampling model), its size, FLOPs and latency on one scene (Table II), and DED's
calibration chosen on val (the ``ded-tuned`` row)."""

from __future__ import annotations

from ded.bench.entries import SAMPLING_MODELS, BenchSettings
from ded.data.scenes import SceneDataset
from ded.data.synthetic import synthetic_scene
from ded.evaluation.calibration_tuning import tune_calibration
from ded.evaluation.complexity import complexity_report
from ded.evaluation.evaluate import evaluate
from ded.evaluation.flops import count_flops
from ded.models.base import TrajectoryModel
from ded.models.diffusion import SamplerChange


def sampling_comparison(model: TrajectoryModel, cache, settings: BenchSettings) -> list[dict]:
    """DDIM at the model's S and DDPM with all T steps, on the test anchors of stride ``ddpm_stride``:
    a row per sampler (its steps, M, the scored targets, RMSE (m) with its interval, ADE (m), seconds)."""
    configured = model.config.diffusion
    rows = []
    for sampler in ("ddim", "ddpm"):
        with model.sampling(SamplerChange(sampler=sampler)):
            result = evaluate(model, cache, "test", stride=settings.ddpm_stride, batch_size=settings.batch_size,
                              n_boot=settings.bootstrap, seed=settings.seed, command="bench")
        steps = configured.sample_steps if sampler == "ddim" else configured.diffusion_steps
        rows.append({"sampler": sampler, "steps": steps, "M": configured.num_samples,
                     "anchor_stride": settings.ddpm_stride, "n_targets": result["n_targets"],
                     "n_vehicles": result["n_vehicles"], "rmse_m": result["rmse_m"],
                     "rmse_ci95_m": result["rmse_ci95_m"], "ade_m": result["ade_m"],
                     "elapsed_s": result["elapsed_s"]})
    return rows


def complexity(model: TrajectoryModel, settings: BenchSettings) -> dict:
    """Parameters, FLOPs and one-thread latency of one synthetic ``latency_agents``-agent scene (a
    sampling model's FLOPs with DDPM's full sampling too)."""
    batch = synthetic_scene(settings.latency_agents, seed=settings.seed)
    report = complexity_report(model, seed=settings.seed, threads=1, repeats=settings.latency_repeats,
                               warmup=settings.latency_warmup, batch=batch)
    if model.name in SAMPLING_MODELS:  # the cost of full sampling too
        with model.sampling(SamplerChange(sampler="ddpm")):
            report["flops_per_scene_ddpm"] = count_flops(model, batch, seed=settings.seed).total / batch.num_scenes
        report["ddpm_steps"] = model.config.diffusion.diffusion_steps
    return report


def tuned_calibration(model: TrajectoryModel, cache, settings: BenchSettings, seed: int, log) -> dict:
    """DED's calibration (temperature, EP-logit weight) chosen on val at anchor stride ``tune_stride``."""
    log(f"  tuning the calibration on val (anchor stride {settings.tune_stride}) ...")
    return tune_calibration(model, SceneDataset(cache, "val", stride=settings.tune_stride),
                            batch_size=settings.batch_size, seed=seed)
