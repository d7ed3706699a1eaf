"""`ded evaluate`, `ded score`, `ded diagnose`, `ded replay`, `ded export-model` and `ded predict`: inference only (nothing here imports the training layer or Lightning).

Each command has one shape: check its output paths, load its model (``_load``: a checkpoint with the
``--samples`` / ``--steps`` change) and open its cache (``_open_cache``), run, then ``_report``: print
its table and write the result JSON (``ded.io.write_result_json``) where ``--json`` names a file."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ded.cli.common import (
    add_verdict_arguments,
    check_output_file,
    non_negative_int,
    positive_int,
    sampler_change,
    verdict_rule,
)
from ded.models.overlaps import RESOLVE_MODES
from ded.models.registry import UNTRAINED

if TYPE_CHECKING:
    from ded.data.cache import TrajectoryCache
    from ded.models.base import TrajectoryModel


def add_parsers(commands) -> None:
    evaluate = commands.add_parser("evaluate", help="score a model on a partition of a cache")
    evaluate.add_argument("--data", required=True, type=Path, metavar="CACHE")
    source = evaluate.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", choices=UNTRAINED, help="an untrained baseline")
    source.add_argument("--checkpoint", type=Path, metavar="CKPT", help="a model trained by `ded train`")
    evaluate.add_argument("--samples", type=positive_int, help="ED samples per agent M (default: the config's)")
    evaluate.add_argument("--steps", type=positive_int, help="DDIM sampling steps S (default: the config's)")
    evaluate.add_argument("--resolve-overlaps", action="store_true",
                          help="DED: push the scene's most likely futures apart where their footprints meet "
                          "(docs/joint.md; the checkpoint's own setting otherwise)")
    evaluate.add_argument("--resolve-modes", choices=RESOLVE_MODES, default=None,
                          help="which futures --resolve-overlaps moves (implies it): most-likely, or all (every "
                          "scene sample, mode k of every agent, as well); default the checkpoint's own")
    evaluate.add_argument("--split", choices=("train", "val", "test", "all"), default="test")
    evaluate.add_argument("--stride", type=positive_int, default=1, help="anchor stride (default 1)")
    evaluate.add_argument("--export", type=Path, metavar="FILE", help="predictions, .csv or .parquet")
    evaluate.add_argument("--json", type=Path, metavar="FILE", help="write the metrics JSON here")
    evaluate.add_argument("--batch-size", type=positive_int, default=16, help="scenes per batch")
    evaluate.add_argument("--seed", type=int, default=0)
    evaluate.add_argument("--bootstrap", type=positive_int, default=1000, help="bootstrap resamples")
    evaluate.add_argument("--scene-every", type=non_negative_int, default=10, metavar="FRAMES",
                          help="scene consistency at the anchors whose frame is divisible by this, every agent with a "
                               "full history predicted there (default 10: every second; 0: none; docs/scene-metrics.md)")
    evaluate.set_defaults(run=run_evaluate)

    diagnose = commands.add_parser(
        "diagnose", help="where a DED's error comes from: its stages and oracles on a partition (not a ranking)")
    diagnose.add_argument("--checkpoint", type=Path, metavar="CKPT", help="a full DED from `ded train`")
    diagnose.add_argument("--data", type=Path, metavar="CACHE")
    diagnose.add_argument("--render", type=Path, metavar="JSON",
                          help="print the table of an earlier --json (or of benchmarks/ded_val_sweep.py's JSON) "
                               "instead: no checkpoint or cache needed")
    diagnose.add_argument("--split", choices=("train", "val", "test", "all"), default="val")
    diagnose.add_argument("--stride", type=positive_int, default=10, help="anchor stride (default 10)")
    diagnose.add_argument("--samples", type=positive_int, help="ED samples per agent M (default: the config's)")
    diagnose.add_argument("--steps", type=positive_int, help="DDIM sampling steps S (default: the config's)")
    diagnose.add_argument("--batch-size", type=positive_int, default=8, help="scenes per batch")
    diagnose.add_argument("--seed", type=int, default=0)
    diagnose.add_argument("--json", type=Path, metavar="FILE", help="write the table as JSON here")
    diagnose.set_defaults(run=run_diagnose)

    score = commands.add_parser(
        "score", help="score a predictions file (the export format, ours or another tool's) like `ded evaluate`")
    score.add_argument("predictions", type=Path, metavar="PREDICTIONS", help=".csv or .parquet in the export format")
    score.add_argument("--data", required=True, type=Path, metavar="CACHE")
    score.add_argument("--split", choices=("train", "val", "test", "all"), default="test")
    score.add_argument("--stride", type=positive_int, default=1, help="anchor stride (default 1)")
    score.add_argument("--json", type=Path, metavar="FILE", help="write the metrics JSON here")
    score.add_argument("--seed", type=int, default=0, help="the bootstrap's seed")
    score.add_argument("--bootstrap", type=positive_int, default=1000, help="bootstrap resamples")
    score.add_argument("--scene-every", type=non_negative_int, default=1, metavar="FRAMES",
                       help="scene consistency at the scored anchors whose frame is divisible by this, with every agent "
                            "the file predicts (default 1: every anchor; 0: none; docs/scene-metrics.md)")
    score.set_defaults(run=run_score)

    compare = commands.add_parser(
        "compare", help="the paired verdict between two rows scored on the same targets (result JSONs or predictions)")
    compare.add_argument("first", type=Path, metavar="A", help="a result .json, or a predictions .csv / .parquet")
    compare.add_argument("second", type=Path, metavar="B", help="a result .json, or a predictions .csv / .parquet")
    compare.add_argument("--data", type=Path, metavar="CACHE", help="the cache a predictions file is scored on")
    compare.add_argument("--split", choices=("train", "val", "test", "all"), default="test",
                         help="the partition a predictions file is scored on (default test)")
    compare.add_argument("--stride", type=positive_int, default=1, help="anchor stride of a predictions file")
    compare.add_argument("--json", type=Path, metavar="FILE", help="write the comparison as JSON here")
    compare.add_argument("--seed", type=int, default=0, help="the seed of the bootstrap and of the sign-flip test's flips")
    compare.add_argument("--bootstrap", type=positive_int, default=1000, help="bootstrap resamples")
    add_verdict_arguments(compare)
    compare.set_defaults(run=run_compare)

    replay = commands.add_parser(
        "replay", help="stream a recording through the streaming Predictor frame by frame; latency per frame")
    replay.add_argument("file", type=Path, metavar="FILE", help="a raw NGSIM .txt or .csv")
    replay.add_argument("--checkpoint", type=Path, metavar="CKPT", help="default: the shipped model")
    replay.add_argument("--recording", help="the recording's name when the file holds several")
    replay.add_argument("--start", type=int, metavar="FRAME", help="the first frame (default: the file's first)")
    replay.add_argument("--seconds", type=float, help="how much of the recording (default: all of it)")
    replay.add_argument("--every", type=positive_int, default=1, help="predict every N frames (default 1: 10 Hz)")
    replay.add_argument("--samples", type=positive_int, help="ED samples per agent M")
    replay.add_argument("--steps", type=positive_int, help="DDIM sampling steps S")
    replay.add_argument("--seed", type=int, default=0)
    replay.add_argument("--threads", type=positive_int, help="torch threads (default: torch's)")
    replay.add_argument("--json", type=Path, metavar="FILE", help="write the summary as JSON here")
    replay.set_defaults(run=run_replay)

    export = commands.add_parser("export-model", help="write a DED's inference pass as ONNX, checked with onnxruntime")
    export.add_argument("--checkpoint", type=Path, metavar="CKPT",
                        help="a full DED (default: the shipped ded-us101, the one without the road context, "
                        "which the ONNX graph cannot take)")
    export.add_argument("--format", choices=("onnx",), default="onnx")
    export.add_argument("--out", required=True, type=Path, metavar="F", help=".onnx")
    export.add_argument("--check-data", type=Path, metavar="CACHE",
                        help="check the file against PyTorch on this cache's scenes (needs onnxruntime)")
    export.add_argument("--check-split", choices=("train", "val", "test", "all"), default="test")
    export.add_argument("--check-scenes", type=positive_int, default=20, help="scenes checked (default 20)")
    export.add_argument("--json", type=Path, metavar="FILE", help="write the check as JSON here")
    export.set_defaults(run=run_export_model)

    predict = commands.add_parser("predict", help="predict every agent with a full history in raw NGSIM files")
    predict.add_argument("files", nargs="+", type=Path, metavar="FILE")
    predict.add_argument("--checkpoint", type=Path, metavar="CKPT", help="default: the shipped model")
    predict.add_argument("--out", required=True, type=Path, metavar="F", help=".csv or .parquet")
    predict.add_argument("--stride", type=positive_int, default=1, help="anchor stride (default 1)")
    predict.add_argument("--samples", type=positive_int, help="ED samples per agent M")
    predict.add_argument("--steps", type=positive_int, help="DDIM sampling steps S")
    predict.add_argument("--resolve-overlaps", action="store_true",
                         help="DED: push the scene's most likely futures apart where their footprints meet "
                         "(docs/joint.md; the checkpoint's own setting otherwise)")
    predict.add_argument("--resolve-modes", choices=RESOLVE_MODES, default=None,
                         help="which futures --resolve-overlaps moves (implies it): most-likely, or all (every "
                         "scene sample, mode k of every agent, as well); default the checkpoint's own")
    predict.add_argument("--batch-size", type=positive_int, default=16, help="scenes per batch")
    predict.add_argument("--seed", type=int, default=0)
    predict.add_argument("--all-locations", action="store_true")
    predict.set_defaults(run=run_predict)


def _load(checkpoint: Path, samples: int | None = None, steps: int | None = None,
          resolve_overlaps: bool = False, resolve_modes: str | None = None) -> tuple[TrajectoryModel, dict]:
    """The model of ``checkpoint`` with ``--samples`` (M) / ``--steps`` (S) applied through the one sampler
    channel (None: the checkpoint's own), ``--resolve-overlaps`` switched on where given (or implied by
    ``--resolve-modes``, which sets its modes), and the checkpoint's payload."""
    from ded.models.checkpoint import load_model

    switched = resolve_overlaps or resolve_modes is not None
    return load_model(checkpoint, sampler_change(samples, steps), resolve_overlaps=True if switched else None,
                      resolve_modes=resolve_modes)


