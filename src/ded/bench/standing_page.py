"""The markdown of `ded standing` (docs/standing.md): one section per data set, from ``standing.read_sources``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ded.bench.standing import (
    COST_AGENTS,
    DataSet,
    Row,
    attach_dates,
    attach_verdicts,
    git_dates,
    read_sources,
)
from ded.io import atomic_path
from ded.models.registry import ARCHITECTURES

DASH = "—"
HEADER = (f"| model | 1 s | 2 s | 3 s | 4 s | 5 s | x CV at 5 s | vs best at 5 s | NLL | coverage 95 % at 5 s | "
          f"ms / {COST_AGENTS}-agent scene | commit | date |")
RULE = "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | --- | --- |"


def _rmse_cells(result: dict) -> list[str]:
    intervals = result.get("rmse_ci95_m") or [None] * len(result["rmse_m"])
    return [f"{value:.2f} [{pair[0]:.2f}, {pair[1]:.2f}]" if pair else f"{value:.2f} [{DASH}]"
            for value, pair in zip(result["rmse_m"], intervals, strict=True)]


def _optional(result: dict, key: str, form: Callable[[object], str]) -> str:
    """A field's cell: the value, ``n/a`` where the file holds null (the model has none), ``—`` where absent."""
    if key not in result:
        return DASH
    return "n/a" if result[key] is None else form(result[key])


def _cv_row(dataset: DataSet) -> Row | None:
    return next((row for row in dataset.rows if row.result.get("model") == "cv"), None)


def _same_targets(a: dict, b: dict) -> bool:
    keys = ("n_targets", "n_vehicles", "partition", "anchor_stride", "recordings")
    return all(a.get(key) == b.get(key) for key in keys)


def _times_cv(row: Row, cv: Row | None) -> str:
    if cv is None or not _same_targets(row.result, cv.result):
        return DASH
    return f"{row.result['rmse_m'][-1] / cv.result['rmse_m'][-1]:.2f}"


def _commit(result: dict) -> str:
    commit = str(result.get("git_commit") or DASH)
    return f"`{commit[:7]}`" + (" (dirty)" if commit.endswith("-dirty") else "") if commit != DASH else DASH


def table_row(row: Row, cv: Row | None) -> str:
    result = row.result
    cells = [row.label, *_rmse_cells(result), _times_cv(row, cv), row.verdict.cell if row.verdict else DASH,
             _optional(result, "nll", lambda v: f"{v:.2f}"), _optional(result, "coverage95", lambda v: f"{v[-1]:.2f}"),
             f"{row.cost.median_ms:.1f}" if row.cost else DASH, _commit(result), row.date or DASH]
    return "| " + " | ".join(cells) + " |"


def caveats(dataset: DataSet) -> str:
    """The data set's one line: vehicles and targets (from its files), scenes and Lane_ID (from the index)."""
    counts = []
    for row in dataset.rows:
        r = row.result
        targets = f"{r['n_targets']:,}" if isinstance(r.get("n_targets"), int) else DASH
        text = (f"{r.get('n_vehicles', DASH)} vehicles, {targets} targets (partition {r.get('partition')}, "
                f"{r.get('split_rule')} split rule, anchor stride {r.get('anchor_stride')})")
        if text not in counts:
            counts.append(text)
    return f"Caveats: {'; '.join(counts)}; scenes: {dataset.scenes}; Lane_ID: {dataset.lane_id}."


def summary_line(dataset: DataSet) -> str:
    """One line of the standing: the best row with its ratio to CV, and how the others stand against it."""
    best = next((row for row in dataset.rows if row.verdict and row.verdict.cell == "best"), None)
    vehicles = sorted({row.result.get("n_vehicles") for row in dataset.rows if row.result.get("n_vehicles")})
    head = f"- **{dataset.name}** ({', '.join(map(str, vehicles))} vehicles): "
    if best is None:
        return head + "no row carries per-vehicle errors, so no verdict; " + ", ".join(
            f"{row.label} {row.result['rmse_m'][-1]:.2f} m" for row in dataset.rows) + " at 5 s."
    ratio = _times_cv(best, _cv_row(dataset))
    others = [row for row in dataset.rows if row is not best and row.verdict and row.verdict.cell != DASH]
    above = [row for row in others if row.verdict.cell.endswith("above best")]
    tied = [row.label for row in others if row.verdict.cell.endswith("tied with best")]
    unsure = [f"{row.label} ({row.verdict.cell.split('] ', 1)[-1]})" for row in others
              if row not in above and row.label not in tied]
    unpaired = sum(1 for row in dataset.rows if row.verdict and row.verdict.cell == DASH)
    parts = [f"best {best.label}, {best.result['rmse_m'][-1]:.2f} m at 5 s" + (f" ({ratio} x CV)" if ratio != DASH else ""),
             f"tied with it: {', '.join(tied)}" if tied else None,
             f"other verdicts: {', '.join(unsure)}" if unsure else None,
             ("every other paired row above it" if len(above) == len(others)
              else f"above it: {', '.join(row.label for row in above)}")
             if above else None,
             f"{unpaired} older row{'s' if unpaired > 1 else ''} without per-vehicle errors not ranked" if unpaired
             else None]
    return head + "; ".join(part for part in parts if part) + "."


