"""`ded simulate`, `ded prepare`, `ded export-mat`: data in and out."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ded.cli.common import format_counts, positive_float, positive_int


def add_parsers(commands) -> None:
    simulate = commands.add_parser("simulate", help="simulate NGSIM-format highway traffic with SUMO")
    simulate.add_argument("--out", required=True, type=Path, help="folder for the .txt recordings")
    simulate.add_argument("--scenario", default="us101-like", help="scenario name or YAML file")
    simulate.add_argument("--recordings", type=positive_int, default=1)
    simulate.add_argument("--minutes", type=positive_float, default=15.0, help="recorded minutes each")
    simulate.add_argument("--seed", type=int, default=0)
    simulate.add_argument(
        "--noise", action=argparse.BooleanOptionalAction, default=None,
        help="NGSIM-sized position noise (default: as the scenario says)",
    )
    simulate.set_defaults(run=run_simulate)

    prepare = commands.add_parser(
        "prepare", help="raw NGSIM files (or CS-LSTM's TrainSet/ValSet/TestSet.mat) -> a cache of tracks and scenes"
    )
    prepare.add_argument("files", nargs="+", type=Path, metavar="FILE")
    prepare.add_argument("--out", required=True, type=Path, metavar="CACHE")
    prepare.add_argument("--split-rule", choices=("paper", "cslstm"), default="paper")
    prepare.add_argument(
        "--all-locations", action="store_true",
        help="keep every Location of a modern csv (default: the highway benchmark's us-101 and i-80)",
    )
    prepare.add_argument("--force", action="store_true", help="rebuild even if the cache is up to date")
    prepare.set_defaults(run=run_prepare)

    export_mat = commands.add_parser(
        "export-mat", help="write a cache as CS-LSTM's TrainSet.mat / ValSet.mat / TestSet.mat"
    )
    export_mat.add_argument("--data", required=True, type=Path, metavar="CACHE")
    export_mat.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder for the three .mat files")
    export_mat.set_defaults(run=run_export_mat)


def run_simulate(args: argparse.Namespace) -> int:
    from ded.data.simulator import simulate

    started = time.perf_counter()
    paths = simulate(
        args.out, scenario=args.scenario, recordings=args.recordings, minutes=args.minutes,
        seed=args.seed, noise=args.noise,
    )
    for path in paths:
        print(path)
    print(f"simulated {len(paths)} recording(s) in {time.perf_counter() - started:.1f} s")
    return 0


def run_prepare(args: argparse.Namespace) -> int:
    from ded.data.cache import prepare
    from ded.data.readers import BENCHMARK_LOCATIONS

    meta = prepare(
        args.files, args.out, split_rule=args.split_rule,
        locations=None if args.all_locations else BENCHMARK_LOCATIONS, force=args.force,
    )
    state = "up to date, kept" if meta.get("reused") else f"written in {meta['prepare_seconds']:.2f} s"
    print(f"cache {args.out} ({state})")
    print(format_counts(meta))
    return 0


def run_export_mat(args: argparse.Namespace) -> int:
    from ded.data.mat_writer import export_cache_mat

    started = time.perf_counter()
    summary = export_cache_mat(args.data, args.out)
    print(summary.describe())
    print(f"written in {time.perf_counter() - started:.1f} s")
    return 0
