"""`ded bench --folds K`: cross-fitting, so that every vehicle of the data is a test vehicle once.

The vehicles of each recording are cut into K folds in id (entry, so time) order (split rule
``foldsK-k``, ``ded.data.splits``); for each fold a cache of the same files is prepared with that fold
as its test partition (of the other vehicles the last 2/9 in id order are val, the rest train), and
the bench runs on it into ``OUT/fold-k`` (resumable, as any bench): a test vehicle is never a
training target of the models that predict it. Each entry's K test results are then pooled into one
row over all the vehicles: the per-vehicle squared errors joined (the folds' vehicles are disjoint),
the RMSE pooled, its interval bootstrapped over all vehicles, NLL and coverage weighted by targets,
and the paired verdicts made on the pooled rows (docs/verdicts.md). The pooled rows are written to
``OUT/pooled/ENTRY.json`` (result JSONs that ``ded compare`` takes) and the table to
``OUT/tables.md`` and the results file's ``bench:NAME`` section.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np

from ded.bench.entries import BenchSettings
from ded.bench.floor import add_floor
from ded.bench.runner import run_bench, write_tables
from ded.bench.tables import scene_table
from ded.bench.verdicts import PairedVerdicts
from ded.data.cache import TrajectoryCache, prepare
from ded.data.splits import fold_rule
from ded.errors import DedError
from ded.evaluation.bootstrap import rmse_interval
from ded.evaluation.looks import looks_so_far
from ded.evaluation.paired import VehicleErrors
from ded.io import write_result_json
from ded.provenance import provenance


def fold_caches(settings: BenchSettings, folds: int, log=print) -> list[Path]:
    """The K caches of the bench's data, fold k the test partition of the k-th (prepared once, reused)."""
    base = TrajectoryCache.open(settings.data)
    layouts = {r.get("layout", "ngsim") for r in base.meta["recordings"]}
    if not layouts <= {"ngsim", "highd"}:
        raise DedError(f"{settings.data}: --folds re-prepares the cache's files with another split, which needs "
                       f"NGSIM or highD files; this cache holds {', '.join(sorted(layouts))} recordings.")
    locations = base.meta.get("locations")
    paths = []
    for fold in range(folds):
        out = settings.out / "folds" / f"cache-{fold}"
        meta = prepare([Path(f) for f in base.meta["files"]], out, split_rule=fold_rule(folds, fold),
                       locations=tuple(locations) if locations is not None else None)
        log(f"[fold {fold + 1}/{folds}] cache {out} ({'reused' if meta.get('reused') else 'prepared'}): "
            f"{meta['counts']['partitions']['test']['vehicles']} test vehicles")
        paths.append(out)
    return paths


def run_folds(settings: BenchSettings, folds: int, log=print) -> dict[str, dict]:
    """Run the bench on every fold, pool each entry's test rows, write the pooled table; returns the
    pooled records by entry name."""
    if folds < 2:
        raise DedError(f"--folds {folds}: cross-fitting needs at least 2 folds.")
    if settings.merge:
        raise DedError("--folds with --merge: a merged folder is another bench's, not a fold's; run the folds into one "
                       "--out (each fold resumes there).")
    base = TrajectoryCache.open(settings.data)
    per_fold = []
    for fold, cache in enumerate(fold_caches(settings, folds, log)):
        log(f"[fold {fold + 1}/{folds}] bench")
        per_fold.append(run_bench(replace(settings, data=cache, out=settings.out / f"fold-{fold}",
                                          pretrain_out=settings.out / "pretrain",  # one pretraining for all folds
                                          name=f"{settings.name}-fold{fold}", results=None), log=log))
    names = [name for name, record in per_fold[0].items()  # the main seed's rows (extra seeds stay per fold)
             if record.get("seed", settings.seed) == settings.seed and all(name in records for records in per_fold)]
    pooled = {name: pooled_record([records[name] for records in per_fold], base.meta, folds, settings)
              for name in names}
    for name, record in pooled.items():
        write_result_json(record, settings.out / "pooled" / f"{name}.json")
    write_tables(render_pooled(pooled, settings, base.meta, folds), settings)
    return pooled


