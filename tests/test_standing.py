"""`ded standing`: the page of where every model stands, made from committed result files (issue 31, item 4)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ded.bench.standing_page import write_standing
from ded.cli import main
from ded.evaluation.paired import VehicleErrors

REPO = Path(__file__).resolve().parents[1]


def _has_history() -> bool:
    """Whether this checkout's git history holds every commit the committed page dates (not so in an unpacked
    sdist or a shallow clone)."""
    if shutil.which("git") is None:
        return False
    commits = set(re.findall(r"\| `([0-9a-f]{7})`(?: \(dirty\))? \| \d{4}-\d\d-\d\d \|",
                             (REPO / "docs" / "standing.md").read_text()))
    done = subprocess.run(["git", "cat-file", "--batch-check"], cwd=REPO, capture_output=True, text=True,
                          input="".join(f"{c}^{{commit}}\n" for c in commits))
    return done.returncode == 0 and bool(commits) and "missing" not in done.stdout


@pytest.mark.skipif(not _has_history(), reason="the page's dates come from git history this checkout lacks")
def test_the_committed_page_is_what_the_command_writes_from_the_committed_files(tmp_path, capsys):
    out = tmp_path / "standing.md"
    assert main(["standing", "--root", str(REPO), "--out", str(out)]) == 0
    assert out.read_bytes() == (REPO / "docs" / "standing.md").read_bytes(), (
        "docs/standing.md is not what `ded standing` writes from docs/outputs/standing-sources.json: run it")
    printed = capsys.readouterr().out
    assert printed.count("- **") == len(json.loads((REPO / "docs/outputs/standing-sources.json").read_text())["datasets"])


def test_the_readme_carries_the_pages_short_standing():
    page = (REPO / "docs" / "standing.md").read_text()
    short = [line for line in page.splitlines() if line.startswith("- **")]
    readme = (REPO / "README.md").read_text()
    assert short and all(line in readme for line in short), "copy the page's 'In short' lines into README.md"
    assert "docs/standing.md" in readme and len(readme.splitlines()) <= 250


def _result(model: str, errors: np.ndarray | None, rmse: list[float], **fields) -> dict:
    """A result JSON as `ded evaluate --json` writes one; ``errors`` (V, 5) per-vehicle squared errors, one target
    per vehicle and anchor frame 10."""
    per_vehicle = None
    if errors is not None:
        vehicles = VehicleErrors.from_targets(errors, np.arange(len(errors)), np.full(len(errors), 10))
        per_vehicle, rmse = vehicles.to_json(), vehicles.rmse.tolist()
    result = {"model": model, "checkpoint": fields.pop("checkpoint", None), "partition": "test", "anchor_stride": 1,
              "split_rule": "paper", "recordings": ["r"], "n_targets": 40, "n_vehicles": 40, "rmse_m": rmse,
              "rmse_ci95_m": [[v - 0.1, v + 0.1] for v in rmse], "nll": None, "coverage95": None,
              "git_commit": "abc1234def", "cache_key": "tinykey", "data_files": ["tiny.txt"], **fields}
    return result if per_vehicle is None else {**result, "per_vehicle": per_vehicle}


@pytest.fixture()
def constructed(tmp_path):
    """A tiny repository: four results on one data set (CV, a clearly better model, one tied with it, one
    written before per-vehicle errors), a latency file, the index."""
    rng = np.random.default_rng(0)
    base = rng.lognormal(0.0, 0.3, size=(40, 1)) * np.linspace(1, 25, 5)  # per-vehicle difficulty
    good = base * rng.uniform(0.9, 1.1, size=(40, 5))
    results = {
        "cv": _result("cv", base * 2.0, []),
        "good": _result("ded", good, [], checkpoint="runs/x/best.pt", nll=2.5, coverage95=[0.9, 0.9, 0.9, 0.9, 0.88]),
        "twin": _result("gbt", good * rng.uniform(0.97, 1.03, size=(40, 5)), [], checkpoint="runs/g/best.pt"),
        "old": _result("vlstm", None, [1.0, 2.0, 3.0, 4.0, 9.0], checkpoint="runs/v/best.pt", nll=5.7),
    }
    del results["old"]["coverage95"]
    (tmp_path / "out").mkdir()
    for name, result in results.items():
        (tmp_path / "out" / f"{name}.json").write_text(json.dumps(result))
    latency = {"git_commit": "feed123", "load_average_start": [1.5, 1.0, 0.5], "cpu_count": 2, "rows": [
        {"agents": 150, "sampler": "M = 8, S = 3", "paths_ms": {"predict": {"median_ms": 33.84}}},
        {"agents": 50, "sampler": "M = 8, S = 3", "paths_ms": {"predict": {"median_ms": 10.0}}}]}
    (tmp_path / "out" / "latency.json").write_text(json.dumps(latency))
    (tmp_path / "out" / "printout.txt").write_text("a comparison\n")
    index = {"datasets": [{
        "name": "Tiny", "data": "Made for the test.", "scenes": "full", "lane_id": "present",
        "results": [{"file": "out/cv.json"},
                    {"file": "out/good.json", "cost": {"file": "out/latency.json", "row": "M = 8, S = 3"}},
                    {"file": "out/twin.json", "label": "GBT (trees)"}, {"file": "out/old.json", "note": "an old budget"}],
        "elsewhere": [{"file": "out/printout.txt", "why": "a bench row whose JSON is elsewhere"}]}],
        "left_out": [{"file": "out/latency.json", "why": "not a result"}]}
    (tmp_path / "index.json").write_text(json.dumps(index))
    return tmp_path


def _row(page: str, label: str) -> list[str]:
    line = next(line for line in page.splitlines() if line.startswith(f"| {label} |"))
    return [cell.strip() for cell in line.strip("|").split("|")]


def test_a_constructed_result_set_gives_verdicts_ratios_costs_and_what_is_missing(constructed):
    out = constructed / "standing.md"
    summary = write_standing(constructed, constructed / "index.json", out, date={"abc1234def": "2026-01-02"}.get)
    page = out.read_text()
    good = _row(page, "ded (x/best.pt)")
    assert good[7] == "best" and good[8] == "2.50" and good[9] == "0.88" and good[10] == "33.8"
    assert good[11] == "`abc1234`" and good[12] == "2026-01-02"
    cv = _row(page, "cv")
    assert cv[7].endswith("above best") and cv[7].startswith("+") and cv[8] == "n/a" and cv[10] == "—"
    assert cv[6] == "1.00" and float(good[6]) == pytest.approx(2 ** -0.5, abs=0.05)  # x CV at 5 s: squared errors halved
    assert _row(page, "GBT (trees)")[7].endswith("tied with best")
    old = _row(page, "vlstm (v/best.pt)")
    assert old[7] == "—" and old[9] == "—" and old[8] == "5.70" and old[5] == "9.00 [8.90, 9.10]"
    assert "- vlstm (v/best.pt): coverage; per-vehicle errors (so no verdict); cost" in page
    assert "No committed result on this data set for: `cv-kalman`, `cslstm`," in page and "`gbt`" not in page
    assert "- cv: cost" in page and "an old budget" in page and "`out/printout.txt`: a bench row" in page
    assert "`latency.json`, row \"M = 8, S = 3\": 33.8 ms, commit `feed123`, load average before 1.5, 1, 0.5 on 2 cores" in page
    assert "Caveats: 40 vehicles, 40 targets (partition test, paper split rule, anchor stride 1); scenes: full" in page
    assert summary == ["- **Tiny** (40 vehicles): best ded (x/best.pt), "
                       f"{float(good[5].split()[0]):.2f} m at 5 s ({good[6]} x CV); tied with it: GBT (trees); "
                       "above it: cv; 1 older row without per-vehicle errors not ranked."]
    assert summary[0] in page
    first = out.read_bytes()
    write_standing(constructed, constructed / "index.json", out, date={"abc1234def": "2026-01-02"}.get)
    assert out.read_bytes() == first  # the same files give the same page


def test_an_unknown_commit_has_no_date_and_says_so(constructed):
    out = constructed / "standing.md"
    write_standing(constructed, constructed / "index.json", out, date=lambda commit: None)
    assert "the commit's date (not in this repository's history)" in out.read_text()


def test_a_bad_index_is_one_error_line_naming_the_file(constructed, capsys):
    index = json.loads((constructed / "index.json").read_text())
    index["datasets"][0]["results"].append({"file": "out/gone.json"})
    (constructed / "bad.json").write_text(json.dumps(index))
    assert main(["standing", "--root", str(constructed), "--index", str(constructed / "bad.json"),
                 "--out", str(constructed / "page.md")]) == 2
    assert "out/gone.json is not a file of the repository" in capsys.readouterr().err
    assert not (constructed / "page.md").exists()
    (constructed / "out" / "gone.json").write_text(json.dumps({"model": "cv"}))
    assert main(["standing", "--root", str(constructed), "--index", str(constructed / "bad.json"),
                 "--out", str(constructed / "page.md")]) == 2
    assert "gone.json: is not a result JSON (no `rmse_m`)" in capsys.readouterr().err
    del index["datasets"][0]["lane_id"]
    (constructed / "bad.json").write_text(json.dumps(index))
    assert main(["standing", "--root", str(constructed), "--index", str(constructed / "bad.json"),
                 "--out", str(constructed / "page.md")]) == 2
    assert "lacks lane_id" in capsys.readouterr().err


def test_five_rmse_values_are_required(constructed, capsys):
    (constructed / "out" / "old.json").write_text(json.dumps({"model": "vlstm", "rmse_m": [1.0, 2.0, 3.0]}))
    assert main(["standing", "--root", str(constructed), "--index", str(constructed / "index.json"),
                 "--out", str(constructed / "page.md")]) == 2
    assert "out/old.json: `rmse_m` must be the five RMSE values" in capsys.readouterr().err


def test_the_verdict_comes_from_the_comparison_and_a_new_outcome_is_printed_as_it_is(constructed, monkeypatch):
    import ded.bench.standing as standing

    def compare(a, b, name_a, name_b):  # a comparison that can also say "too few vehicles"
        return {"difference_m": [0.0] * 4 + [0.5], "difference_ci95_m": [[0.0, 0.0]] * 4 + [[-0.1, 1.2]],
                "verdict": ["tied"] * 4 + ["too few vehicles"]}

    monkeypatch.setattr(standing, "compare_results", compare)
    out = constructed / "standing.md"
    summary = write_standing(constructed, constructed / "index.json", out, date=lambda commit: None)
    assert _row(out.read_text(), "cv")[7] == "+0.50 [-0.10, +1.20] too few vehicles"
    assert "other verdicts: cv (too few vehicles), GBT (trees) (too few vehicles)" in summary[0]