def _open_cache(path: Path) -> TrajectoryCache:
    """The prepared cache at ``path`` (``DedError`` where there is none)."""
    from ded.data.cache import TrajectoryCache

    return TrajectoryCache.open(path)


def _report(lines: list[str], result: dict, json_path: Path | None, noun: str | None) -> int:
    """Print a command's table and notes (``lines``), write ``result`` to ``json_path`` through
    ``write_result_json`` and say where (``NOUN JSON: PATH``; silently with ``noun`` None). Returns the
    exit code, 0."""
    from ded.io import write_result_json

    for line in lines:
        print(line)
    if json_path:
        write_result_json(result, json_path)
        if noun is not None:
            print(f"{noun} JSON: {json_path}")
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    from ded.errors import DedError
    from ded.evaluation.evaluate import evaluate, format_result
    from ded.evaluation.untrained import build_untrained

    check_output_file(args.json, "--json", (".json",))
    check_output_file(args.export, "--export", (".csv", ".parquet"))
    cache = _open_cache(args.data)
    if (args.resolve_overlaps or args.resolve_modes) and args.checkpoint is None:
        raise DedError(f"--resolve-overlaps is a setting of a trained DED: give its --checkpoint, not --model {args.model}.")
    if args.checkpoint is not None:
        model, _ = _load(args.checkpoint, args.samples, args.steps, args.resolve_overlaps, args.resolve_modes)
    else:
        model = build_untrained(args.model, cache)
    result = evaluate(
        model, cache, partition=args.split, stride=args.stride, batch_size=args.batch_size,
        export=args.export, n_boot=args.bootstrap, seed=args.seed, progress=sys.stderr.isatty(),
        checkpoint=str(args.checkpoint) if args.checkpoint else None, scene_every=args.scene_every,
    )
    lines = [format_result(result)]
    if result["model_details"]:
        lines.append("model: " + json.dumps(result["model_details"]))
    if args.export:
        lines.append(f"predictions: {args.export} ({result['export']['rows']:,} rows)")
    return _report(lines, result, args.json, "metrics")


