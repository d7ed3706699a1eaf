"""`ded bench`: the paper's tables I, II and III from one command, on one cache, budget and seed.

Every model of table I (and the three ablation variants of table III) is trained from scratch with
the same wall-clock budget and seed on the train partition of one cache, early-stopped on its val
partition, and evaluated on the same test targets (one anchor stride for all). Table II counts the
parameters and FLOPs of one 100-agent scene (every sampling step included) and times it on one CPU
thread. Sampling-heavy models are scored with DDIM at their configured ``S``; DDPM with all ``T``
steps is run on a stated subsample of the test anchors, beside DDIM on the same subsample, so the
cost of full sampling is on record too.

Resumable: each finished entry is kept as ``OUT/results/ENTRY.json`` under a key of everything it
depends on (the cache, the model's resolved config with the budget, the seed, the test stride, the
evaluation settings, ``--quick``); a re-run with the same key skips it, a changed one redoes it. A
training run that was interrupted is started again from scratch, so every model gets the same
budget in one piece. Every row can be scored again by anyone: each entry's test predictions (the
format of ``ded evaluate --export``) go to ``OUT/predictions/ENTRY.parquet`` and each trained entry's
checkpoint, the one it was scored with, to ``OUT/checkpoints/ENTRY.pt``; a kept entry missing either
is run again (its training kept when its run folder is). The tables are written to
``OUT/tables.md`` and, between the markers ``<!-- bench:NAME:begin -->`` and
``<!-- bench:NAME:end -->``, into the results file.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any

import torch

from ded.bench.entries import ENTRIES, ENTRY_NAMES, SAMPLING_MODELS, BenchSettings, Entry
from ded.bench.tables import render_tables, write_section
from ded.config import to_dict
from ded.data.cache import TrajectoryCache
from ded.data.synthetic import synthetic_scene
from ded.errors import DedError
from ded.evaluation.baselines import build_untrained
from ded.evaluation.complexity import complexity_report
from ded.evaluation.evaluate import evaluate
from ded.evaluation.flops import count_flops
from ded.io import atomic_path
from ded.models.checkpoint import load_model
from ded.provenance import provenance
from ded.training.train import RunPlan, plan_run, train

BENCH_VERSION = 1
# --quick: the whole pipeline on a tiny budget (CI); numbers from it are not results
QUICK_OVERRIDES = ("train.max_epochs=1", "train.max_train_scenes=12", "train.val_max_scenes=6")


def _digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def _write_json(path: Path, payload: dict) -> None:
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(payload, indent=2, default=str) + "\n")


def predictions_path(settings: BenchSettings, name: str) -> Path:
    """Where entry ``name``'s test predictions go, in the export format of ``ded evaluate --export``."""
    return settings.out / "predictions" / f"{name}.parquet"


def checkpoint_path(settings: BenchSettings, name: str) -> Path:
    """Where trained entry ``name``'s checkpoint goes (a copy of its run's ``best.pt``)."""
    return settings.out / "checkpoints" / f"{name}.pt"


def entry_files(entry: Entry, settings: BenchSettings) -> list[Path]:
    """The files a finished entry leaves beside its result: its predictions and, if it learns, its checkpoint."""
    files = [predictions_path(settings, entry.name)]
    if entry.arch is not None:
        files.append(checkpoint_path(settings, entry.name))
    return files


def plan_for(entry: Entry, settings: BenchSettings) -> RunPlan:
    """The training run of a trainable entry: its preset under the data's train block, its overrides,
    the bench's seed and budget (and the quick overrides), through `ded train`'s own path."""
    overrides = [*entry.overrides, f"train.seed={settings.seed}"]
    if settings.quick:
        overrides += QUICK_OVERRIDES
    else:
        overrides += [f"train.max_minutes={settings.minutes_per_model:g}"]
    return plan_run(settings.data, settings.out / "runs" / entry.name, model=entry.arch, preset=entry.preset,
                    overrides=overrides)


