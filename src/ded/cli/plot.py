"""`ded plot scene|calibration|curves|horizon|replay`: the figures (PNG or PDF; replays GIF or MP4)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ded.cli.common import check_output_file, positive_float, positive_int
from ded.models.registry import UNTRAINED

FIGURE = (".png", ".pdf")


def _model_source(parser) -> None:
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--checkpoint", type=Path, metavar="CKPT",
                        help="a model trained by `ded train` (default: the shipped model)")
    source.add_argument("--model", choices=UNTRAINED, help="an untrained baseline")


def _where(parser, frame_flag: str = "--frame") -> None:
    parser.add_argument("--data", required=True, type=Path, metavar="CACHE", help="a cache from `ded prepare`")
    parser.add_argument("--recording", help="the recording's name (default: the cache's first)")
    parser.add_argument(frame_flag, type=int, metavar="FRAME", help="the anchor frame (default: the middle one)")
    parser.add_argument("--vehicle", type=int, metavar="ID", help="zoom on (follow) this Vehicle_ID")
    parser.add_argument("--seed", type=int, default=0, help="the sampling noise's seed")


def add_parsers(commands) -> None:
    plot = commands.add_parser("plot", help="figures: a scene, the endpoint calibration, training curves, "
                                            "RMSE against horizon, a replay")
    kinds = plot.add_subparsers(dest="figure", required=True, metavar="FIGURE")

    scene = kinds.add_parser("scene", help="one anchor frame: the road to scale, every agent's past, truth and modes")
    _where(scene)
    _model_source(scene)
    scene.add_argument("--out", required=True, type=Path, metavar="F", help=".png or .pdf")
    scene.add_argument("--panel-m", type=positive_float, default=160.0, help="metres of road per panel (default 160)")
    scene.set_defaults(run=run_scene)

    calibration = kinds.add_parser("calibration", help="one agent: ED's endpoint density, EP's candidates and "
                                                       "their NLL, the chosen and the true endpoint")
    _where(calibration)
    calibration.add_argument("--checkpoint", type=Path, metavar="CKPT", help="a full DED (default: the shipped model)")
    calibration.add_argument("--split", choices=("train", "val", "test"), default="test",
                             help="where the default agent is picked (default test)")
    calibration.add_argument("--out", required=True, type=Path, metavar="F", help=".png or .pdf")
    calibration.set_defaults(run=run_calibration)

    curves = kinds.add_parser("curves", help="training loss, val NLL and val RMSE against steps, from runs' logs")
    curves.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run folders of `ded train`")
    curves.add_argument("--label", action="append", help="a label per run, in order (default: the architecture)")
    curves.add_argument("--out", required=True, type=Path, metavar="F", help=".png or .pdf")
    curves.set_defaults(run=run_curves)

    horizon = kinds.add_parser("horizon", help="RMSE against horizon with intervals for results JSON files")
    horizon.add_argument("results", nargs="+", type=Path, metavar="JSON",
                         help="from `ded evaluate --json`, `ded score --json` or a bench's results/ENTRY.json")
    horizon.add_argument("--label", action="append", help="a label per result, in order")
    horizon.add_argument("--title", help="the figure's title (default: the data)")
    horizon.add_argument("--out", required=True, type=Path, metavar="F", help=".png or .pdf")
    horizon.set_defaults(run=run_horizon)

    replay = kinds.add_parser("replay", help="an animation of a stretch of a recording, re-predicted frame by frame")
    _where(replay, "--start")
    _model_source(replay)
    replay.add_argument("--seconds", type=positive_float, default=8.0, help="length of the stretch (default 8)")
    replay.add_argument("--every", type=positive_int, default=2, help="re-predict every N recording frames (default 2)")
    replay.add_argument("--out", required=True, type=Path, metavar="F", help=".gif (or .mp4 with ffmpeg)")
    replay.set_defaults(run=run_replay)


def _load(args, cache):
    from ded.evaluation.untrained import build_untrained
    from ded.models.checkpoint import load_model
    from ded.models.shipped import checkpoint_or_shipped

    if getattr(args, "model", None) is not None:
        return build_untrained(args.model, cache)
    return load_model(checkpoint_or_shipped(args.checkpoint))[0]


def run_scene(args: argparse.Namespace) -> int:
    from ded.data.cache import TrajectoryCache
    from ded.viz.scene import plot_scene

    check_output_file(args.out, "--out", FIGURE)
    cache = TrajectoryCache.open(args.data)
    path = plot_scene(cache, args.out, _load(args, cache), recording=args.recording, frame=args.frame,
                      vehicle=args.vehicle, panel_m=args.panel_m, seed=args.seed)
    print(f"scene figure: {path}")
    return 0


def run_calibration(args: argparse.Namespace) -> int:
    from ded.data.cache import TrajectoryCache
    from ded.viz.calibration import plot_calibration

    check_output_file(args.out, "--out", FIGURE)
    cache = TrajectoryCache.open(args.data)
    model = _load(args, cache)
    path = plot_calibration(model, cache, args.out, recording=args.recording, frame=args.frame,
                            vehicle=args.vehicle, partition=args.split, seed=args.seed)
    print(f"calibration figure: {path}")
    return 0


def run_curves(args: argparse.Namespace) -> int:
    from ded.viz.curves import plot_curves

    check_output_file(args.out, "--out", FIGURE)
    print(f"curves figure: {plot_curves(args.runs, args.out, args.label)}")
    return 0


def run_horizon(args: argparse.Namespace) -> int:
    from ded.viz.horizon import plot_horizon

    check_output_file(args.out, "--out", FIGURE)
    print(f"horizon figure: {plot_horizon(args.results, args.out, args.label, args.title)}")
    return 0


def run_replay(args: argparse.Namespace) -> int:
    from ded.data.cache import TrajectoryCache
    from ded.viz.replay import check_animation_path, plot_replay

    check_output_file(args.out, "--out", (".gif", ".mp4"))
    check_animation_path(args.out)
    cache = TrajectoryCache.open(args.data)
    summary = plot_replay(cache, args.out, _load(args, cache), recording=args.recording, start=args.start,
                          seconds=args.seconds, every=args.every, vehicle=args.vehicle, seed=args.seed)
    print(f"replay: {summary['path']} ({summary['frames']} frames, recording frames {summary['first_frame']}-"
          f"{summary['last_frame']}; prediction per frame median {summary['predict_ms_median']:.1f} ms, "
          f"p95 {summary['predict_ms_p95']:.1f} ms)")
    return 0