def run_score(args: argparse.Namespace) -> int:
    from ded.evaluation.evaluate import format_result
    from ded.evaluation.score import score_predictions

    check_output_file(args.json, "--json", (".json",))
    cache = _open_cache(args.data)
    result = score_predictions(args.predictions, cache, partition=args.split, stride=args.stride,
                               n_boot=args.bootstrap, seed=args.seed, scene_every=args.scene_every)
    info = result["predictions"]
    return _report([
        format_result(result),
        f"predictions: {info['rows']:,} rows, K={info['k']}, {info['targets_in_file']:,} targets in the file, "
        f"{info['targets_not_scored']:,} of them not {args.split} targets at anchor stride {args.stride} (ignored)",
    ], result, args.json, "metrics")


def run_compare(args: argparse.Namespace) -> int:
    from ded.evaluation.compare import compare_results, format_comparison, load_side

    check_output_file(args.json, "--json", (".json",))
    cache = _open_cache(args.data) if args.data is not None else None
    sides = [load_side(path, cache, partition=args.split, stride=args.stride, n_boot=args.bootstrap, seed=args.seed)
             for path in (args.first, args.second)]
    comparison = compare_results(*sides, str(args.first), str(args.second), n_boot=args.bootstrap, seed=args.seed,
                                 rule=verdict_rule(args))
    return _report([format_comparison(comparison)], comparison, args.json, "comparison")


