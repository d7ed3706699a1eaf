"""`ded standing`: where every model stands, per data set, from committed raw result files.

The sources are one explicit index (``docs/outputs/standing-sources.json``): for each data set the
result JSONs that feed it (``ded evaluate --json``, ``ded score --json`` or a bench entry's
``results/ENTRY.json``), the one-line facts of its scenes that no result file holds, the figures that
exist only as printouts (their result JSONs not committed), and which end-to-end latency row gives a
model's cost. Nothing here computes a figure a file does not hold: a field a file lacks is reported as
missing. The verdict against the best row goes through one function, ``verdict_against``, which uses
the paired comparison of ``ded compare`` (``ded.evaluation.compare.compare_results``).
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ded.errors import DedError
from ded.evaluation.compare import compare_results, read_json, read_result_json

DEFAULT_INDEX = Path("docs/outputs/standing-sources.json")
DEFAULT_PAGE = Path("docs/standing.md")
COST_AGENTS = 150  # the scene size every cost on the page is quoted at
COST_PATH = "predict"  # e2e_latency.py's `ded predict` loop per scene, batch size 1


@dataclass(frozen=True)
class Verdict:
    """A row against the best row at 5 s: the difference with its paired interval and the verdict in
    words (``best``, ``tied with best``, ``above best``, ``below best``), or why there is none."""

    cell: str
    missing: str | None = None


@dataclass(frozen=True)
class Cost:
    """The median ms of one 150-agent scene with where it was measured."""

    median_ms: float
    source: str  # file name
    row: str  # the latency file's own description of the row (its sampler)
    commit: str
    load_average: list[float] | None
    cpu_count: int | None


@dataclass
class Row:
    """One model's latest committed result on one data set."""

    label: str
    source: str  # the result file, relative to the repository root
    result: dict[str, Any]
    note: str | None = None
    cost: Cost | None = None
    verdict: Verdict | None = None
    date: str | None = None  # the committer date of the commit the row was scored at, YYYY-MM-DD
    missing: list[str] = field(default_factory=list)


@dataclass
class DataSet:
    """A data set's rows and the facts the page prints about it."""

    name: str
    data: str
    scenes: str
    lane_id: str
    rows: list[Row]
    elsewhere: list[dict[str, str]]
    note: str | None = None


def _require(entry: Any, keys: tuple[str, ...], where: str) -> dict[str, Any]:
    if not isinstance(entry, dict):
        raise DedError(f"{where}: expected an object with {', '.join(keys)}.")
    missing = [key for key in keys if not isinstance(entry.get(key), str) or not entry[key]]
    if missing:
        raise DedError(f"{where}: lacks {', '.join(missing)} (each a non-empty string).")
    return entry


def _file(root: Path, relative: str, where: str) -> Path:
    path = root / relative
    if Path(relative).is_absolute() or not path.is_file():
        raise DedError(f"{where}: {relative} is not a file of the repository (paths are relative to its root).")
    return path


def read_cost(root: Path, spec: dict[str, Any], where: str) -> Cost:
    """The ``COST_AGENTS``-agent row named by ``spec`` (``file``, ``row``: the row's ``sampler`` text) of
    a ``benchmarks/e2e_latency.py`` output."""
    spec = _require(spec, ("file", "row"), where)
    payload = read_json(_file(root, spec["file"], where), required=("rows",))
    for row in payload["rows"]:
        if row.get("agents") == COST_AGENTS and row.get("sampler") == spec["row"]:
            median = row.get("paths_ms", {}).get(COST_PATH, {}).get("median_ms")
            if not isinstance(median, (int, float)):
                raise DedError(f"{spec['file']}: its row {spec['row']!r} has no {COST_PATH} median.")
            return Cost(float(median), Path(spec["file"]).name, spec["row"], str(payload.get("git_commit", "unknown")),
                        row.get("load_average_before") or payload.get("load_average_start"), payload.get("cpu_count"))
    raise DedError(f"{spec['file']}: no {COST_AGENTS}-agent row with sampler {spec['row']!r} ({where}).")


def row_label(result: dict[str, Any]) -> str:
    """``model`` alone for an untrained baseline, ``model (checkpoint file)`` for a trained one."""
    checkpoint = result.get("checkpoint")
    if not checkpoint:
        return str(result.get("model"))
    path = Path(str(checkpoint))  # a run's `best.pt` is named by its run folder
    return f"{result.get('model')} ({path.parent.name + '/' if path.name == 'best.pt' and path.parent.name else ''}{path.name})"


def missing_fields(result: dict[str, Any], cost: Cost | None) -> list[str]:
    """What the page needs and the result file lacks (a key present as null means the model has none)."""
    missing = [name for key, name in (("rmse_ci95_m", "intervals"), ("nll", "NLL"), ("coverage95", "coverage"),
                                      ("per_vehicle", "per-vehicle errors (so no verdict)"),
                                      ("git_commit", "commit")) if key not in result]
    return [*missing, *([] if cost is not None else ["cost"])]