def entry_key(entry: Entry, settings: BenchSettings, cache_key: str) -> tuple[str, dict]:
    """The key of everything an entry's result depends on, and what went into it."""

    payload = {
        "bench_version": BENCH_VERSION,
        "entry": entry.name,
        "arch": entry.arch,
        "config": to_dict(plan_for(entry, settings).config) if entry.arch else None,
        "cache_key": cache_key,
        "seed": settings.seed,
        "test_stride": settings.test_stride,
        "ddpm_stride": settings.ddpm_stride if entry.arch in SAMPLING_MODELS else None,
        "bootstrap": settings.bootstrap,
        "batch_size": settings.batch_size,
        "latency": (settings.latency_agents, settings.latency_repeats) if entry.arch else None,
        "quick": settings.quick,
    }
    return _digest(payload), payload


def _train_entry(entry: Entry, settings: BenchSettings, key: str, log) -> tuple[Path, dict]:
    """Train ``entry`` from scratch (or reuse a finished run of the same key); returns its best.pt and summary."""

    run = settings.out / "runs" / entry.name
    marker = run / "bench-key.txt"
    summary_path = run / "train-summary.json"
    finished = marker.is_file() and marker.read_text().strip() == key
    if finished and summary_path.is_file() and (run / "best.pt").is_file():
        # no "training" in this line: the log says "training" only when a model is trained
        log(f"  {entry.name}: its run with this key finished earlier, kept ({run})")
        return run / "best.pt", json.loads(summary_path.read_text())
    if run.exists():  # another key or an interrupted run: start again from scratch
        shutil.rmtree(run)
    budget = "quick: 1 epoch" if settings.quick else f"{settings.minutes_per_model:g} min"
    log(f"  training {entry.name} ({budget}, seed {settings.seed}) ...")
    summary = train(plan_for(entry, settings), progress=False)
    marker.write_text(key + "\n")
    return run / "best.pt", summary


def _sampling_comparison(model, cache, settings: BenchSettings) -> list[dict]:
    """DDIM at the model's S and DDPM with all T steps, on the test anchors of stride ``ddpm_stride``."""

    configured = model.config.diffusion
    rows = []
    for sampler in ("ddim", "ddpm"):
        with model.sampling(sampler=sampler) as described:
            result = evaluate(model, cache, "test", stride=settings.ddpm_stride, batch_size=settings.batch_size,
                              n_boot=settings.bootstrap, seed=settings.seed, sampler=described)
        steps = configured.sample_steps if sampler == "ddim" else configured.diffusion_steps
        rows.append({"sampler": sampler, "steps": steps, "M": configured.num_samples,
                     "anchor_stride": settings.ddpm_stride, "n_targets": result["n_targets"],
                     "n_vehicles": result["n_vehicles"], "rmse_m": result["rmse_m"],
                     "rmse_ci95_m": result["rmse_ci95_m"], "ade_m": result["ade_m"],
                     "elapsed_s": result["elapsed_s"]})
    return rows


def _complexity(model, settings: BenchSettings) -> dict:

    batch = synthetic_scene(settings.latency_agents, seed=settings.seed)
    report = complexity_report(model, seed=settings.seed, threads=1, repeats=settings.latency_repeats,
                               warmup=1 if settings.quick else 3, batch=batch)
    if model.name in SAMPLING_MODELS:  # the cost of full sampling too
        with model.sampling(sampler="ddpm"):
            report["flops_per_scene_ddpm"] = count_flops(model, batch, seed=settings.seed).total / batch.num_scenes
        report["ddpm_steps"] = model.config.diffusion.diffusion_steps
    return report


