"""`ded bench`: the paper's tables I, II and III from one command, on one cache, budget and seed.

Every model of table I (and the three ablation variants of table III) is trained from scratch with
the same number of optimiser steps, batch size and seed on the train partition of one cache
(validated on the scored val targets, the best checkpoint past every warm-up kept), and evaluated on
the same test targets (one anchor stride for all). ``DED (calibration tuned on val)`` re-uses DED's
model with its calibration chosen on val. With ``pretrain_data`` every learned model is first
trained on that simulated cache for ``pretrain_steps``, then fine-tuned from those weights. The
``seed_models`` are run again with each of ``extra_seeds`` (each seed reported). Table II counts the
parameters and FLOPs of one 100-agent scene (every sampling step included) and times it on one CPU
thread. Sampling-heavy models are scored with DDIM at their configured ``S``; DDPM with all ``T``
steps is run on a stated subsample of the test anchors, beside DDIM on the same subsample.

Resumable: each finished entry is kept as ``OUT/results/ENTRY.json`` under a key of everything it
depends on (``ded.bench.plans``, computed from the job's runs as they will train: the bench version, the cache, the model's resolved config with the budget, the seed, the
pretraining, the test stride, the evaluation settings, ``--quick``); a re-run with the same key skips
it, a changed one redoes it. A training run that was interrupted is started again from scratch, so
every model gets its budget in one piece. Every row can be scored again by anyone: each entry's test
predictions (the format of ``ded evaluate --export``) go to ``OUT/predictions/ENTRY.parquet`` and each
trained entry's checkpoint, the one it was scored with, to ``OUT/checkpoints/ENTRY.pt``; a kept entry
missing either is run again (its training kept when its run folder is). The tables are written to
``OUT/tables.md`` and, between the markers ``<!-- bench:NAME:begin -->`` and
``<!-- bench:NAME:end -->``, into the results file.
"""

from __future__ import annotations

import functools
import json
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from ded.bench.entries import ENTRY_NAMES, SAMPLING_MODELS, BenchSettings, entry_named
from ded.bench.extras import complexity, sampling_comparison, tuned_calibration
from ded.bench.floor import check_floor_data, read_floor
from ded.bench.plans import Job, PlannedJob, jobs_for, plan_job
from ded.bench.tables import render_tables, write_section
from ded.data.cache import TrajectoryCache
from ded.data.seeds import EVALUATION_SEED_START, is_evaluation_seed, parse_simulated_name
from ded.errors import DedError
from ded.evaluation.evaluate import evaluate
from ded.evaluation.score import score_predictions
from ded.evaluation.untrained import build_untrained
from ded.io import atomic_path, write_result_json
from ded.models.checkpoint import load_model, save_checkpoint
from ded.models.ded.config import CalibrationConfig
from ded.provenance import provenance
from ded.training.plan import RunPlan, load_init_weights
from ded.training.train import train


def predictions_path(settings: BenchSettings, name: str) -> Path:
    """Where entry ``name``'s test predictions go, in the export format of ``ded evaluate --export``."""
    return settings.out / "predictions" / f"{name}.parquet"


def checkpoint_path(settings: BenchSettings, name: str) -> Path:
    """Where trained entry ``name``'s checkpoint goes (a copy of its run's ``best.pt``)."""
    return settings.out / "checkpoints" / f"{name}.pt"


def entry_files(job: Job, settings: BenchSettings) -> list[Path]:
    """The files a finished entry leaves beside its result: its predictions and, if it learns, its checkpoint."""
    files = [predictions_path(settings, job.name)]
    if job.entry.arch is not None:
        files.append(checkpoint_path(settings, job.name))
    return files


def _train_once(plan: RunPlan, key: str, label: str, log) -> tuple[Path, dict]:
    """Run ``plan`` (or keep a finished run of the same key); returns its best.pt and summary."""
    run = plan.out
    marker = run / "bench-key.txt"
    summary_path = run / "train-summary.json"
    finished = marker.is_file() and marker.read_text().strip() == key
    if finished and summary_path.is_file() and (run / "best.pt").is_file():
        # no "training" in this line: the log says "training" only when a model is trained
        log(f"  {label}: its run with this key finished earlier, kept ({run})")
        return run / "best.pt", json.loads(summary_path.read_text())
    if run.exists():  # another key or an interrupted run: start again from scratch
        shutil.rmtree(run)
    cfg = plan.config.train
    log(f"  training {label} ({cfg.max_steps} steps of {cfg.batch_size} scenes, seed {cfg.seed}) ...")
    summary = train(plan, progress=False)
    marker.write_text(key + "\n")
    return run / "best.pt", summary