def section(dataset: DataSet) -> list[str]:
    cv = _cv_row(dataset)
    lines = [f"## {dataset.name}", "", dataset.data, "", caveats(dataset), ""]
    if dataset.note:
        lines += [dataset.note, ""]
    lines += [HEADER, RULE, *(table_row(row, cv) for row in dataset.rows), ""]
    scored = {row.result.get("model") for row in dataset.rows}
    absent = [name for name in ARCHITECTURES if name not in scored]  # every model of the registry, named
    if absent:
        lines += [f"No committed result on this data set for: {', '.join(f'`{name}`' for name in absent)}.", ""]
    lines += ["Sources:", ""] + [f"- {row.label}: `{row.source}`" + (f"; {row.note}" if row.note else "")
                                 + (f"; cost: `{row.cost.source}`, row \"{row.cost.row}\"" if row.cost else "")
                                 for row in dataset.rows] + [""]
    missing = [row for row in dataset.rows if row.missing]
    if missing:
        lines += ["Missing from the committed files (shown as —):", ""]
        lines += [f"- {row.label}: {'; '.join(row.missing)}" for row in missing] + [""]
    if dataset.elsewhere:
        lines += ["Figures on this data set that exist only as printouts (their result JSONs are not committed, so "
                  "they are not in the table):", ""]
        lines += [f"- `{item['file']}`: {item['why']}" for item in dataset.elsewhere] + [""]
    return lines


def _costs(datasets: list[DataSet]) -> list[str]:
    costs = {(row.cost.source, row.cost.row): row.cost for d in datasets for row in d.rows if row.cost}
    if not costs:
        return []
    lines = ["## Cost sources", "", f"Median ms of one {COST_AGENTS}-agent scene through `ded predict`'s loop at "
             "batch size 1 on one CPU thread (`benchmarks/e2e_latency.py`: the scene built, predicted and turned "
             "into export rows; reading the file, the cache build and the file write excluded). A load average above "
             "the machine's core count slows a run's figures: compare rows timed in one run (one file), and read "
             "no figure as an idle machine's time.", ""]
    for cost in costs.values():
        load = ", ".join(f"{v:g}" for v in cost.load_average) if cost.load_average else DASH
        lines.append(f"- `{cost.source}`, row \"{cost.row}\": {cost.median_ms:.1f} ms, commit {_commit({'git_commit': cost.commit})}, "
                     f"load average before {load}" + (f" on {cost.cpu_count} cores" if cost.cpu_count else ""))
    return [*lines, ""]


def render_standing(datasets: list[DataSet], left_out: list[dict[str, str]], index: str,
                    date: Callable[[str], str | None]) -> str:
    """The page: the five-line standing, then per data set its caveats, table, sources and what is missing."""
    for dataset in datasets:
        attach_verdicts(dataset)
        attach_dates(dataset, date)
    sections = [line for dataset in datasets for line in section(dataset)]
    lines = [
        "# Where every model stands",
        "",
        f"Written by `ded standing` from the committed raw result files that `{index}` lists; re-running it on "
        "them writes this page again, byte for byte (a test checks that). Do not edit it by hand: add a result "
        "file to the index and run the command. How these figures came about, dated, in the order the work was "
        "done: [`docs/results.md`](results.md).",
        "",
        "In short (the best row of each data set at 5 s, by the lowest RMSE among the rows with per-vehicle errors):",
        "",
        *(summary_line(dataset) for dataset in datasets),
        "",
        "How to read a table: RMSE (m) of the most likely prediction at 1..5 s with its 95 % interval from a "
        "bootstrap over vehicles; `x CV`: RMSE at 5 s as a share of constant velocity's on the same targets; "
        "`vs best`: RMSE at 5 s minus the best row's with the paired 95 % interval and the verdict of `ded compare` "
        "(one resample of the vehicles for both rows, 1,000 resamples, seed 0); NLL (mixture, averaged over "
        "1..5 s) and the share of true positions inside the most likely mode's 95 % ellipse at 5 s; the cost of "
        f"one {COST_AGENTS}-agent scene (section \"Cost sources\"); the commit the row was scored at and that "
        "commit's date. `n/a`: the model has none (no Gaussians); `—`: the committed file lacks it (listed "
        "under the table).",
        "",
        *sections,
        *_costs(datasets),
    ]
    if left_out:
        lines += ["## Committed result files not on this page", ""]
        lines += [f"- `{item['file']}`: {item['why']}" for item in left_out] + [""]
    return "\n".join(lines).rstrip("\n") + "\n"


def write_standing(root: Path, index: Path, out: Path, date: Callable[[str], str | None] | None = None) -> list[str]:
    """Render the page from ``index`` (paths in it relative to ``root``) into ``out``; returns the summary lines."""
    datasets, left_out = read_sources(root, index)
    index_name = index.resolve().relative_to(root.resolve()).as_posix() if index.resolve().is_relative_to(
        root.resolve()) else index.name
    text = render_standing(datasets, left_out, index_name, date or git_dates(root))
    with atomic_path(out) as temporary:
        temporary.write_text(text)
    return [summary_line(dataset) for dataset in datasets]