def pooled_record(records: list[dict], meta: dict, folds: int, settings: BenchSettings) -> dict:
    """One entry's K fold records as one row over all their test vehicles."""
    results = [r["result"] for r in records]
    parts = [VehicleErrors.from_json(result["per_vehicle"], r["label"]) for r, result in zip(records, results,
                                                                                           strict=True)]
    keys = np.concatenate([p.keys for p in parts])
    if len(np.unique(keys)) != len(keys):  # pragma: no cover - the fold rule makes the test folds disjoint
        raise RuntimeError("a vehicle is a test vehicle of two folds")
    order = np.argsort(keys, kind="stable")
    spans = [p.anchor_s for p in parts]
    digest = hashlib.sha256("".join(p.targets_sha256 or "-" for p in parts).encode()).hexdigest()
    errors = VehicleErrors(keys[order], np.concatenate([p.sums for p in parts])[order],
                           np.concatenate([p.counts for p in parts])[order], digest,
                           None if any(s is None for s in spans) else np.concatenate(spans)[order])
    targets = np.array([result["n_targets"] for result in results], dtype=np.float64)

    def weighted(field: str):
        try:
            values = np.asarray([result.get(field) for result in results], dtype=np.float64)  # (K,) or (K, 5)
        except (TypeError, ValueError):  # a fold without the figure (None), or with a missing horizon
            return None
        if not np.isfinite(values).all():
            return None
        return (values.T @ targets / targets.sum()).tolist()

    result = {
        "model": results[0].get("model"), "data_files": meta["files"], "recordings": results[0].get("recordings"),
        "cache_key": f"{meta['key']}-folds{folds}", "split_rule": f"{folds}-fold cross-fitting (folds{folds}-k)",
        "partition": "test", "anchor_stride": results[0].get("anchor_stride"),
        "n_scenes": int(sum(result["n_scenes"] for result in results)), "n_targets": int(targets.sum()),
        "n_vehicles": len(errors.keys), "rmse_m": errors.rmse.tolist(),
        "rmse_ci95_m": rmse_interval(errors.sums, errors.counts, n_boot=settings.bootstrap,
                                     seed=settings.seed).tolist(),
        "nll": weighted("nll"), "coverage95": weighted("coverage95"), "ade_m": weighted("ade_m"),
        "fde_m": weighted("fde_m"), "bootstrap": {"unit": "vehicle", "n_boot": settings.bootstrap,
                                                  "seed": settings.seed, "level": 0.95},
        "per_vehicle": errors.to_json(), "seed": settings.seed, "scene": pooled_scene(results),
        "folds": [{"fold": k, "cache_key": result["cache_key"], "n_vehicles": result["n_vehicles"],
                   "rmse_m": result["rmse_m"], "test_looks": result.get("test_looks")}
                  for k, result in enumerate(results)],
        **provenance(),
    }
    return {"entry": records[0]["entry"], "label": records[0]["label"], "table": records[0]["table"],
            "result": result}


SCENE_COUNTS = ("scenes", "agents", "agents_without_size")
SCENE_SHARES = {  # each share of the scene metrics (ded.evaluation.scene) and what it is a share of
    "overlap_agents": "agents", "overlap_agent_steps": "agents", "recorded_overlap_agents": "agents",
    "recorded_overlap_agent_steps": "agents", "sampled_scene_overlap": "scenes", "joint_min_ade_m": "agents",
    "joint_min_fde_m": "agents", "marginal_min_ade_m": "agents", "marginal_min_fde_m": "agents"}