def _train_entry(planned: PlannedJob, log) -> tuple[Path, dict, dict | None]:
    """Train the job's run (its pretraining first when the bench pretrains it, then from those weights);
    returns best.pt, its summary and the pretraining's summary."""
    run, pretrained = planned.run, None
    if planned.pretrain is not None:
        _, pretrained = _train_once(planned.pretrain, planned.pretrain_key, f"{planned.job.name} (pretraining on "
                                    f"{planned.pretrain.data.name})", log)
        run = load_init_weights(run)
    best, summary = _train_once(run, planned.key, planned.job.name, log)
    return best, summary, pretrained


def run_entry(planned: PlannedJob, settings: BenchSettings, cache, log, parent: dict | None = None,
              parent_folder: Path | None = None) -> dict:
    """Train (where it learns), evaluate, time: one finished entry's record. ``parent``: the record of
    the entry a derived entry re-uses, finished in ``parent_folder`` (default: this bench's own)."""
    job, entry = planned.job, planned.job.entry
    started = time.perf_counter()
    record: dict[str, Any] = {"entry": entry.name, "job": job.name, "seed": job.seed, "label": entry.label,
                              "table": entry.table, "key": planned.key, "inputs": planned.inputs, **provenance()}
    checkpoint = checkpoint_path(settings, job.name) if entry.arch is not None else None
    if entry.arch is None:
        model = build_untrained(entry.name, cache)
    elif entry.derived_from is not None and entry.resolve_overlaps:  # the parent's model, its overlaps resolved
        source = checkpoint_path(replace(settings, out=parent_folder or settings.out), parent["job"])
        model, payload = load_model(source, resolve_overlaps=True)
        payload["config"]["model"]["joint"] = {**payload["config"]["model"].get("joint", {}), "resolve_overlaps": True}
        payload["train"] = {**payload.get("train", {}), "derived_from": str(source)}
        save_checkpoint(checkpoint, payload["architecture"], model, payload["config"], {"train": payload["train"]})
        record["train"] = parent.get("train")
    elif entry.derived_from is not None:
        source = checkpoint_path(replace(settings, out=parent_folder or settings.out), parent["job"])
        base, _ = load_model(source)
        tuning = tuned_calibration(base, cache, settings, job.seed, log)
        best = tuning["best"]
        calibration = CalibrationConfig(temperature=best["temperature"], logit_weight=best["logit_weight"])
        model, payload = load_model(source, calibration=calibration)
        payload["config"]["model"]["calibration"] = {"temperature": best["temperature"],
                                                     "logit_weight": best["logit_weight"]}
        payload["train"] = {**payload.get("train", {}), "calibration_tuning": tuning, "derived_from": str(source)}
        save_checkpoint(checkpoint, payload["architecture"], model, payload["config"], {"train": payload["train"]})
        record["train"] = parent.get("train")
        record["calibration_tuning"] = tuning
    else:
        best_path, summary, pretrained = _train_entry(planned, log)
        with atomic_path(checkpoint) as temporary:  # the published copy is the one scored below
            shutil.copyfile(best_path, temporary)
        model, _ = load_model(checkpoint)
        record["train"] = _train_record(summary)
        if pretrained is not None:
            record["pretrain"] = _train_record(pretrained)
    record["most_likely"] = model.most_likely
    log(f"  evaluating {job.name} on test (anchor stride {settings.test_stride}) ...")
    torch.manual_seed(job.seed)
    result = evaluate(model, cache, "test", stride=settings.test_stride, batch_size=settings.batch_size,
                      n_boot=settings.bootstrap, seed=job.seed, checkpoint=str(checkpoint) if checkpoint else None,
                      export=predictions_path(settings, job.name), command="bench")
    record["result"] = result
    main = job.seed == settings.seed and entry.derived_from is None
    if entry.arch in SAMPLING_MODELS and entry.table == "I" and main:  # the variants' samplers are DED's
        log(f"  {job.name}: DDIM vs DDPM (all steps) on test anchor stride {settings.ddpm_stride} ...")
        record["sampling"] = sampling_comparison(model, cache, settings)
    if entry.arch is not None and entry.table == "I" and main:
        log(f"  {job.name}: parameters, FLOPs and latency of a {settings.latency_agents}-agent scene ...")
        record["complexity"] = complexity(model, settings)
    record["bench_seconds"] = round(time.perf_counter() - started, 1)
    return record