def run_diagnose(args: argparse.Namespace) -> int:
    from ded.data.scenes import SceneDataset
    from ded.errors import DedError
    from ded.evaluation.diagnostics import diagnose, format_diagnostics
    from ded.models.ded.model import require_full_ded

    if args.render is not None:
        if args.checkpoint is not None or args.data is not None:
            raise DedError("--render prints a saved table; give it alone, without --checkpoint and --data.")
        from ded.evaluation.compare import read_json

        table = read_json(args.render)
        if isinstance(table.get("diagnostics"), dict):  # benchmarks/ded_val_sweep.py holds the table inside
            table = table["diagnostics"]
        missing = [key for key in ("rows", "targets", "descriptions", "partition", "stride") if key not in table]
        if missing:
            raise DedError(f"{args.render}: is not a `ded diagnose --json` table (it lacks {', '.join(missing)}).")
        return _report([format_diagnostics(table)], table, None, None)
    if args.checkpoint is None or args.data is None:
        raise DedError("ded diagnose needs --checkpoint CKPT and --data CACHE (or --render JSON).")
    check_output_file(args.json, "--json", (".json",))
    model, payload = _load(args.checkpoint, args.samples, args.steps)
    require_full_ded(model, "the diagnostics need", source=str(args.checkpoint))
    cache = _open_cache(args.data)
    dataset = SceneDataset(cache, args.split, stride=args.stride)
    if len(dataset) == 0:
        raise DedError(f"{args.data}: the {args.split} partition has no targets at anchor stride {args.stride}.")
    table = diagnose(model, dataset, batch_size=args.batch_size, seed=args.seed)
    table["checkpoint"] = str(args.checkpoint)
    return _report([format_diagnostics(table)], table, args.json, "diagnostics")


def run_replay(args: argparse.Namespace) -> int:
    import torch

    from ded.data.readers import read_ngsim
    from ded.deploy.streaming import Predictor, replay_recording
    from ded.errors import DedError

    check_output_file(args.json, "--json", (".json",))
    if args.threads:
        torch.set_num_threads(args.threads)
    recordings = read_ngsim(args.file)
    names = [r.name for r in recordings]
    if args.recording is None and len(recordings) > 1:
        raise DedError(f"{args.file}: holds {len(recordings)} recordings ({', '.join(names)}); choose one with --recording.")
    if args.recording is not None and args.recording not in names:
        raise DedError(f"{args.file}: no recording {args.recording!r}; it holds {', '.join(names)}.")
    recording = recordings[0 if args.recording is None else names.index(args.recording)]
    # the streaming Predictor loads its model itself (the shipped one by default), with the same sampler change
    predictor = Predictor.from_checkpoint(args.checkpoint, units="m", frame_rate_hz=recording.frame_rate_hz,
                                          seed=args.seed, sampler=sampler_change(args.samples, args.steps))
    summary = replay_recording(predictor, recording, start=args.start, seconds=args.seconds, every=args.every)
    summary.update({"checkpoint": str(args.checkpoint or "shipped"), "model": predictor.model.name,
                    "sampler": predictor.model.sampler_description(), "threads": torch.get_num_threads()})
    latency, counts = summary["latency_ms"], summary["counts"]
    lines = [f"replayed {summary['recording']} frames {summary['first_frame']}-{summary['last_frame']} "
             f"({summary['frames']:,} frames, predicted {summary['predicted_frames']:,}; agents per frame median "
             f"{summary['agents_per_frame_median']:.0f}, max {summary['agents_per_frame_max']}) with "
             f"{predictor.model.name} on {summary['threads']} thread(s)"]
    if latency:
        lines.append(f"latency per frame (update + predict): median {latency['median']:.1f} ms, p95 "
                     f"{latency['p95']:.1f} ms, max {latency['max']:.1f} ms")
    lines.append("frames late {late}, duplicated {duplicate}, missing {missing_frames}; vehicle gaps {vehicle_gaps}; "
                 "entered {entered}, left {left}; predictions {predictions:,} ({short_history_predictions:,} from less "
                 "than 3 s of history, flagged)".format(**counts))
    return _report(lines, summary, args.json, "summary")


