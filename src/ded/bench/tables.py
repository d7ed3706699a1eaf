"""The bench's markdown: Tables I, II and III and the sampling cost, from finished records."""

from __future__ import annotations

from pathlib import Path

from ded.bench.entries import ENTRIES, PAPER_COMPLEXITY, BenchSettings, Entry, entry_named
from ded.evaluation.flops import format_flops
from ded.io import atomic_path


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
        f"To score a row again: its test predictions, in the format of `ded evaluate --export`, are in "
        f"`{settings.out}/predictions/ENTRY.parquet` and each trained model's checkpoint, the one scored here, in "
        f"`{settings.out}/checkpoints/ENTRY.pt` (ENTRY the name the bench gives the model: `cv`, `cslstm`, `ded`, ...).",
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
    return entry_named(record["entry"])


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
