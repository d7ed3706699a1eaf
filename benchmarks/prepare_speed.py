"""Time the reader and `ded prepare`: writes benchmarks/out/prepare_speed.json.

Usage: python benchmarks/prepare_speed.py [FILE ...]
With no FILE, simulates one 15-minute default-scenario recording (needs the `sim` extra) and
times `prepare` on it, plus the reader on the shared real files when they are present.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from ded.data.cache import prepare
from ded.data.readers import read_ngsim
from ded.io import write_result_json
from ded.provenance import provenance

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "ngsim"


def time_file(path: Path, work: Path) -> dict:
    """Reader and prepare wall time for one file (best of 3 for the reader)."""
    reads = []
    for _ in range(3):
        started = time.perf_counter()
        recordings = read_ngsim(path)
        reads.append(time.perf_counter() - started)
    started = time.perf_counter()
    meta = prepare([path], work / f"cache-{path.stem}", force=True)
    prepare_s = time.perf_counter() - started
    return {
        "file": str(path),
        "rows": sum(r.num_rows for r in recordings),
        "vehicles": meta["counts"]["vehicles"],
        "targets_all": meta["counts"]["partitions"]["all"]["targets"],
        "read_s": round(min(reads), 3),
        "prepare_s": round(prepare_s, 3),
    }


def main() -> None:
    out = REPO / "benchmarks" / "out"
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        files = [Path(a) for a in sys.argv[1:]]
        simulated_s = None
        if not files:
            from ded.sim.simulator import simulate

            started = time.perf_counter()
            files = simulate(work / "sim", recordings=1, minutes=15.0, seed=0)
            simulated_s = round(time.perf_counter() - started, 2)
            files += [p for p in sorted(SHARED.glob("us101-*")) if p.suffix in (".txt", ".csv")]
        rows = [time_file(path, work) for path in files]
    report = {"simulate_15min_s": simulated_s, "files": rows, **provenance()}
    write_result_json(report, out / "prepare_speed.json")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
