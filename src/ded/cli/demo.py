"""`ded demo`: the product on simulated traffic in about a minute: the shipped model beside the
constant-velocity baselines, the table, a scene figure and a replay (``--train``: train DED first)."""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from ded.cli.common import format_counts, positive_float, positive_int
from ded.data.seeds import DEMO_SEED, EVALUATION_SEED_START, is_evaluation_seed


def add_parsers(commands) -> None:
    demo = commands.add_parser("demo", help="the shipped model on simulated traffic: a table, a figure, a replay")
    demo.add_argument("--out", type=Path, default=Path("demo-out"), help="working folder")
    demo.add_argument("--minutes", type=positive_float, default=5.0, help="simulated minutes (default 5)")
    demo.add_argument("--seed", type=int, default=DEMO_SEED,
                      help=f"the simulation's seed (default {DEMO_SEED}; seeds from {EVALUATION_SEED_START} up are "
                           "kept for evaluation: the shipped model was pretrained on lower ones)")
    demo.add_argument("--stride", type=positive_int, default=5, help="anchor stride of the table (default 5)")
    demo.add_argument("--train", action="store_true",
                      help="train a DED from scratch on the simulated train partition instead (15 simulated "
                           "minutes by default, scored on its test partition)")
    demo.add_argument("--train-minutes", type=positive_float, default=3.0, help="with --train: DED's training budget")
    demo.add_argument("--no-figures", action="store_true", help="skip the scene figure and the replay")
    demo.add_argument("--layout", choices=("ngsim", "highd"), default="ngsim",
                      help="highd: simulate two recordings, write them as one 25 Hz highD recording (both carriageways, "
                           "`ded convert --to highd`) and run the pipeline on those files")
    demo.set_defaults(run=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from ded.data.cache import TrajectoryCache, prepare
    from ded.evaluation.evaluate import evaluate
    from ded.evaluation.untrained import build_untrained
    from ded.io import write_result_json
    from ded.models.checkpoint import load_model
    from ded.models.registry import UNTRAINED
    from ded.models.shipped import pretraining_seeds, shipped_card, shipped_checkpoint
    from ded.sim.simulator import simulate

    out: Path = args.out
    started = time.perf_counter()
    minutes = 15.0 if args.train and args.minutes == 5.0 else args.minutes
    highd = args.layout == "highd"
    recordings = 2 if highd else 1
    print(f"[1/4] simulating {recordings} x {minutes:g} minutes of US-101-like traffic with SUMO (seed {args.seed}) ...",
          flush=True)
    paths = simulate(out / "sim", recordings=recordings, minutes=minutes, seed=args.seed)
    if highd:
        paths = _as_highd(paths, out / "highd" / "data")
    print(f"[2/4] preparing {', '.join(p.name for p in paths)} ...", flush=True)
    meta = prepare(paths, out / "cache")
    print(format_counts(meta))
    cache = TrajectoryCache.open(out / "cache")
    if args.train:
        from ded.training.train import plan_run, train

        print(f"[3/4] training DED (preset ded-demo) for at most {args.train_minutes:g} minutes ...", flush=True)
        shutil.rmtree(out / "ded-run", ignore_errors=True)
        plan = plan_run(out / "cache", out / "ded-run", model="ded", preset="ded-demo",
                        overrides=[f"train.seed={args.seed}", f"train.max_minutes={args.train_minutes:g}"])
        summary = train(plan, progress=False)
        print(f"      {summary['epochs_run']} epochs in {summary['train_seconds']:.0f} s, "
              f"{summary['parameters']:,} parameters")
        checkpoint, partition = out / "ded-run" / "best.pt", "test"
        where = "the simulated test partition"
    else:
        checkpoint, partition = shipped_checkpoint(), "all"
        card = shipped_card()
        print(f"[3/4] the shipped model ({card.get('name', checkpoint.stem)}: pretrained on simulated US-101-like "
              "traffic, then fine-tuned on real NGSIM US-101) ...", flush=True)
        if args.seed in pretraining_seeds(card):
            seen = "the shipped model was pretrained on the train partition of this seed's recordings: not unseen"
        elif is_evaluation_seed(args.seed):
            seen = f"kept for evaluation (seeds from {EVALUATION_SEED_START} up): never in the shipped model's pretraining"
        else:
            seen = "not among the seeds the shipped model was pretrained on"
        print(f"      seed {args.seed}: {seen}", flush=True)
        where = "the whole simulated recording"
    ded, _ = load_model(checkpoint)
    print(f"[4/4] evaluating on {where}, anchor stride {args.stride} ...", flush=True)
    results = []
    for model, source in [*((build_untrained(name, cache), None) for name in UNTRAINED), (ded, str(checkpoint))]:
        result = evaluate(model, cache, partition=partition, stride=args.stride, seed=args.seed, checkpoint=source,
                          command="demo")
        write_result_json(result, out / f"results-{model.name}.json")
        results.append(result)
    first = results[0]
    print(f"\nRMSE (m) on {where}: {first['n_targets']:,} targets, {first['n_vehicles']} vehicles, anchor stride "
          f"{args.stride}, seed {args.seed}, commit {first['git_commit'][:12]}")
    print(f"{'model':<12}" + "".join(f"{h:>20}" for h in ("1 s", "2 s", "3 s", "4 s", "5 s")))
    for result in results:
        cells = "".join(f"  {v:.2f} [{lo:.2f}, {hi:.2f}]".rjust(20)
                        for v, (lo, hi) in zip(result["rmse_m"], result["rmse_ci95_m"], strict=True))
        print(f"{result['model']:<12}{cells}")
    if not args.no_figures:
        from ded.viz.replay import plot_replay
        from ded.viz.scene import plot_scene

        scene = plot_scene(cache, out / "scene.png", ded, seed=args.seed)
        from ded.units import frames_per_step

        # one animation frame per protocol step (0.2 s: 2 frames at 10 Hz, 5 at 25 Hz)
        every = frames_per_step(cache.frame_rates_hz[0])
        replay = plot_replay(cache, out / "replay.gif", ded, seconds=6.0, every=every, seed=args.seed)
        print(f"\nfigures: {scene} (one anchor frame, every agent's modes) and {replay['path']} (6 s re-predicted "
              f"every 0.2 s; prediction per frame median {replay['predict_ms_median']:.0f} ms)")
    budget = f"a {args.train_minutes:g}-minute demo budget, not a result" if args.train else \
        "the shipped model, its real-data figures in docs/results.md"
    print(f"\n[95% intervals: bootstrap over vehicles. DED: {budget}.] Results in {out}/; "
          f"{time.perf_counter() - started:.0f} s in all.")
    return 0


def _as_highd(paths: list[Path], folder: Path) -> list[Path]:
    """The simulated recordings as one 25 Hz highD recording, the second on the upper carriageway."""
    from ded.data.highd_writer import to_highd
    from ded.data.inputs import read_inputs

    written = to_highd(read_inputs(paths), folder, fps=25, both_directions=True)
    print(f"      written in highD's layout: {folder}/01_tracks.csv ({written[0]['rows']:,} rows at 25 Hz, "
          f"{written[0]['vehicles']:,} tracks, drivingDirection 1 and 2) with its tracksMeta, recordingMeta and "
          "highway.png", flush=True)
    return [folder / f"{item['number']:02d}_tracks.csv" for item in written]
