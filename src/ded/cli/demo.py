"""`ded demo`: the whole job on simulated data in a few minutes."""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from ded.cli.common import format_counts, positive_float, positive_int


def add_parsers(commands) -> None:
    demo = commands.add_parser("demo", help="the whole job on simulated data, in a few minutes")
    demo.add_argument("--out", type=Path, default=Path("demo-out"), help="working folder")
    demo.add_argument("--minutes", type=positive_float, default=15.0, help="simulated minutes")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--train-minutes", type=positive_float, default=3.0, help="DED training budget")
    demo.add_argument("--stride", type=positive_int, default=5, help="test anchor stride (default 5)")
    demo.set_defaults(run=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from ded.data.cache import TrajectoryCache, prepare
    from ded.data.simulator import simulate
    from ded.evaluation.baselines import build_untrained
    from ded.evaluation.evaluate import evaluate, write_result_json
    from ded.models.checkpoint import load_model
    from ded.models.registry import UNTRAINED
    from ded.training.train import plan_run, train

    out: Path = args.out
    started = time.perf_counter()
    print(f"[1/4] simulating {args.minutes:g} minutes of US-101-like traffic with SUMO ...", flush=True)
    paths = simulate(out / "sim", recordings=1, minutes=args.minutes, seed=args.seed)
    print(f"[2/4] preparing {', '.join(p.name for p in paths)} ...", flush=True)
    meta = prepare(paths, out / "cache")
    print(format_counts(meta))
    cache = TrajectoryCache.open(out / "cache")
    print(f"[3/4] training DED (preset ded-demo) for at most {args.train_minutes:g} minutes ...", flush=True)
    shutil.rmtree(out / "ded-run", ignore_errors=True)
    plan = plan_run(out / "cache", out / "ded-run", model="ded", preset="ded-demo",
                    overrides=[f"train.seed={args.seed}", f"train.max_minutes={args.train_minutes:g}"])
    summary = train(plan, progress=False)
    print(f"      {summary['epochs_run']} epochs in {summary['train_seconds']:.0f} s, {summary['parameters']:,} parameters")
    print(f"[4/4] evaluating on the test partition (anchor stride {args.stride}) ...", flush=True)
    models = [(build_untrained(name, cache), None) for name in UNTRAINED]
    models.append((load_model(out / "ded-run" / "best.pt")[0], str(out / "ded-run" / "best.pt")))
    results = []
    for model, checkpoint in models:
        result = evaluate(model, cache, partition="test", stride=args.stride, seed=args.seed, checkpoint=checkpoint,
                          sampler=model.sampler_description())
        write_result_json(result, out / f"results-{model.name}.json")
        results.append(result)
    first = results[0]
    print(
        f"\nRMSE (m) on the simulated test partition: {first['n_targets']:,} targets, {first['n_vehicles']} "
        f"vehicles, anchor stride {args.stride}, seed {args.seed}, commit {first['git_commit'][:12]}"
    )
    print(f"{'model':<12}" + "".join(f"{h:>20}" for h in ("1 s", "2 s", "3 s", "4 s", "5 s")))
    for result in results:
        cells = "".join(
            f"  {v:.2f} [{lo:.2f}, {hi:.2f}]".rjust(20)
            for v, (lo, hi) in zip(result["rmse_m"], result["rmse_ci95_m"], strict=True)
        )
        print(f"{result['model']:<12}{cells}")
    print(
        f"\n[95% intervals: bootstrap over vehicles. DED: a {args.train_minutes:g}-minute demo budget, not a "
        f"result; see docs/results.md.] Results in {out}/; {time.perf_counter() - started:.0f} s in all."
    )
    return 0
