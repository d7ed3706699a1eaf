"""The `ded` command line: simulate, prepare, evaluate, demo (DESIGN, "The command line")."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from ded import __version__
from ded.errors import DedError

BASELINE_MODELS = ("cv", "cv-kalman")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="ded", description="Multi-agent highway trajectory prediction (Denoised Endpoint Distribution)."
    )
    parser.add_argument("--version", action="version", version=f"ded {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    simulate = commands.add_parser("simulate", help="simulate NGSIM-format highway traffic with SUMO")
    simulate.add_argument("--out", required=True, type=Path, help="folder for the .txt recordings")
    simulate.add_argument("--scenario", default="us101-like", help="scenario name or YAML file")
    simulate.add_argument("--recordings", type=_positive_int, default=1)
    simulate.add_argument("--minutes", type=_positive_float, default=15.0, help="recorded minutes each")
    simulate.add_argument("--seed", type=int, default=0)
    simulate.add_argument(
        "--noise", action=argparse.BooleanOptionalAction, default=None,
        help="NGSIM-sized position noise (default: as the scenario says)",
    )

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

    evaluate = commands.add_parser("evaluate", help="score a model on a partition of a cache")
    evaluate.add_argument("--data", required=True, type=Path, metavar="CACHE")
    source = evaluate.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", choices=BASELINE_MODELS, help="an untrained baseline")
    source.add_argument("--checkpoint", type=Path, metavar="CKPT", help="a model trained by `ded train`")
    evaluate.add_argument("--samples", type=_positive_int, help="ED samples per agent M (default: the config's)")
    evaluate.add_argument("--steps", type=_positive_int, help="DDIM sampling steps S (default: the config's)")
    evaluate.add_argument("--split", choices=("train", "val", "test", "all"), default="test")
    evaluate.add_argument("--stride", type=_positive_int, default=1, help="anchor stride (default 1)")
    evaluate.add_argument("--export", type=Path, metavar="FILE", help="predictions, .csv or .parquet")
    evaluate.add_argument("--json", type=Path, metavar="FILE", help="write the metrics JSON here")
    evaluate.add_argument("--batch-size", type=_positive_int, default=16, help="scenes per batch")
    evaluate.add_argument("--seed", type=int, default=0)
    evaluate.add_argument("--bootstrap", type=_positive_int, default=1000, help="bootstrap resamples")

    train = commands.add_parser("train", help="train DED or a learned baseline on train, select on val")
    train.add_argument("--data", required=True, type=Path, metavar="CACHE")
    train.add_argument("--model", choices=("ded", "vlstm", "cslstm", "cslstm-m", "pecnet", "mid"), default="ded")
    train.add_argument("--config", help="YAML file or preset (default: MODEL-cpu; with --resume, the run's own)")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config value, e.g. --set model.num_modes=3 (repeatable)")
    train.add_argument("--out", required=True, type=Path, metavar="RUN")
    budget = train.add_mutually_exclusive_group()
    budget.add_argument("--max-epochs", type=_positive_int)
    budget.add_argument("--max-minutes", type=_positive_float)
    train.add_argument("--resume", action="store_true", help="continue RUN from its last epoch")
    train.add_argument("--init-from", type=Path, metavar="CKPT",
                       help="start from this checkpoint's weights (fine-tuning); its model config is kept")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")

    predict = commands.add_parser("predict", help="predict every agent with a full history in raw NGSIM files")
    predict.add_argument("files", nargs="+", type=Path, metavar="FILE")
    predict.add_argument("--checkpoint", required=True, type=Path, metavar="CKPT")
    predict.add_argument("--out", required=True, type=Path, metavar="F", help=".csv or .parquet")
    predict.add_argument("--stride", type=_positive_int, default=1, help="anchor stride (default 1)")
    predict.add_argument("--samples", type=_positive_int, help="ED samples per agent M")
    predict.add_argument("--steps", type=_positive_int, help="DDIM sampling steps S")
    predict.add_argument("--batch-size", type=_positive_int, default=16, help="scenes per batch")
    predict.add_argument("--seed", type=int, default=0)
    predict.add_argument("--all-locations", action="store_true")

    export_mat = commands.add_parser(
        "export-mat", help="write a cache as CS-LSTM's TrainSet.mat / ValSet.mat / TestSet.mat"
    )
    export_mat.add_argument("--data", required=True, type=Path, metavar="CACHE")
    export_mat.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder for the three .mat files")

    bench = commands.add_parser(
        "bench", help="the paper's tables I-III: every model, one cache, one budget and seed (resumable)"
    )
    bench.add_argument("--data", required=True, type=Path, metavar="CACHE")
    bench.add_argument("--out", required=True, type=Path, metavar="DIR", help="runs and per-model results (kept)")
    bench.add_argument("--name", required=True, help="the section's name in the results file, e.g. real-partial")
    bench.add_argument("--minutes-per-model", type=_positive_float, default=5.0, help="training budget (default 5)")
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--test-stride", type=_positive_int, default=1, help="test anchor stride (default 1)")
    bench.add_argument("--ddpm-stride", type=_positive_int, default=20,
                       help="test anchor stride of the DDPM (all steps) vs DDIM subsample (default 20)")
    bench.add_argument("--models", nargs="+", metavar="MODEL", help="a subset of the entries (default: all)")
    bench.add_argument("--results", type=Path, default=Path("docs/results.md"),
                       help="markdown file whose bench:NAME section is (re)written (default docs/results.md)")
    bench.add_argument("--quick", action="store_true", help="the whole pipeline on a tiny budget (a check, not a result)")

    demo = commands.add_parser("demo", help="the whole job on simulated data, in a few minutes")
    demo.add_argument("--out", type=Path, default=Path("demo-out"), help="working folder")
    demo.add_argument("--minutes", type=_positive_float, default=15.0, help="simulated minutes")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--train-minutes", type=_positive_float, default=3.0, help="DED training budget")
    demo.add_argument("--stride", type=_positive_int, default=5, help="test anchor stride (default 5)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `ded` console script; user errors exit with status 2 and no traceback."""
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except DedError as error:
        print(f"ded {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ded {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as error:
        if isinstance(error, BrokenPipeError):  # `ded ... | head`: the reader left; not an error of ours
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        where = f"{error.filename}: " if error.filename else ""
        print(f"ded {args.command}: error: {where}{error.strerror or error}", file=sys.stderr)
        return 2


def _simulate(args: argparse.Namespace) -> int:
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


def format_counts(meta: dict) -> str:
    """The counts of a prepared cache as a small table."""
    counts = meta["counts"]
    lines = [
        f"recordings {counts['recordings']} | rows {counts['rows']:,} | vehicles {counts['vehicles']:,} | "
        f"segments {counts['segments']:,} ({counts['segment_splits']} splits at frame gaps) | "
        f"split rule {meta['split_rule']}",
        f"{'partition':<10}{'vehicles':>10}{'segments':>10}{'anchors':>10}{'targets':>12}",
    ]
    for name, row in counts["partitions"].items():
        lines.append(
            f"{name:<10}{row['vehicles']:>10,}{row['segments']:>10,}{row['anchors']:>10,}{row['targets']:>12,}"
        )
    return "\n".join(lines)


def _prepare(args: argparse.Namespace) -> int:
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


def build_baseline(name: str, cache):
    """A baseline model, fitted on the train partition of ``cache`` where it has parameters."""
    from ded.models.baselines.cv import ConstantVelocity

    if name == "cv":
        return ConstantVelocity()
    if name == "cv-kalman":
        from ded.data.scenes import SceneDataset, scene_loader
        from ded.models.baselines.cv_kalman import CVKalman

        train = SceneDataset(cache, partition="train", stride=5)
        if len(train) == 0:
            raise DedError(f"{cache.root}: the train partition has no targets to fit cv-kalman on.")
        return CVKalman.fit(scene_loader(train, batch_size=32), partition="train")
    raise DedError(f"unknown model {name!r}; expected one of {', '.join(BASELINE_MODELS)}.")


def check_output_file(path: Path | None, flag: str, suffixes: tuple[str, ...]) -> None:
    """Fail before the work, not after it: an output path must be a writable file of a known kind."""
    if path is None:
        return
    if path.suffix.lower() not in suffixes:
        raise DedError(f"{path}: {flag} must end in {' or '.join(suffixes)}.")
    if path.is_dir():
        raise DedError(f"{path}: {flag} names a folder; give a file name.")
    parent = path.parent if str(path.parent) else Path(".")
    existing = next((p for p in (parent, *parent.parents) if p.exists()), Path("."))
    if not existing.is_dir() or not os.access(existing, os.W_OK):
        raise DedError(f"{path}: {flag} cannot be written ({existing} is not a writable folder).")


def _evaluate(args: argparse.Namespace) -> int:
    from ded.data.cache import TrajectoryCache
    from ded.evaluation.evaluate import evaluate, format_result, write_result_json

    check_output_file(args.json, "--json", (".json",))
    check_output_file(args.export, "--export", (".csv", ".parquet"))
    cache = TrajectoryCache.open(args.data)
    if args.checkpoint is not None:
        model, sampler = load_trained(args.checkpoint, args.samples, args.steps)
    else:
        model, sampler = build_baseline(args.model, cache), None
    result = evaluate(
        model, cache, partition=args.split, stride=args.stride, batch_size=args.batch_size,
        export=args.export, n_boot=args.bootstrap, seed=args.seed, progress=sys.stderr.isatty(),
        checkpoint=str(args.checkpoint) if args.checkpoint else None, sampler=sampler,
    )
    print(format_result(result))
    if result["model_details"]:
        print("model: " + json.dumps(result["model_details"]))
    if args.export:
        print(f"predictions: {args.export} ({result['export']['rows']:,} rows)")
    if args.json:
        write_result_json(result, args.json)
        print(f"metrics JSON: {args.json}")
    return 0


def load_trained(checkpoint: Path, samples: int | None, steps: int | None):
    """A trained model and its sampler settings, with --samples / --steps applied."""
    from dataclasses import replace

    from ded.training.train import load_model

    model, _ = load_model(checkpoint)
    diffusion = getattr(model.config, "diffusion", None)
    if diffusion is None:  # a model without diffusion has no sampler settings
        if samples is not None or steps is not None:
            raise DedError(f"{checkpoint}: this {model.name} model has no diffusion sampler; drop --samples/--steps.")
        return model, None
    if samples is not None or steps is not None:
        if steps is not None and steps > diffusion.diffusion_steps:
            raise DedError(f"--steps {steps} exceeds the model's diffusion_steps ({diffusion.diffusion_steps}).")
        model.set_sampler(replace(diffusion, num_samples=samples or diffusion.num_samples,
                                  sample_steps=steps or diffusion.sample_steps))
    return model, model.describe()["sampler"]


def _train(args: argparse.Namespace) -> int:
    from ded.config import load_config, to_dict
    from ded.models.registry import architecture
    from ded.training.checkpoint import load_checkpoint
    from ded.training.train import train

    arch = architecture(args.model)
    source = args.config
    if source is None and args.resume:  # continue with exactly the config the run was started with
        if not (args.out / "best.pt").is_file():
            raise DedError(f"{args.out}: nothing to resume (no best.pt); start without --resume.")
        source = load_checkpoint(args.out / "best.pt")["config"]
    if args.init_from is not None:  # the starting checkpoint's model, this run's training settings
        settings = load_config(arch.run_config, source or arch.default_preset)
        source = {"model": load_checkpoint(args.init_from)["config"]["model"], "train": to_dict(settings.train)}
    run_config = load_config(arch.run_config, source or arch.default_preset, overrides=args.set)
    summary = train(
        args.data, args.out, run_config, resume=args.resume, init_from=args.init_from, max_epochs=args.max_epochs,
        max_minutes=args.max_minutes, progress=not args.no_progress and sys.stderr.isatty(), model_name=args.model,
    )
    print(
        f"trained {summary['parameters']:,}-parameter {args.model} for {summary['epochs_run']} epochs in "
        f"{summary['train_seconds']:.0f} s; best val RMSE at 5 s {summary['best_val_rmse_5s_m']:.2f} m "
        f"-> {summary['best_checkpoint']}"
    )
    return 0


def _predict(args: argparse.Namespace) -> int:
    import tempfile

    from ded.data.cache import TrajectoryCache, prepare
    from ded.data.readers import BENCHMARK_LOCATIONS
    from ded.evaluation.predict import predict_cache

    check_output_file(args.out, "--out", (".csv", ".parquet"))
    model, sampler = load_trained(args.checkpoint, args.samples, args.steps)
    with tempfile.TemporaryDirectory(prefix="ded-predict-") as work:
        prepare(args.files, Path(work) / "cache", locations=None if args.all_locations else BENCHMARK_LOCATIONS)
        cache = TrajectoryCache.open(Path(work) / "cache")
        summary = predict_cache(model, cache, args.out, stride=args.stride, batch_size=args.batch_size,
                                seed=args.seed, progress=sys.stderr.isatty())
    print(
        f"predicted {summary['agents']:,} agent-anchors in {summary['scenes']:,} scenes "
        f"({summary['rows']:,} rows, K={model.num_modes}, sampler {sampler}) -> {args.out}"
    )
    return 0


def _export_mat(args: argparse.Namespace) -> int:
    from ded.data.cslstm_mat import export_cache_mat

    started = time.perf_counter()
    summary = export_cache_mat(args.data, args.out)
    print(summary.describe())
    print(f"written in {time.perf_counter() - started:.1f} s")
    return 0


def _bench(args: argparse.Namespace) -> int:
    import shlex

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


def _demo(args: argparse.Namespace) -> int:
    import shutil

    from ded.config import load_config
    from ded.data.cache import TrajectoryCache, prepare
    from ded.data.simulator import simulate
    from ded.evaluation.evaluate import evaluate, write_result_json
    from ded.training.config import RunConfig
    from ded.training.train import load_model, train

    out: Path = args.out
    started = time.perf_counter()
    print(f"[1/4] simulating {args.minutes:g} minutes of US-101-like traffic with SUMO ...", flush=True)
    paths = simulate(out / "sim", recordings=1, minutes=args.minutes, seed=args.seed)
    print(f"[2/4] preparing {', '.join(p.name for p in paths)} ...", flush=True)
    meta = prepare(paths, out / "cache")
    print(format_counts(meta))
    cache = TrajectoryCache.open(out / "cache")
    print(f"[3/4] training DED (preset ded-demo) for at most {args.train_minutes:g} minutes ...", flush=True)
    run_config = load_config(RunConfig, "ded-demo", overrides=[f"train.seed={args.seed}"])
    shutil.rmtree(out / "ded-run", ignore_errors=True)
    summary = train(out / "cache", out / "ded-run", run_config, max_minutes=args.train_minutes, progress=False)
    print(f"      {summary['epochs_run']} epochs in {summary['train_seconds']:.0f} s, {summary['parameters']:,} parameters")
    print(f"[4/4] evaluating on the test partition (anchor stride {args.stride}) ...", flush=True)
    models = [(name, build_baseline(name, cache), None) for name in BASELINE_MODELS]
    ded_model, _ = load_model(out / "ded-run" / "best.pt")
    models.append(("ded", ded_model, str(out / "ded-run" / "best.pt")))
    results = []
    for name, model, checkpoint in models:
        result = evaluate(model, cache, partition="test", stride=args.stride, seed=args.seed, checkpoint=checkpoint,
                          sampler=model.describe()["sampler"] if name == "ded" else None)
        write_result_json(result, out / f"results-{name}.json")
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


COMMANDS = {
    "simulate": _simulate, "prepare": _prepare, "train": _train, "evaluate": _evaluate, "predict": _predict,
    "demo": _demo, "bench": _bench,
    "export-mat": _export_mat,
}

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
