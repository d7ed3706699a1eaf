"""The full NGSIM's size, both layouts: simulate, convert, `ded prepare` each form, train on the cache.

Usage:
  python benchmarks/full_size.py [--recordings 10] [--minutes 15.3] [--other 2] [--other-minutes 5]
      [--train-steps 20] [--work DIR [--reuse-recordings]] [--out benchmarks/out/full-size.json]

NGSIM's six highway recordings hold about 11.8 M rows; ``--recordings`` x ``--minutes`` of the default
scenario (seed 0) make as many. They are prepared (1) as the classic ``.txt`` files and (2) as one
modern csv in the public export's 25-column layout (``ded convert``), which also holds ``--other``
recordings (seed 1) under ``Location`` ``lankershim`` that ``prepare`` skips by default, as it skips
the export's arterial sites. Each ``ded prepare`` runs in a fresh process that reports its wall
clock, its peak resident memory (``ru_maxrss``), the peak of each phase (read: parsing the files into
recordings; build: splitting and indexing; write: the arrays to disk; VmRSS sampled every 20 ms) and
the cache's own phase times: reading (rows per second) and building samples (rows per second). Then ``ded train`` runs ``--train-steps`` steps of
DED on the classic cache in a fresh process, whose peak resident memory (and, at its end, the
anonymous and the file-backed part: the cache's pages are file-backed) shows that training reads the
cache by memory map, not whole. Targets (issue 12): at most 30 s (classic) and 45 s (csv) for
``prepare``, at most 2 GB peak resident memory for either, on the 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def measure_prepare(out: str, *files: str) -> dict:
    """In a fresh process (``--measure-prepare``): ``prepare`` with resident memory sampled every 20 ms
    and at each phase's start and end, by phase (``prepare``'s ``on_phase`` hook)."""
    import threading

    from ded.data.cache import prepare
    from ded.io import peak_resident_mb, resident_mb

    phase, peaks = ["read"], {}

    def note() -> None:
        peaks[phase[0]] = max(peaks.get(phase[0], 0.0), resident_mb())

    def sample() -> None:  # what bounds the peak
        while True:
            note()
            time.sleep(0.02)

    def enter(name: str) -> None:  # a phase is sampled at its start and end too, however short
        note()
        phase[0] = name
        note()

    threading.Thread(target=sample, daemon=True).start()
    started = time.perf_counter()
    meta = prepare([Path(p) for p in files], out, force=True, on_phase=enter)
    note()
    return {"wall_s": round(time.perf_counter() - started, 2), "rows": meta["counts"]["rows"],
            "recordings": len(meta["recordings"]), "phase_seconds": meta["phase_seconds"],
            "phase_peak_rss_mb": {k: round(v, 1) for k, v in peaks.items()}, "peak_rss_mb": round(peak_resident_mb(), 1)}


def measure_train(cache: str, run_folder: str, steps: str) -> dict:
    """In a fresh process (``--measure-train``): ``steps`` steps of DED on the cache, and where its
    resident memory is at the end (anonymous against file-backed: the cache is memory-mapped)."""
    from ded.io import peak_resident_mb, resident_mb
    from ded.training.config import TrainBudget
    from ded.training.train import plan_run, train

    plan = plan_run(cache, run_folder, model="ded", train_block="sim", overrides=["train.threads=1"],
                    budget=TrainBudget(max_steps=int(steps), val_every_steps=int(steps), val_max_scenes=16))
    summary = train(plan, progress=False)
    status = resident_mb("RssAnon", "RssFile")
    return {"steps": summary["optimiser_steps"], "train_scenes": summary["train_scenes"],
            "train_s": summary["train_seconds"], "peak_rss_mb": round(peak_resident_mb(), 1),
            "end_anonymous_mb": round(status["RssAnon"], 1), "end_file_backed_mb": round(status["RssFile"], 1)}


MEASURED = {"--measure-prepare": measure_prepare, "--measure-train": measure_train}


def _python(mode: str, *args: str) -> dict:
    """``mode``'s measurement in a fresh Python process (its own peak memory), as JSON on its last line."""
    done = subprocess.run([sys.executable, __file__, mode, *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"a measured process failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _size_mb(folder: Path) -> float:
    return round(sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 2**20, 1)


def _synthetic(folder: Path, recordings: int, minutes: float, seed: int) -> list[Path]:
    """Recordings without SUMO (``write_synthetic_recording``): for the short form in the tests."""
    from ded.data.synthetic import write_synthetic_recording

    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"synthetic-seed{seed}-rec{i}.txt" for i in range(recordings)]
    for i, path in enumerate(paths):
        write_synthetic_recording(path, minutes=minutes, seed=1000 * seed + i,
                                  time_offset_ms=1_000_000_000_000 + 3_600_000 * (1000 * seed + i))
    return paths


REUSED: list[str] = []  # the folders whose recordings were kept


def _simulated(folder: Path, recordings: int, minutes: float, seed: int, reuse: bool) -> list[Path]:
    """``ded simulate``'s recordings; with ``reuse``, those already in ``folder`` under the names it gives
    are kept (a recording depends only on the scenario, the seed, its index and the minutes: the caller
    vouches for the minutes) and only the missing ones are simulated."""
    from ded.sim.simulator import load_scenario, recording_path, simulate

    scenario = load_scenario("us101-like")
    paths = [recording_path(folder, scenario, seed, i) for i in range(recordings)]
    if reuse and all(p.is_file() for p in paths):
        REUSED.append(folder.name)
        return paths
    return simulate(folder, recordings=recordings, minutes=minutes, seed=seed)


def run(recordings: int, minutes: float, other: int, other_minutes: float, train_steps: int, work: Path,
        synthetic: bool = False, reuse: bool = False) -> dict:
    from ded.data.convert import to_modern_csv
    from ded.provenance import provenance

    began = time.perf_counter()
    if synthetic:
        main = _synthetic(work / "sim", recordings, minutes, seed=0)
        arterial = _synthetic(work / "other", other, other_minutes, seed=1)
    else:
        main = _simulated(work / "sim", recordings, minutes, seed=0, reuse=reuse)
        arterial = _simulated(work / "other", other, other_minutes, seed=1, reuse=reuse) if other else []
    simulated = time.perf_counter() - began
    began = time.perf_counter()
    csv = work / "ngsim-like-export.csv"
    csv_rows = to_modern_csv([*main, *arterial], csv, ["us-101"] * len(main) + ["lankershim"] * len(arterial))
    converted = time.perf_counter() - began
    result: dict = {"recordings": recordings, "minutes": minutes, "source": "synthetic" if synthetic else "ded simulate",
                    "simulate_s": round(simulated, 1), "recordings_reused": list(REUSED), "convert_s": round(converted, 1), "csv_rows": csv_rows,
                    **provenance()}
    forms = {"classic": (main, sum(p.stat().st_size for p in main)), "csv": ([csv], csv.stat().st_size)}
    for name, (files, size) in forms.items():
        cache = work / f"cache-{name}"
        measured = _python("--measure-prepare", str(cache), *map(str, files))
        phases = measured["phase_seconds"]
        measured.update({
            "input_mb": round(size / 2**20, 1), "cache_mb": _size_mb(cache),
            "read_rows_per_s": round(measured["rows"] / max(phases["read"], 1e-9)),
            "build_rows_per_s": round(measured["rows"] / max(phases["build"], 1e-9)),
        })
        result[f"prepare_{name}"] = measured
    result["other_location_rows_skipped"] = csv_rows - result["prepare_csv"]["rows"]
    if train_steps > 0:
        shutil.rmtree(work / "run", ignore_errors=True)  # an earlier run's, with --work
        trained = _python("--measure-train", str(work / "cache-classic"), str(work / "run"), str(train_steps))
        trained["cache_mb"] = result["prepare_classic"]["cache_mb"]
        result["train"] = trained
    return result


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] in MEASURED:  # a measured process started by _python
        print(json.dumps(MEASURED[sys.argv[1]](*sys.argv[2:])))
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recordings", type=int, default=10)
    parser.add_argument("--minutes", type=float, default=15.3)
    parser.add_argument("--other", type=int, default=2, help="recordings at another location (csv only)")
    parser.add_argument("--other-minutes", type=float, default=5.0)
    parser.add_argument("--train-steps", type=int, default=20)
    parser.add_argument("--work", type=Path, help="working folder (default: a temporary one)")
    parser.add_argument("--reuse-recordings", action="store_true",
                        help="keep the simulated recordings already in WORK (made with the same --minutes)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/full-size.json"))
    args = parser.parse_args()
    from ded.io import write_result_json

    with tempfile.TemporaryDirectory() as temporary:
        work = args.work or Path(temporary)
        work.mkdir(parents=True, exist_ok=True)
        result = run(args.recordings, args.minutes, args.other, args.other_minutes, args.train_steps, work,
                     reuse=args.reuse_recordings)
    write_result_json(result, args.out)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