def pooled_scene(results: list[dict]) -> dict | None:
    """The folds' scene metrics as one: counts summed, each share weighted by what it is a share of (the
    scored agents, whose recorded futures are whole, so that their steps are 25 each; or the scenes, each
    drawn K times); None where a fold has none."""
    scenes = [result.get("scene") for result in results]
    if any(not scene or not scene.get("agents") for scene in scenes):
        return None
    pooled = {key: scenes[0][key] for key in ("footprint", "k", "anchors_every") if key in scenes[0]}
    pooled |= {key: int(sum(scene.get(key) or 0 for scene in scenes)) for key in SCENE_COUNTS}
    for key, weight in SCENE_SHARES.items():
        values = [scene.get(key) for scene in scenes]
        pooled[key] = (None if any(v is None for v in values) else
                       sum(v * scene[weight] for v, scene in zip(values, scenes, strict=True)) / pooled[weight])
    return pooled


def render_pooled(pooled: dict[str, dict], settings: BenchSettings, meta: dict, folds: int) -> str:
    """The markdown of the pooled table: RMSE at 1..5 s with intervals, the paired verdicts, NLL, coverage."""
    if not pooled:
        return f"### Bench `{settings.name}`, {folds}-fold cross-fitted\n\nNo entry finished in every fold yet.\n"
    rows = [r for r in pooled.values() if r["table"] == "I"] or list(pooled.values())
    paired = PairedVerdicts(rows, n_boot=settings.bootstrap, seed=settings.seed, rule=settings.verdict)
    cv = next((r["label"] for r in rows if r["entry"] == "cv"), None)
    first = rows[0]["result"]
    files = ", ".join(Path(f).name for f in meta["files"])
    lines = [
        f"### Bench `{settings.name}`, {folds}-fold cross-fitted: {files}", "",
        f"Command: `{settings.command}`", "",
        f"Every vehicle a test vehicle once: the vehicles of each recording cut into {folds} folds in id (time) "
        f"order, each fold predicted by models trained on the other folds (val: the last 2/9 of them in id order), "
        f"the folds' test rows pooled: {first['n_targets']:,} targets from {first['n_vehicles']} vehicles, anchor "
        f"stride {settings.test_stride}, the same for every row. Per fold: `{settings.out}/fold-k` (its own tables, "
        f"predictions and checkpoints); pooled rows: `{settings.out}/pooled/ENTRY.json`. Metres; 95 % intervals from "
        f"{settings.bootstrap} bootstrap resamples of all the vehicles; verdicts: {paired.method() or 'none'}.", "",
        "| model | 1 s | 2 s | 3 s | 4 s | 5 s | vs best at 5 s | vs CV at 5 s | NLL | coverage 95 % at 5 s | "
        "RMSE at 5 s per fold |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for record in rows:
        result = record["result"]
        cells = [f"{v:.2f} [{lo:.2f}, {hi:.2f}]" for v, (lo, hi) in zip(result["rmse_m"], result["rmse_ci95_m"],
                                                                        strict=True)]
        nll, coverage = result.get("nll"), result.get("coverage95")
        lines.append("| " + " | ".join([
            record["label"], *cells, paired.against(record["label"], paired.best), paired.against(record["label"], cv),
            f"{nll:.2f}" if nll is not None else "n/a", f"{coverage[-1]:.2f}" if coverage else "n/a",
            " / ".join(f"{f['rmse_m'][-1]:.2f} ({f['n_vehicles']} veh.)" for f in result["folds"])]) + " |")
    add_floor(lines, settings.floor, rows, cv, next(line for line in lines if line.startswith("| model |")))
    looks = [looks_so_far(fold["cache_key"]) for fold in first["folds"]]
    lines += ["", "Test looks at each fold's data set (its cache key, every model and command; docs/verdicts.md) "
              "when this table was written: " + ", ".join(f"fold {k} {'not counted' if n is None else n}"
                                                         for k, n in enumerate(looks)) + ".",
              "", paired.ranking_line(), "", *paired.matrix()]
    scene = scene_table(rows)
    if scene:
        lines += ["", *scene]
    return "\n".join(lines).rstrip("\n") + "\n"