def _train_record(summary: dict) -> dict:
    record = {k: summary.get(k) for k in (
        "epochs_run", "optimiser_steps", "trained_steps", "train_seconds", "val_seconds", "best_val_rmse_5s_m",
        "stopped_early", "train_scenes", "val_scenes", "parameters", "cv_val_rmse_m", "hit_time_cap")}
    config = summary.get("config", {}).get("train", {})
    record["batch_size"] = config.get("batch_size")
    steps, batch = summary.get("optimiser_steps") or 0, config.get("batch_size") or 0
    record["scenes_seen"] = steps * batch
    busy = (summary.get("train_seconds") or 0) - (summary.get("val_seconds") or 0)
    record["train_scenes_per_s"] = round(steps * batch / busy, 2) if busy > 0 else None
    return record


def _pretrain_key(settings: BenchSettings) -> str | None:
    """The pretraining cache's key; a cache holding a recording simulated with a seed kept for
    evaluation is refused (``ded.data.seeds``: the demo and the tests' unseen traffic use those)."""
    if settings.pretrain_data is None:
        return None
    cache = TrajectoryCache.open(settings.pretrain_data)
    reserved = [name for name in cache.recording_names
                if (made := parse_simulated_name(name)) is not None and is_evaluation_seed(made.seed)]
    if reserved:
        raise DedError(f"{settings.pretrain_data}: {', '.join(reserved)} simulated with a seed kept for evaluation "
                       f"(seeds from {EVALUATION_SEED_START} up); pretrain on lower seeds.")
    return cache.meta["key"]


def _result_path(settings: BenchSettings, name: str) -> Path:
    return settings.out / "results" / f"{name}.json"


def _kept_record(job: Job, settings: BenchSettings, key: str) -> dict | None:
    """The kept result of ``job`` if it was finished with exactly these inputs (its ``key``), else None."""
    path = _result_path(settings, job.name)
    if not path.is_file():
        return None
    try:
        kept = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return kept if kept.get("key") == key else None


def finished_record(job: Job, settings: BenchSettings, key: str) -> dict | None:
    """The kept result of ``job`` if it was finished with exactly these inputs (its ``key``) and its
    predictions (and checkpoint) are still beside it, else None: a row nobody can score again is not finished."""
    kept = _kept_record(job, settings, key)
    return kept if kept is not None and all(path.is_file() for path in entry_files(job, settings)) else None


def _finished_in(folders, job: Job, settings: BenchSettings, key: str) -> tuple[dict, Path] | None:
    """The finished record of ``job`` with this key in the first of ``folders`` (output folders of this
    bench) that has one, and that folder."""
    for folder in folders:
        if (kept := finished_record(job, replace(settings, out=folder), key)) is not None:
            return kept, folder
    return None


