"""Zero-shot transfer from simulated to real traffic: CS-LSTM trained on each simulator version.

For each scenario version, two 15-minute recordings (seed 0) are simulated and prepared, CS-LSTM
(preset cslstm-cpu, the `sim` train block) is trained on their train partition for the same number
of optimiser steps and selected on their own val partition, and the selected checkpoint is scored on
the real val partition of the shared partial csv, which it never saw; CV and CV-Kalman are scored
on the same targets. Writes WORK/zero-shot.json and WORK/zero-shot.md.

Usage:
  python benchmarks/zero_shot.py --work DIR [--steps 3000] [--report-only]

``--report-only`` only reads WORK/results/*.json (made by an earlier run) and writes the table.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

from ded.io import write_result_json
from ded.provenance import provenance

REPO = Path(__file__).resolve().parents[1]
PARTIAL_CSV = REPO.parent / "shared" / "data" / "ngsim" / "us101-0750am-0805am-partial.csv"
VERSIONS = {"v1": "us101-like-v1", "v2": "us101-like-v2"}  # the default is now version 3 (issue 29)
DED = [sys.executable, "-m", "ded.cli"]


def run(words: list[str], log: Path) -> None:
    print("$ " + shlex.join(words), flush=True)
    with log.open("w") as handle:
        subprocess.run(words, check=True, stdout=handle, stderr=subprocess.STDOUT)


def experiment(work: Path, steps: int) -> None:
    (work / "logs").mkdir(parents=True, exist_ok=True)
    (work / "results").mkdir(exist_ok=True)
    run([*DED, "prepare", str(PARTIAL_CSV), "--out", str(work / "real-partial")], work / "logs" / "prepare-real.log")
    for version, scenario in VERSIONS.items():
        sim = work / f"sim-{version}"
        run([*DED, "simulate", "--out", str(sim), "--scenario", scenario, "--recordings", "2", "--minutes", "15",
             "--seed", "0"], work / "logs" / f"simulate-{version}.log")
        run([*DED, "prepare", *sorted(str(p) for p in sim.glob("*.txt")), "--out", str(work / f"cache-{version}")],
            work / "logs" / f"prepare-{version}.log")
    trainings = []
    for version in VERSIONS:  # the two trainings run side by side, one thread each (train block `sim`)
        words = [*DED, "train", "--data", str(work / f"cache-{version}"), "--model", "cslstm", "--out",
                 str(work / "runs" / f"cslstm-{version}"), "--no-progress", "--set", f"train.max_steps={steps}",
                 "--set", "train.max_minutes=0", "--set", "train.patience=100", "--set", "train.seed=0"]
        print("$ " + shlex.join(words), flush=True)
        trainings.append(subprocess.Popen(words, stdout=(work / "logs" / f"train-{version}.log").open("w"),
                                          stderr=subprocess.STDOUT))
    if any(p.wait() != 0 for p in trainings):
        raise SystemExit("a training failed; see WORK/logs/train-*.log")
    for version in VERSIONS:
        run([*DED, "evaluate", "--data", str(work / "real-partial"), "--checkpoint",
             str(work / "runs" / f"cslstm-{version}" / "best.pt"), "--split", "val", "--json",
             str(work / "results" / f"cslstm-{version}-real-val.json")], work / "logs" / f"eval-{version}.log")
    for model in ("cv", "cv-kalman"):
        run([*DED, "evaluate", "--data", str(work / "real-partial"), "--model", model, "--split", "val", "--json",
             str(work / "results" / f"{model}-real-val.json")], work / "logs" / f"eval-{model}.log")


def report(work: Path, steps: int) -> str:
    rows = [("CV", "cv-real-val"), ("CV-Kalman", "cv-kalman-real-val"),
            ("CS-LSTM trained on simulator v1", "cslstm-v1-real-val"),
            ("CS-LSTM trained on simulator v2", "cslstm-v2-real-val")]
    results = {name: json.loads((work / "results" / f"{name}.json").read_text()) for _, name in rows}
    cv = results["cv-real-val"]["rmse_m"]
    summaries = {v: json.loads((work / "runs" / f"cslstm-{v}" / "train-summary.json").read_text()) for v in VERSIONS}
    first = results["cv-real-val"]
    lines = [
        f"Real val partition of the partial csv (paper rule), anchor stride 1: {first['n_targets']:,} targets from "
        f"{first['n_vehicles']} vehicles, seed 0; CS-LSTM trained for {steps:,} optimiser steps (batch 8 scenes) on "
        "two 15-minute recordings of each version, selected on that version's own simulated val, no real data.",
        "",
        "| model | RMSE 1 / 2 / 3 / 4 / 5 s (m) | 95 % CI at 5 s | vs CV at 5 s | at most CV at every horizon | NLL |",
        "| --- | --- | --- | ---: | --- | ---: |",
    ]
    for label, name in rows:
        r = results[name]
        rmse, (lo, hi) = r["rmse_m"], r["rmse_ci95_m"][-1]
        below = all(a <= b for a, b in zip(rmse, cv, strict=True))
        nll = r.get("nll")
        lines.append(f"| {label} | {' / '.join(f'{v:.2f}' for v in rmse)} | [{lo:.2f}, {hi:.2f}] | "
                     f"{rmse[-1] / cv[-1]:.3f} | {'yes' if below else 'no'} | "
                     f"{f'{nll:.2f}' if isinstance(nll, (int, float)) else '-'} |")
    lines += ["", "Training: " + "; ".join(
        f"{v}: {s.get('optimiser_steps', '?'):,} steps, {s['epochs_run']} epochs, {s['train_seconds']:.0f} s, best "
        f"simulated val RMSE at 5 s {s['best_val_rmse_5s_m']:.2f} m (CV there {s['cv_val_rmse_m'][-1]:.2f} m)"
        for v, s in summaries.items()) + "."]
    commits = sorted({r["git_commit"][:12] for r in results.values()})
    lines += ["", f"Commit{'s' if len(commits) > 1 else ''}: {', '.join(f'`{c}`' for c in commits)}."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True, help="working folder (outside the repository)")
    parser.add_argument("--steps", type=int, default=3000, help="optimiser steps per training (default 3000)")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    if not args.report_only:
        experiment(args.work, args.steps)
    text = report(args.work, args.steps)
    (args.work / "zero-shot.md").write_text(text)
    write_result_json({"command": shlex.join(sys.argv), "steps": args.steps, "table": text, **provenance()},
                      args.work / "zero-shot.json")
    print(text)


if __name__ == "__main__":
    main()