def run_export_model(args: argparse.Namespace) -> int:
    from ded.deploy.onnx_export import check_onnx, export_onnx, min_agents
    from ded.errors import DedError
    from ded.models.ded.model import DED
    from ded.models.shipped import EXPORTABLE_NAME, checkpoint_or_shipped

    check_output_file(args.out, "--out", (".onnx",))
    check_output_file(args.json, "--json", (".json",))
    try:
        import onnx  # noqa: F401
    except ImportError:
        raise DedError("ONNX export needs the onnx package: pip install 'ded[onnx]'.") from None
    # the sampler it was trained with; by default the shipped DED without the road context
    model, payload = _load(checkpoint_or_shipped(args.checkpoint, EXPORTABLE_NAME))
    if not isinstance(model, DED):  # a DED of any kind goes on: export_onnx names what it cannot export
        raise DedError(f"{args.checkpoint}: holds a {payload['architecture']} model; ONNX export is for DED.")
    path = export_onnx(model, args.out)
    cfg = model.config.diffusion
    # said before the check, which takes a while and may fail on its own
    print(f"ONNX: {path} ({path.stat().st_size / 1e6:.1f} MB): one scene of N >= {min_agents(model)} agents; inputs "
          f"history (N, 16, 2), history_valid (N, 16), position (N, 2), noise (N, {cfg.num_samples}, 2) = x_T of "
          f"DDIM, S = {cfg.sample_steps} unrolled; outputs trajectories, probs, sigma, rho")
    if args.check_data is None:
        return 0
    from ded.data.scenes import SceneDataset, scene_loader

    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        raise DedError("--check-data runs the file with onnxruntime: pip install 'ded[onnx]'.") from None
    dataset = SceneDataset(_open_cache(args.check_data), args.check_split, stride=1, max_scenes=args.check_scenes)
    check = check_onnx(model, path, scene_loader(dataset, batch_size=4))
    worst = check["max_abs_difference"]
    return _report([
        f"checked on {check['scenes']} {args.check_split} scenes (median {check['agents_median']:.0f} agents) "
        f"against PyTorch with the same noise: largest difference {worst['trajectories_m']:.2e} m "
        f"(trajectories), {worst['probs']:.2e} (probabilities); per scene on 1 thread: onnxruntime "
        f"{check['onnx_ms_median']:.1f} ms, PyTorch {check['torch_ms_median']:.1f} ms",
    ], {"onnx": str(path), **check}, args.json, None)  # (the JSON written without a line, as it always was)


def run_predict(args: argparse.Namespace) -> int:
    import tempfile

    from ded.data.cache import prepare
    from ded.data.readers import BENCHMARK_LOCATIONS
    from ded.evaluation.predict import predict_cache
    from ded.models.shipped import checkpoint_or_shipped

    check_output_file(args.out, "--out", (".csv", ".parquet"))
    model, _ = _load(checkpoint_or_shipped(args.checkpoint), args.samples, args.steps, args.resolve_overlaps,
                     args.resolve_modes)
    with tempfile.TemporaryDirectory(prefix="ded-predict-") as work:
        prepare(args.files, Path(work) / "cache", locations=None if args.all_locations else BENCHMARK_LOCATIONS)
        summary = predict_cache(model, _open_cache(Path(work) / "cache"), args.out, stride=args.stride,
                                batch_size=args.batch_size, seed=args.seed, progress=sys.stderr.isatty())
    return _report([
        f"predicted {summary['agents']:,} agent-anchors in {summary['scenes']:,} scenes "
        f"({summary['rows']:,} rows, K={model.describe().get('k')}, sampler {model.sampler_description()}) -> {args.out}"
    ], summary, None, None)  # the predictions file is the result: no JSON