def run_bench(settings: BenchSettings, log=print) -> dict[str, dict]:
    """Run (or resume) every selected entry; write the tables; returns the records by job name."""

    unknown = [name for name in (*settings.models, *settings.seed_models) if name not in ENTRY_NAMES]
    if unknown:
        raise DedError(f"unknown bench model(s) {', '.join(unknown)}; expected some of {', '.join(ENTRY_NAMES)}.")
    if not settings.name or any(c in settings.name for c in " /\\<>"):
        raise DedError(f"--name {settings.name!r}: expected a short name without spaces, slashes or brackets.")
    cache = TrajectoryCache.open(settings.data)
    pretrain_key = _pretrain_key(settings)  # opened once, and a clear error now, not after the first model
    if settings.floor is not None:  # likewise: a floor of another scenario, or no floor report, fails now
        check_floor_data(read_floor(settings.floor), cache.meta["files"])
    # each job's runs resolved once, on first use, and its key computed from them
    planned = functools.cache(lambda job: plan_job(job, settings, cache.meta["key"], pretrain_key))
    records: dict[str, dict] = {}
    merged_from: dict[str, Path] = {}  # the entries asked for here whose row is a --merge folder's
    for job in jobs_for(settings):
        entry, key = job.entry, planned(job).key
        parent, parent_folder = None, settings.out
        if entry.derived_from is not None:
            parent_name = entry.derived_from if job.seed == settings.seed else f"{entry.derived_from}-seed{job.seed}"
            parent_job = Job(entry_named(entry.derived_from), job.seed, parent_name)
            parent = records.get(parent_name) or finished_record(parent_job, settings, planned(parent_job).key)
            parent_folder = merged_from.get(parent_name, settings.out)  # a --merge folder's row: its checkpoint is there
            if parent is None:
                log(f"[{job.name}] skipped: it re-uses {parent_name}, which is not in this run")
                continue
        kept = finished_record(job, settings, key)
        if kept is not None and (parent is None or kept.get("train") == parent.get("train")):
            log(f"[{job.name}] finished earlier with the same data, config, budget and seed: kept")
            records[job.name] = kept
            continue
        there = _finished_in(settings.merge, job, settings, key)
        if there is not None and (parent is None or there[0].get("train") == parent.get("train")):
            # an entry asked for here but finished in a --merge folder is that folder's row: never trained twice
            # (a derived one only where it re-used the same parent run)
            records[job.name], merged_from[job.name] = there
            log(f"[{job.name}] finished in the --merge folder {merged_from[job.name]} with the same key: taken from there")
            continue
        if _kept_record(job, settings, key) is not None:
            lost = ", ".join(str(path.relative_to(settings.out)) for path in entry_files(job, settings)
                             if not path.is_file())
            log(f"[{job.name}] finished earlier, but without {lost or 'its parent run'}: run again")
        else:
            log(f"[{job.name}] {entry.label}" + (f" (seed {job.seed})" if job.seed != settings.seed else ""))
        # what an earlier key (or an interrupted sitting) left goes first, so that a result is never
        # kept beside predictions or a checkpoint of another run
        for path in (_result_path(settings, job.name), *entry_files(job, settings)):
            path.unlink(missing_ok=True)
        record = run_entry(planned(job), settings, cache, log, parent, parent_folder)
        write_result_json(record, _result_path(settings, job.name))
        rmse = record["result"]["rmse_m"]
        log(f"  RMSE {' / '.join(f'{v:.2f}' for v in rmse)} m ({record['bench_seconds']:.0f} s)")
        records[job.name] = record
    # the tables hold every entry finished with these settings, run now or in an earlier sitting, here
    # or in a --merge folder (the same keys: the same data, config, budget and seed)
    folders = {name: merged_from.get(name, settings.out) for name in records}
    for job in jobs_for(_all_models(settings)):
        if job.name not in records and (found := _finished_in((settings.out, *settings.merge), job, settings,
                                                              planned(job).key)) is not None:
            records[job.name], folders[job.name] = found
    order = [job.name for job in jobs_for(_all_models(settings))]
    records = {name: records[name] for name in order if name in records}
    for name, record in records.items():
        if "per_vehicle" not in record["result"]:
            there = replace(settings, out=folders[name])
            record["result"]["per_vehicle"] = rescored_per_vehicle(record, predictions_path(there, name), settings,
                                                                   cache, log)
            if folders[name] == settings.out:  # a --merge folder is read, never written
                write_result_json(record, _result_path(settings, name))
    merged = {name: folder for name, folder in folders.items() if folder != settings.out and name in records}
    write_tables(render_tables(records, settings, cache.meta, merged), settings)
    return records


def write_tables(text: str, settings: BenchSettings) -> None:
    """A run's tables: ``tables.md`` in its folder, and its section of ``settings.results`` where one is named."""
    with atomic_path(settings.out / "tables.md") as temporary:
        temporary.write_text(text)
    if settings.results is not None:
        write_section(settings.results, settings.name, text)


def rescored_per_vehicle(record: dict, predictions: Path, settings: BenchSettings, cache, log) -> dict:
    """The per-vehicle errors of a row kept from before they were recorded, from its predictions file
    (scored on the same test targets; checked against the row's own RMSE)."""
    scored = score_predictions(predictions, cache, partition="test", stride=settings.test_stride,
                               n_boot=1, seed=settings.seed, count_evaluation=False,
                               scene_every=0)  # the errors, not an interval nor the scene metrics
    drift = max(abs(a - b) for a, b in zip(scored["rmse_m"], record["result"]["rmse_m"], strict=True))
    if drift > 1e-3:
        raise DedError(f"{predictions}: scores {scored['rmse_m'][-1]:.4f} m at 5 s, but its row says "
                       f"{record['result']['rmse_m'][-1]:.4f} m: these predictions are not the row's.")
    log(f"[{record['label']}] per-vehicle errors re-scored from {predictions.name} (largest RMSE difference "
        f"{drift:.1e} m, export rounding)")
    return scored["per_vehicle"]


def _all_models(settings: BenchSettings) -> BenchSettings:
    return replace(settings, models=ENTRY_NAMES)