def run_entry(entry: Entry, settings: BenchSettings, cache, log) -> dict:
    """Train (where it learns), evaluate, time: one finished entry's record."""

    key, inputs = entry_key(entry, settings, cache.meta["key"])
    started = time.perf_counter()
    record: dict[str, Any] = {"entry": entry.name, "label": entry.label, "table": entry.table, "key": key,
                              "inputs": inputs, **provenance()}
    if entry.arch is None:
        model, checkpoint = build_untrained(entry.name, cache), None
    else:
        best, summary = _train_entry(entry, settings, key, log)
        checkpoint = checkpoint_path(settings, entry.name)
        with atomic_path(checkpoint) as temporary:  # the published copy is the one scored below
            shutil.copyfile(best, temporary)
        model, _ = load_model(checkpoint)
        record["train"] = {k: summary.get(k) for k in (
            "epochs_run", "train_seconds", "best_val_rmse_5s_m", "stopped_early", "train_scenes", "val_scenes",
            "parameters", "cv_val_rmse_m")}
    sampler = model.sampler_description()
    record["most_likely"] = model.most_likely
    log(f"  evaluating {entry.name} on test (anchor stride {settings.test_stride}) ...")
    torch.manual_seed(settings.seed)
    result = evaluate(model, cache, "test", stride=settings.test_stride, batch_size=settings.batch_size,
                      n_boot=settings.bootstrap, seed=settings.seed, checkpoint=str(checkpoint) if checkpoint else None,
                      sampler=sampler, export=predictions_path(settings, entry.name))
    record["result"] = result
    if entry.arch in SAMPLING_MODELS and entry.table == "I":  # the variants' samplers are DED's
        log(f"  {entry.name}: DDIM vs DDPM (all steps) on test anchor stride {settings.ddpm_stride} ...")
        record["sampling"] = _sampling_comparison(model, cache, settings)
    if entry.arch is not None and entry.table == "I":
        log(f"  {entry.name}: parameters, FLOPs and latency of a {settings.latency_agents}-agent scene ...")
        record["complexity"] = _complexity(model, settings)
    record["bench_seconds"] = round(time.perf_counter() - started, 1)
    return record


def _result_path(settings: BenchSettings, name: str) -> Path:
    return settings.out / "results" / f"{name}.json"


def _kept_record(entry: Entry, settings: BenchSettings, cache_key: str) -> dict | None:
    """The kept result of ``entry`` if it was finished with exactly these inputs, else None."""
    path = _result_path(settings, entry.name)
    if not path.is_file():
        return None
    try:
        kept = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return kept if kept.get("key") == entry_key(entry, settings, cache_key)[0] else None


def finished_record(entry: Entry, settings: BenchSettings, cache_key: str) -> dict | None:
    """The kept result of ``entry`` if it was finished with exactly these inputs and its predictions
    (and checkpoint) are still beside it, else None: a row nobody can score again is not finished."""
    kept = _kept_record(entry, settings, cache_key)
    return kept if kept is not None and all(path.is_file() for path in entry_files(entry, settings)) else None


def run_bench(settings: BenchSettings, log=print) -> dict[str, dict]:
    """Run (or resume) every selected entry; write the tables; returns the records by entry name."""

    unknown = [name for name in settings.models if name not in ENTRY_NAMES]
    if unknown:
        raise DedError(f"unknown bench model(s) {', '.join(unknown)}; expected some of {', '.join(ENTRY_NAMES)}.")
    if not settings.name or any(c in settings.name for c in " /\\<>"):
        raise DedError(f"--name {settings.name!r}: expected a short name without spaces, slashes or brackets.")
    cache = TrajectoryCache.open(settings.data)
    records: dict[str, dict] = {}
    for entry in (e for e in ENTRIES if e.name in settings.models):
        kept = finished_record(entry, settings, cache.meta["key"])
        if kept is not None:
            log(f"[{entry.name}] finished earlier with the same data, config, budget and seed: kept")
            records[entry.name] = kept
            continue
        if _kept_record(entry, settings, cache.meta["key"]) is not None:
            lost = ", ".join(str(path.relative_to(settings.out)) for path in entry_files(entry, settings)
                             if not path.is_file())
            log(f"[{entry.name}] finished earlier, but without {lost}: run again")
        else:
            log(f"[{entry.name}] {entry.label}")
        # what an earlier key (or an interrupted sitting) left goes first, so that a result is never
        # kept beside predictions or a checkpoint of another run
        for path in (_result_path(settings, entry.name), *entry_files(entry, settings)):
            path.unlink(missing_ok=True)
        record = run_entry(entry, settings, cache, log)
        _write_json(_result_path(settings, entry.name), record)
        rmse = record["result"]["rmse_m"]
        log(f"  RMSE {' / '.join(f'{v:.2f}' for v in rmse)} m ({record['bench_seconds']:.0f} s)")
        records[entry.name] = record
    # the tables hold every entry finished with these settings, run now or in an earlier sitting
    records = {e.name: records.get(e.name) or finished_record(e, settings, cache.meta["key"]) for e in ENTRIES}
    records = {name: record for name, record in records.items() if record is not None}
    text = render_tables(records, settings, cache.meta)
    with atomic_path(settings.out / "tables.md") as temporary:
        temporary.write_text(text)
    if settings.results is not None:
        write_section(settings.results, settings.name, text)
    return records


