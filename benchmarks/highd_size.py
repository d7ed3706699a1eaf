"""highD's size in highD's layout: simulate, `ded convert --to highd`, repeat to 60 recordings, `ded prepare`.

Usage:
  python benchmarks/highd_size.py [--recordings 60] [--distinct 3] [--minutes 2.0] [--work DIR]
      [--out benchmarks/out/highd-size.json]

highD holds 60 recordings at 25 Hz, about 40 M rows of ``NN_tracks.csv`` in all. ``--distinct``
highD recordings are made from ``ded simulate`` output (seeds 1100, 1101, ...: each seed's two
``--minutes`` recordings written as the two carriageways of one 25 Hz recording, positions
interpolated in time, by ``ded convert --to highd --fps 25 --both-directions``); the 60 are those
repeated (``NN_tracks.csv``, ``NN_tracksMeta.csv`` and ``NN_highway.png`` copied byte for byte,
``NN_recordingMeta.csv`` rewritten with its own id): vehicle ids are only unique inside a recording,
so a copy is a recording of its own to the reader and the cache. ``ded prepare`` of the folder then
runs in a fresh process (``full_size.measure_prepare``: wall clock, peak resident memory, by phase).
Target (issue 24): at most 3 minutes and 2 GB peak resident memory on the 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from full_size import _python, _size_mb  # the same measured process as NGSIM's full size

FIRST_SEED = 1100


def make_recordings(work: Path, recordings: int, distinct: int, minutes: float) -> dict:
    """``recordings`` highD recordings in ``work / "data"`` from ``distinct`` simulated ones; their counts."""
    from ded.data.highd_writer import to_highd
    from ded.data.inputs import read_inputs
    from ded.sim.simulator import simulate

    data = work / "data"
    shutil.rmtree(data, ignore_errors=True)
    began = time.perf_counter()
    sources = []
    for i in range(distinct):
        sources.append(simulate(work / "sim", recordings=2, minutes=minutes, seed=FIRST_SEED + i))
    simulated = time.perf_counter() - began
    began = time.perf_counter()
    base_rows = []
    for i, paths in enumerate(sources):
        (written,) = to_highd(read_inputs(paths), work / "base", fps=25, both_directions=True)
        number = f"{i + 1:02d}"
        for suffix in ("tracks.csv", "tracksMeta.csv", "recordingMeta.csv", "highway.png"):
            (work / "base" / f"01_{suffix}").rename(work / "base" / f"b{number}_{suffix}")
        base_rows.append(written["rows"])
    converted = time.perf_counter() - began
    began = time.perf_counter()
    data.mkdir(parents=True)
    for k in range(recordings):
        base, number = f"b{k % distinct + 1:02d}", f"{k + 1:02d}"
        for suffix in ("tracks.csv", "tracksMeta.csv", "highway.png"):
            shutil.copyfile(work / "base" / f"{base}_{suffix}", data / f"{number}_{suffix}")
        meta = (work / "base" / f"{base}_recordingMeta.csv").read_text().splitlines()
        meta[1] = ",".join([str(k + 1), *meta[1].split(",")[1:]])
        (data / f"{number}_recordingMeta.csv").write_text("\n".join(meta) + "\n")
    copied = time.perf_counter() - began
    rows = sum(base_rows[k % distinct] for k in range(recordings))
    return {"recordings": recordings, "distinct": distinct, "minutes_each_carriageway": minutes,
            "seeds": list(range(FIRST_SEED, FIRST_SEED + distinct)), "tracks_csv_rows": rows,
            "tracks_csv_rows_per_distinct": base_rows, "input_mb": _size_mb(data), "simulate_s": round(simulated, 1),
            "convert_s": round(converted, 1), "copy_s": round(copied, 1)}


def run(recordings: int, distinct: int, minutes: float, work: Path) -> dict:
    from ded.provenance import provenance

    result = make_recordings(work, recordings, distinct, minutes)
    measured = _python("--measure-prepare", str(work / "cache"), str(work / "data"))
    phases = measured["phase_seconds"]
    measured.update({"cache_mb": _size_mb(work / "cache"),
                     "read_source_rows_per_s": round(result["tracks_csv_rows"] / max(phases["read"], 1e-9)),
                     "cache_rows_kept_on_5_hz_grid": measured["rows"]})
    result["prepare"] = measured
    result["targets"] = {"prepare_s_at_most": 180, "peak_rss_mb_at_most": 2048,
                         "met": measured["wall_s"] <= 180 and measured["peak_rss_mb"] <= 2048}
    result.update(provenance())
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recordings", type=int, default=60)
    parser.add_argument("--distinct", type=int, default=3, help="distinct simulated highD recordings (2 sims each)")
    parser.add_argument("--minutes", type=float, default=2.0, help="simulated minutes of each carriageway")
    parser.add_argument("--work", type=Path, help="working folder (default: a temporary one)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/highd-size.json"))
    args = parser.parse_args()
    from ded.io import write_result_json

    with tempfile.TemporaryDirectory() as temporary:
        work = args.work or Path(temporary)
        work.mkdir(parents=True, exist_ok=True)
        result = run(args.recordings, args.distinct, args.minutes, work)
    write_result_json(result, args.out)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    sys.exit(main())
