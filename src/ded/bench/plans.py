"""What each bench job trains and the key of its result: the jobs (an entry with one seed), their
training runs resolved once (``plan_job``), and the key computed from those resolved runs.

The key holds everything an entry's result depends on (the bench version, the cache, the model's
resolved config with the budget, the seed, the pretraining, the test stride, the evaluation settings,
``--quick``): a kept result of the same key is reused, a changed key redoes the entry.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from typing import Any

from ded.bench.entries import ENTRIES, SAMPLING_MODELS, BenchSettings, Entry
from ded.config import to_dict
from ded.models.registry import architecture
from ded.training.plan import RunPlan, plan_run

BENCH_VERSION = 2  # 2: step budgets, targets-only validation, DED's step regime (no row of version 1 is reused)
# settings added to a model config after rows were keyed without them: at this value (the behaviour before
# they existed) they are left out of the key, so that those rows stay finished
KEYED_ONLY_OFF_DEFAULT = {("model", "base"): "none", ("model", "joint", "resolve_overlaps"): False,
                          ("model", "joint", "overlap_weight"): 0.0,
                          ("model", "joint", "resolve_modes"): "most-likely",
                          ("model", "leader_features"): False, ("model", "scene_rounds"): 0}


@dataclass(frozen=True)
class Job:
    """One entry trained and scored with one seed; ``name`` is the entry's, with ``-seedS`` for an extra seed."""

    entry: Entry
    seed: int
    name: str


@dataclass(frozen=True)
class PlannedJob:
    """A job with its training runs resolved once, and the key of its result computed from them."""

    job: Job
    run: RunPlan | None  # the entry's training run (None: an untrained baseline; a derived entry's is never run)
    pretrain: RunPlan | None  # its pretraining on the simulated cache, when the bench pretrains it
    key: str  # the digest of ``inputs``
    inputs: dict  # what the key was computed from
    pretrain_key: str | None = None  # the pretraining's own key (the digest of ``inputs["pretrain"]`` and the seed)


def jobs_for(settings: BenchSettings) -> list[Job]:
    """Every selected entry with the bench's seed, then the seed models with each extra seed."""
    selected = [e for e in ENTRIES if e.name in settings.models]
    jobs = [Job(e, settings.seed, e.name) for e in selected]
    for seed in settings.extra_seeds:
        jobs += [Job(e, seed, f"{e.name}-seed{seed}") for e in selected if e.name in settings.seed_models]
    return jobs


def pretrains(entry: Entry, settings: BenchSettings) -> bool:
    """Whether ``entry`` is pretrained on the simulated cache first: a model learned by optimiser steps,
    when the bench pretrains. A fitted model (``gbt``: trees have no weights to fine-tune) is fitted on
    the bench's own data only."""
    return (settings.pretrain_data is not None and entry.arch is not None
            and not architecture(entry.arch).model.fitted)


def plan_job(job: Job, settings: BenchSettings, cache_key: str, pretrain_key: str | None = None) -> PlannedJob:
    """Resolve ``job``'s training runs through `ded train`'s own path and key its result by them.

    The run: the entry's preset under the data's train block, its overrides, and the bench's typed
    budget and seed (``BenchSettings.train_budget``); a pretrained entry's run starts from the weights
    its pretraining will leave (``init_from``, loaded once they exist). The pretraining: the same on
    the simulated cache (its train block by that data) with the pretraining's steps.
    """
    entry = job.entry
    run = pretrain = None
    if entry.arch is not None:
        run = plan_run(settings.data, settings.out / "runs" / job.name, model=entry.arch, preset=entry.preset,
                       overrides=list(entry.overrides),
                       budget=settings.train_budget(job.seed, settings.steps_per_model))
    if pretrains(entry, settings):
        pretrain = plan_run(settings.pretrain_data, (settings.pretrain_out or settings.out / "pretrain") / job.name,
                            model=entry.arch,
                            preset=entry.preset, overrides=list(entry.overrides),
                            budget=settings.train_budget(job.seed, settings.pretrain_steps))
        run = replace(run, init_from=pretrain.out / "best.pt")
    inputs = {
        "bench_version": BENCH_VERSION,
        "entry": entry.name,
        "arch": entry.arch,
        "derived_from": entry.derived_from,
        "config": _keyed(to_dict(run.config)) if run is not None else None,
        "pretrain": {"cache_key": pretrain_key, "steps": settings.pretrain_steps, "config": _keyed(to_dict(pretrain.config))}
        if pretrain is not None else None,
        "cache_key": cache_key,
        "seed": job.seed,
        "test_stride": settings.test_stride,
        "ddpm_stride": settings.ddpm_stride if entry.arch in SAMPLING_MODELS else None,
        "bootstrap": settings.bootstrap,
        "batch_size": settings.batch_size,
        "latency": (settings.latency_agents, settings.latency_repeats) if run is not None else None,
        "quick": settings.quick,
    }
    # the pretraining's run is kept by its own inputs, so that the folds of a cross-fitted bench (whose
    # entry keys differ by the fold's cache) pretrain once and fine-tune K times from the same weights
    pretrain_run_key = (_digest({"bench_version": BENCH_VERSION, "entry": entry.name, "seed": job.seed,
                                 "quick": settings.quick, **inputs["pretrain"]})
                        if pretrain is not None else None)
    return PlannedJob(job, run, pretrain, _digest(inputs), inputs, pretrain_run_key)


def _keyed(config: dict) -> dict:
    """A run's config as its key reads it: the ``KEYED_ONLY_OFF_DEFAULT`` settings dropped where they hold
    the value they stand for when absent."""
    config = json.loads(json.dumps(config, default=str))  # a deep copy: the settings may be nested blocks
    for (*blocks, name), default in KEYED_ONLY_OFF_DEFAULT.items():
        values = config
        for block in blocks:
            values = values.get(block) if isinstance(values, dict) else None
        if isinstance(values, dict) and name in values and values[name] == default:
            del values[name]
    return config


def _digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()
