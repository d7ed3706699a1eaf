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
budget in one piece. The tables are written to ``OUT/tables.md`` and, between the markers
``<!-- bench:NAME:begin -->`` and ``<!-- bench:NAME:end -->``, into the results file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from ded.errors import DedError
from ded.evaluation.complexity import format_flops
from ded.io import atomic_path
from ded.provenance import provenance

BENCH_VERSION = 1
HORIZONS = (1, 2, 3, 4, 5)


@dataclass(frozen=True)
class Entry:
    """One row of the paper's tables: how to build, train and label it."""

    name: str
    label: str
    table: str  # "I" or "III"
    arch: str | None  # a trainable architecture, or None for an untrained baseline (cv, cv-kalman)
    preset: str | None = None
    overrides: tuple[str, ...] = ()
    paper: tuple[float, ...] | None = None  # the paper's RMSE (m) at 1..5 s on full NGSIM
    most_likely: str = ""


ENTRIES: tuple[Entry, ...] = (
    Entry("cv", "CV", "I", None, paper=(0.73, 1.78, 3.13, 4.78, 6.68),
          most_likely="one mode: the last velocity held"),
    Entry("cv-kalman", "CV-Kalman", "I", None, most_likely="one mode: the Kalman filter's mean (not in the paper)"),
    Entry("vlstm", "V-LSTM", "I", "vlstm", "vlstm-cpu", paper=(0.68, 1.65, 2.91, 4.46, 6.27),
          most_likely="one mode"),
    Entry("cslstm", "CS-LSTM", "I", "cslstm", "cslstm-cpu", paper=(0.61, 1.27, 2.09, 3.10, 4.37),
          most_likely="one mode"),
    Entry("cslstm-m", "CS-LSTM(M)", "I", "cslstm-m", "cslstm-m-cpu", paper=(0.62, 1.29, 2.13, 3.20, 4.52),
          most_likely="the manoeuvre with the highest predicted probability"),
    Entry("pecnet", "PECNet-style", "I", "pecnet", "pecnet-cpu", paper=(0.53, 1.13, 1.90, 2.96, 4.26),
          most_likely="the mode decoded from the latent z = 0 (the prior's mode)"),
    Entry("mid", "MID-style", "I", "mid", "mid-cpu", paper=(0.48, 1.01, 1.75, 2.84, 3.99),
          most_likely="one mode: the mean of the M sampled futures"),
    Entry("ded", "DED (ours)", "I", "ded", "ded-cpu", paper=(0.32, 0.83, 1.59, 2.46, 3.52),
          most_likely="the mode of highest calibrated probability"),
    Entry("ded-variant1", "variant 1 (without EP)", "III", "ded", "ded-cpu", ("model.variant=variant1",),
          paper=(0.45, 1.04, 1.78, 2.71, 3.84), most_likely="the mode of highest probability"),
    Entry("ded-variant2", "variant 2 (without ED)", "III", "ded", "ded-cpu", ("model.variant=variant2",),
          paper=(0.51, 1.07, 2.06, 3.04, 4.33), most_likely="the mode of highest probability"),
    Entry("ded-variant3", "variant 3 (without both)", "III", "ded", "ded-cpu", ("model.variant=variant3",),
          paper=(0.59, 1.30, 2.23, 3.25, 4.47), most_likely="one mode"),
)
ENTRY_NAMES = tuple(entry.name for entry in ENTRIES)
# table II: the paper's relative FLOPs and parameters (DED = 1)
PAPER_COMPLEXITY = {"ded": (1.0, 1.0), "pecnet": (1.07, 6.12), "mid": (5.61, 2.94)}
SAMPLING_MODELS = ("ded", "mid")  # the ones scored with DDIM and, on a subsample, with DDPM
# --quick: the whole pipeline on a tiny budget (CI); numbers from it are not results
QUICK_OVERRIDES = ("train.max_epochs=1", "train.max_train_scenes=12", "train.val_max_scenes=6")