def read_sources(root: Path, index: Path) -> tuple[list[DataSet], list[dict[str, str]]]:
    """The data sets and the left-out files of the index, every result file read."""
    payload = read_json(index, required=("datasets",))
    if not isinstance(payload["datasets"], list) or not payload["datasets"]:
        raise DedError(f"{index}: `datasets` must be a non-empty list.")
    datasets = []
    for number, entry in enumerate(payload["datasets"], start=1):
        where = f"{index}: data set {number}"
        entry = _require(entry, ("name", "data", "scenes", "lane_id"), where)
        rows = []
        for source in entry.get("results") or []:
            spec = _require(source, ("file",), f"{where} ({entry['name']})")
            result = read_result_json(_file(root, spec["file"], where))
            if result.get("registry_name"):  # a bench record: the page names rows by the registry, as elsewhere
                result = {**result, "model": result.pop("registry_name")}
            rmse = result["rmse_m"]
            if not isinstance(rmse, list) or len(rmse) != 5 or not all(isinstance(v, (int, float)) for v in rmse):
                raise DedError(f"{spec['file']}: `rmse_m` must be the five RMSE values at 1..5 s.")
            cost = read_cost(root, spec["cost"], f"{where}, {spec['file']}") if "cost" in spec else None
            rows.append(Row(spec.get("label") or row_label(result), spec["file"], result, spec.get("note"), cost,
                            missing=missing_fields(result, cost)))
        if not rows:
            raise DedError(f"{where} ({entry['name']}): lists no result files.")
        elsewhere = [_require(e, ("file", "why"), f"{where}, elsewhere") for e in entry.get("elsewhere") or []]
        for item in elsewhere:
            _file(root, item["file"], f"{where}, elsewhere")
        datasets.append(DataSet(entry["name"], entry["data"], entry["scenes"], entry["lane_id"], rows, elsewhere,
                                entry.get("note")))
    left_out = [_require(e, ("file", "why"), f"{index}: left_out") for e in payload.get("left_out") or []]
    for item in left_out:
        _file(root, item["file"], f"{index}: left_out")
    return datasets, left_out


def verdict_against(row: dict[str, Any], best: dict[str, Any], name: str, best_name: str) -> Verdict:
    """The row against the best row at 5 s, by the paired comparison of `ded compare` (the one place the
    page's verdicts come from)."""
    try:
        comparison = compare_results(row, best, name, best_name)
    except DedError as error:
        return Verdict("—", f"no verdict: {error}")
    difference = comparison["difference_m"][-1]
    low, high = comparison["difference_ci95_m"][-1]
    words = {"first lower": "below best", "tied": "tied with best", "second lower": "above best"}
    verdict = comparison["verdict"][-1]  # any other outcome of the comparison (say, too few vehicles) as it is
    return Verdict(f"{difference:+.2f} [{low:+.2f}, {high:+.2f}] {words.get(verdict, verdict)}")


def attach_verdicts(dataset: DataSet) -> None:
    """Each row's verdict against the data set's best row (the lowest RMSE at 5 s among the rows that
    carry per-vehicle errors, the ones a paired verdict can be made for)."""
    paired = [row for row in dataset.rows if isinstance(row.result.get("per_vehicle"), dict)]
    best = min(paired, key=lambda row: row.result["rmse_m"][-1], default=None)
    for row in dataset.rows:
        if best is None or row not in paired:
            row.verdict = Verdict("—")
        elif row is best:
            row.verdict = Verdict("best")
        else:
            row.verdict = verdict_against(row.result, best.result, row.source, best.source)
            if row.verdict.missing:
                row.missing.append(row.verdict.missing)


def attach_dates(dataset: DataSet, date: Callable[[str], str | None]) -> None:
    """Each row's commit date by ``date``; a commit it cannot date is listed as missing."""
    for row in dataset.rows:
        commit = row.result.get("git_commit")
        row.date = date(str(commit)) if commit else None
        if commit and row.date is None:
            row.missing.append("the commit's date (not in this repository's history)")


def git_dates(root: Path) -> Callable[[str], str | None]:
    """A function from a commit (``-dirty`` allowed) to its committer date, ``YYYY-MM-DD``, from the
    repository's history; None where git or the commit is not there."""

    def date(commit: str) -> str | None:
        sha = commit.removesuffix("-dirty")
        if not sha or sha == "unknown":
            return None
        try:
            done = subprocess.run(["git", "show", "-s", "--format=%cs", f"{sha}^{{commit}}"], cwd=root,
                                  capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() or None if done.returncode == 0 else None

    return date
