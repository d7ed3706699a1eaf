"""`ded bench`: the paper's tables I-III on one cache, one budget and seed (resumable)."""

from __future__ import annotations

import argparse
import shlex
import time
from pathlib import Path

from ded.cli.common import positive_float, positive_int


def add_parsers(commands) -> None:
    bench = commands.add_parser(
        "bench", help="the paper's tables I-III: every model, one cache, one budget and seed (resumable)"
    )
    bench.add_argument("--data", required=True, type=Path, metavar="CACHE")
    bench.add_argument("--out", required=True, type=Path, metavar="DIR", help="runs and per-model results (kept)")
    bench.add_argument("--name", required=True, help="the section's name in the results file, e.g. real-partial")
    bench.add_argument("--minutes-per-model", type=positive_float, default=5.0, help="training budget (default 5)")
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--test-stride", type=positive_int, default=1, help="test anchor stride (default 1)")
    bench.add_argument("--ddpm-stride", type=positive_int, default=20,
                       help="test anchor stride of the DDPM (all steps) vs DDIM subsample (default 20)")
    bench.add_argument("--models", nargs="+", metavar="MODEL", help="a subset of the entries (default: all)")
    bench.add_argument("--results", type=Path, default=Path("docs/results.md"),
                       help="markdown file whose bench:NAME section is (re)written (default docs/results.md)")
    bench.add_argument("--quick", action="store_true", help="the whole pipeline on a tiny budget (a check, not a result)")
    bench.set_defaults(run=run_bench_command)


def run_bench_command(args: argparse.Namespace) -> int:
    from ded.bench import ENTRY_NAMES, BenchSettings, run_bench

    words = ["ded", "bench", "--data", str(args.data), "--out", str(args.out), "--name", args.name]
    if args.quick:
        words.append("--quick")
    else:
        words += ["--minutes-per-model", f"{args.minutes_per_model:g}"]
    # the command that makes every table (a --models subset only runs part of it)
    words += ["--seed", str(args.seed), "--test-stride", str(args.test_stride), "--ddpm-stride", str(args.ddpm_stride)]
    quick = {"latency_agents": 20, "latency_repeats": 1, "bootstrap": 100} if args.quick else {}
    settings = BenchSettings(
        data=args.data, out=args.out, name=args.name, minutes_per_model=args.minutes_per_model, seed=args.seed,
        test_stride=args.test_stride, ddpm_stride=args.ddpm_stride, models=tuple(args.models or ENTRY_NAMES),
        results=args.results, quick=args.quick, command=shlex.join(words), **quick,
    )
    started = time.perf_counter()
    records = run_bench(settings, log=lambda text: print(text, flush=True))
    print(f"{len(records)} entries in {time.perf_counter() - started:.0f} s; tables in {args.out / 'tables.md'}"
          + (f" and section bench:{args.name} of {args.results}" if args.results else ""))
    return 0