@dataclass(frozen=True)
class BenchSettings:
    data: Path
    out: Path
    name: str
    minutes_per_model: float = 5.0
    seed: int = 0
    test_stride: int = 1
    ddpm_stride: int = 20
    models: tuple[str, ...] = ENTRY_NAMES
    results: Path | None = None
    quick: bool = False
    batch_size: int = 16
    bootstrap: int = 1000
    latency_agents: int = 100
    latency_repeats: int = 10
    command: str = ""


def _digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def _write_json(path: Path, payload: dict) -> None:
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(payload, indent=2, default=str) + "\n")


def run_config_for(entry: Entry, settings: BenchSettings):
    """The resolved run config of a trainable entry: its preset, its overrides, the bench's seed
    and budget (and the quick overrides)."""
    from ded.config import load_config
    from ded.models.registry import architecture

    arch = architecture(entry.arch)
    overrides = [*entry.overrides, f"train.seed={settings.seed}"]
    if settings.quick:
        overrides += QUICK_OVERRIDES
    else:
        overrides += [f"train.max_minutes={settings.minutes_per_model:g}"]
    return load_config(arch.run_config, entry.preset, overrides=overrides)


def entry_key(entry: Entry, settings: BenchSettings, cache_key: str) -> tuple[str, dict]:
    """The key of everything an entry's result depends on, and what went into it."""
    from ded.config import to_dict

    payload = {
        "bench_version": BENCH_VERSION,
        "entry": entry.name,
        "arch": entry.arch,
        "config": to_dict(run_config_for(entry, settings)) if entry.arch else None,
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
    """Train ``entry`` from scratch (or reuse a finished run of the same key); returns best.pt and the summary."""
    from ded.training.train import train

    run = settings.out / "runs" / entry.name
    marker = run / "bench-key.txt"
    summary_path = run / "train-summary.json"
    if marker.is_file() and marker.read_text().strip() == key and summary_path.is_file():
        log(f"  training of {entry.name} already finished, kept ({run})")
        return run / "best.pt", json.loads(summary_path.read_text())
    if run.exists():  # another key or an interrupted run: start again from scratch
        shutil.rmtree(run)
    run_config = run_config_for(entry, settings)
    budget = "quick: 1 epoch" if settings.quick else f"{settings.minutes_per_model:g} min"
    log(f"  training {entry.name} ({budget}, seed {settings.seed}) ...")
    summary = train(settings.data, run, run_config, model_name=entry.arch, progress=False)
    marker.write_text(key + "\n")
    return run / "best.pt", summary


@contextlib.contextmanager
def _sampler(model, **changes) -> Iterator[dict]:
    """The model's sampler with ``changes`` applied for the block, its configured one restored after;
    yields the sampler settings as the model describes them."""
    configured = model.config.diffusion
    model.set_sampler(replace(configured, **changes))
    try:
        yield model.describe()["sampler"]
    finally:
        model.set_sampler(configured)


def _sampling_comparison(model, cache, settings: BenchSettings) -> list[dict]:
    """DDIM at the model's S and DDPM with all T steps, on the test anchors of stride ``ddpm_stride``."""
    from ded.evaluation.evaluate import evaluate

    configured = model.config.diffusion
    rows = []
    for sampler in ("ddim", "ddpm"):
        with _sampler(model, sampler=sampler) as described:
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
    from ded.evaluation.complexity import complexity_report, count_flops, synthetic_scene

    batch = synthetic_scene(settings.latency_agents, seed=settings.seed)
    report = complexity_report(model, seed=settings.seed, threads=1, repeats=settings.latency_repeats,
                               warmup=1 if settings.quick else 3, batch=batch)
    if model.name in SAMPLING_MODELS:  # the cost of full sampling too
        with _sampler(model, sampler="ddpm"):
            report["flops_per_scene_ddpm"] = count_flops(model, batch, seed=settings.seed).total / batch.num_scenes
        report["ddpm_steps"] = model.config.diffusion.diffusion_steps
    return report


def run_entry(entry: Entry, settings: BenchSettings, cache, log) -> dict:
    """Train (where it learns), evaluate, time: one finished entry's record."""
    from ded.cli import build_baseline
    from ded.evaluation.evaluate import evaluate
    from ded.training.train import load_model

    key, inputs = entry_key(entry, settings, cache.meta["key"])
    started = time.perf_counter()
    record: dict[str, Any] = {"entry": entry.name, "label": entry.label, "table": entry.table, "key": key,
                              "inputs": inputs, "most_likely": entry.most_likely, **provenance()}
    if entry.arch is None:
        model, checkpoint, sampler = build_baseline(entry.name, cache), None, None
    else:
        checkpoint, summary = _train_entry(entry, settings, key, log)
        model, _ = load_model(checkpoint)
        sampler = model.describe().get("sampler") if hasattr(model, "describe") else None
        record["train"] = {k: summary.get(k) for k in (
            "epochs_run", "train_seconds", "best_val_rmse_5s_m", "stopped_early", "train_scenes", "val_scenes",
            "parameters", "cv_val_rmse_m")}
    log(f"  evaluating {entry.name} on test (anchor stride {settings.test_stride}) ...")
    torch.manual_seed(settings.seed)
    result = evaluate(model, cache, "test", stride=settings.test_stride, batch_size=settings.batch_size,
                      n_boot=settings.bootstrap, seed=settings.seed, checkpoint=str(checkpoint) if checkpoint else None,
                      sampler=sampler)
    record["result"] = result
    if entry.arch in SAMPLING_MODELS and entry.table == "I":  # the variants' samplers are DED's
        log(f"  {entry.name}: DDIM vs DDPM (all steps) on test anchor stride {settings.ddpm_stride} ...")
        record["sampling"] = _sampling_comparison(model, cache, settings)
    if entry.arch is not None and entry.table == "I":
        log(f"  {entry.name}: parameters, FLOPs and latency of a {settings.latency_agents}-agent scene ...")
        record["complexity"] = _complexity(model, settings)
    record["bench_seconds"] = round(time.perf_counter() - started, 1)
    return record


def finished_record(entry: Entry, settings: BenchSettings, cache_key: str) -> dict | None:
    """The kept result of ``entry`` if it was finished with exactly these inputs, else None."""
    path = settings.out / "results" / f"{entry.name}.json"
    if not path.is_file():
        return None
    try:
        kept = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return kept if kept.get("key") == entry_key(entry, settings, cache_key)[0] else None


def run_bench(settings: BenchSettings, log=print) -> dict[str, dict]:
    """Run (or resume) every selected entry; write the tables; returns the records by entry name."""
    from ded.data.cache import TrajectoryCache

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
        log(f"[{entry.name}] {entry.label}")
        record = run_entry(entry, settings, cache, log)
        _write_json(settings.out / "results" / f"{entry.name}.json", record)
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


# ----------------------------------------------------------------------------- the tables
def _cells(values, intervals=None) -> list[str]:
    if intervals is None:
        return [f"{v:.2f}" for v in values]
    return [f"{v:.2f} [{lo:.2f}, {hi:.2f}]" for v, (lo, hi) in zip(values, intervals, strict=True)]


def _paper(values) -> str:
    return " / ".join(f"{v:.2f}" for v in values) if values else "not in the paper"


def _ranking(rows: list[tuple[str, float]]) -> str:
    return " < ".join(label for label, _ in sorted(rows, key=lambda row: row[1]))


def render_tables(records: dict[str, dict], settings: BenchSettings, meta: dict) -> str:
    """The markdown of tables I, II and III (and the sampling cost) from the finished records."""
    first = next(iter(records.values()), None)
    if first is None:
        return f"### Bench `{settings.name}`\n\nNo finished entries yet.\n"
    result = first["result"]
    commits = sorted({r.get("git_commit", "unknown") for r in records.values()})
    files = ", ".join(Path(f["path"]).name if isinstance(f, dict) else Path(str(f)).name for f in meta["files"])
    budget = "`--quick` (1 epoch on 12 train scenes: a pipeline check, not a result)" if settings.quick else (
        f"{settings.minutes_per_model:g} minutes of training per model (wall clock, 1 thread), early stopping on val")
    missing = [e.label for e in ENTRIES if e.name not in records]
    lines = [
        f"### Bench `{settings.name}`: {files}",
        "",
        f"Command: `{settings.command}`",
        "",
        f"Not finished yet: {', '.join(missing)}." if missing else None,
        "" if missing else None,
        f"Commit{'s' if len(commits) > 1 else ''}: {', '.join(f'`{c[:12]}`' for c in commits)}. "
        f"Budget: {budget}. Seed {settings.seed}. Test partition ({meta['split_rule']} split rule), anchor stride "
        f"{settings.test_stride}: {result['n_targets']:,} targets from {result['n_vehicles']} vehicles in "
        f"{result['n_scenes']:,} scenes, the same for every row. Metres; 95 % intervals from "
        f"{settings.bootstrap} bootstrap resamples of the test vehicles. The paper's figures are the paper's "
        "own, on full NGSIM (US-101 and I-80), not reproduced here.",
        "",
        "#### Table I: RMSE (m) of the most likely prediction",
        "",
        "| model | 1 s | 2 s | 3 s | 4 s | 5 s | NLL | epochs | train s | paper 1..5 s (full NGSIM) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    table_one = [r for r in records.values() if r["table"] == "I"]
    for record in table_one:
        lines.append(_table_row(record))
    ours = [(r["label"], r["result"]["rmse_m"][-1]) for r in table_one]
    theirs = [(r["label"], _entry(r).paper[-1]) for r in table_one if _entry(r).paper]
    lines += ["", f"Ranking at 5 s, here: {_ranking(ours)}.",
              f"Ranking at 5 s, paper: {_ranking(theirs)}." if theirs else "", ""]
    lines += ["How each model picks its most likely prediction: "
              + "; ".join(f"{r['label']}: {r['most_likely']}" for r in table_one) + ".", ""]
    lines += _table_two(records, settings)
    table_three = [r for r in records.values() if r["table"] == "III"]
    if table_three:
        lines += ["#### Table III: ablations (each trained from scratch with the same budget)", "",
                  "| variant | 1 s | 2 s | 3 s | 4 s | 5 s | NLL | epochs | train s | paper 1..5 s (full NGSIM) |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
        if "ded" in records:
            lines.append(_table_row(records["ded"]))
        lines += [_table_row(record) for record in table_three]
        lines.append("")
    lines += _sampling_table(records)
    return "\n".join(line for line in lines if line is not None).rstrip("\n") + "\n"


def _entry(record: dict) -> Entry:
    return next(e for e in ENTRIES if e.name == record["entry"])


def _table_row(record: dict) -> str:
    result = record["result"]
    train = record.get("train") or {}
    nll = result.get("nll")
    cells = [record["label"], *_cells(result["rmse_m"], result["rmse_ci95_m"]),
             f"{nll:.2f}" if isinstance(nll, (int, float)) else "n/a",
             str(train.get("epochs_run", "-")), f"{train['train_seconds']:.0f}" if train else "-",
             _paper(_entry(record).paper)]
    return "| " + " | ".join(cells) + " |"


def _table_two(records: dict[str, dict], settings: BenchSettings) -> list[str]:
    measured = [r for r in records.values() if "complexity" in r]
    if not measured:
        return []
    reference = records.get("ded", {}).get("complexity")
    lines = [
        f"#### Table II: size and cost of one {settings.latency_agents}-agent scene",
        "",
        "FLOPs = 2 x multiply-accumulates of every matrix product of one inference pass (LSTMs counted "
        "analytically, attention by the math path), all sampling steps x samples included; latency is the "
        f"median of {settings.latency_repeats} passes on one CPU thread (p90 in brackets). Relative columns: "
        "DED = 1.",
        "",
        "| model | parameters | rel. params | FLOPs / scene | rel. FLOPs | FLOPs with DDPM (all T) | latency ms | "
        "paper rel. FLOPs | paper rel. params |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for record in measured:
        c = record["complexity"]
        rel_p = f"{c['parameters'] / reference['parameters']:.2f}" if reference else "-"
        rel_f = f"{c['flops_per_scene'] / reference['flops_per_scene']:.2f}" if reference else "-"
        paper = PAPER_COMPLEXITY.get(record["entry"])
        latency = c["latency_ms_per_scene"]
        ddpm = format_flops(c["flops_per_scene_ddpm"]) if "flops_per_scene_ddpm" in c else "-"
        lines.append("| " + " | ".join([
            record["label"], f"{c['parameters']:,}", rel_p, format_flops(c["flops_per_scene"]), rel_f, ddpm,
            f"{latency['median_ms']:.1f} ({latency['p90_ms']:.1f})",
            f"{paper[0]:.2f}" if paper else "-", f"{paper[1]:.2f}" if paper else "-"]) + " |")
    lines += ["", "FLOPs by top-level submodule:", ""]
    for record in measured:
        c = record["complexity"]
        parts = c["flops_by_submodule"]
        idle = [k for k, v in parts.items() if not v and k != "(outside submodules)"]
        line = f"- {record['label']}: " + ", ".join(f"`{k}` {format_flops(v)}" for k, v in parts.items() if v)
        if idle:
            not_run = set(c.get("modules_not_run", idle))
            line += "; 0 FLOPs: " + ", ".join(
                f"`{k}`" + (" (not run at inference)" if k in not_run and "modules_not_run" in c else "") for k in idle)
        lines.append(line)
    lines.append("")
    return lines


def _sampling_table(records: dict[str, dict]) -> list[str]:
    sampled = [r for r in records.values() if r.get("sampling") and r["table"] == "I"]
    if not sampled:
        return []
    first = sampled[0]["sampling"][0]
    lines = [
        f"#### Sampling cost: DDIM at S vs DDPM with all T steps (test, anchor stride {first['anchor_stride']}, "
        f"{first['n_targets']:,} targets from {first['n_vehicles']} vehicles)",
        "",
        "| model | sampler | steps | M | RMSE 1..5 s (m) | ADE (m) | seconds |",
        "| --- | --- | ---: | ---: | --- | ---: | ---: |",
    ]
    for record in sampled:
        for row in record["sampling"]:
            lines.append(f"| {record['label']} | {row['sampler'].upper()} | {row['steps']} | {row['M']} | "
                         f"{' / '.join(f'{v:.2f}' for v in row['rmse_m'])} | {row['ade_m']:.2f} | "
                         f"{row['elapsed_s']:.1f} |")
    lines.append("")
    return lines


def write_section(path: Path, name: str, text: str) -> None:
    """Put ``text`` between the bench's markers in ``path`` (replacing what was there; appended if new)."""
    begin, end = f"<!-- bench:{name}:begin -->", f"<!-- bench:{name}:end -->"
    block = f"{begin}\n{text.rstrip()}\n{end}\n"
    current = path.read_text() if path.is_file() else "# Results\n"
    if begin in current and end in current:
        head, rest = current.split(begin, 1)
        _, tail = rest.split(end, 1)
        updated = head + block.rstrip("\n") + tail
    else:
        updated = current.rstrip("\n") + "\n\n" + block
    with atomic_path(path) as temporary:
        temporary.write_text(updated)


__all__ = ["BENCH_VERSION", "ENTRIES", "ENTRY_NAMES", "BenchSettings", "Entry", "render_tables", "run_bench",
           "write_section"]
