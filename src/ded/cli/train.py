"""`ded train`: one learned model on the train partition of a cache, selected on val."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ded.cli.common import positive_float, positive_int
from ded.models.registry import TRAINED


def add_parsers(commands) -> None:
    train = commands.add_parser("train", help="train DED or a learned baseline on train, select on val")
    train.add_argument("--data", required=True, type=Path, metavar="CACHE")
    train.add_argument("--model", choices=TRAINED,
                       help="the architecture (default: ded, or the one of --resume's run / --init-from's checkpoint)")
    train.add_argument("--config", help="model preset or YAML file (default: MODEL-cpu; with --resume, the run's own)")
    train.add_argument("--train-block", metavar="NAME",
                       help="training settings from configs/train/NAME.yaml (default: the preset's, else real or "
                            "sim by the cache's recordings)")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config value, e.g. --set model.num_modes=3 (repeatable)")
    train.add_argument("--out", required=True, type=Path, metavar="RUN")
    budget = train.add_mutually_exclusive_group()
    budget.add_argument("--max-epochs", type=positive_int, help="the same as --set train.max_epochs=N")
    budget.add_argument("--max-minutes", type=positive_float, help="the same as --set train.max_minutes=M")
    budget.add_argument("--max-steps", type=positive_int, help="the same as --set train.max_steps=N (optimiser steps)")
    train.add_argument("--resume", action="store_true", help="continue RUN from its last epoch")
    train.add_argument("--init-from", type=Path, metavar="CKPT",
                       help="start from this checkpoint's weights (fine-tuning); its model config is kept")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    place = train.add_argument_group("where it runs (Lightning's settings; train.batch_size stays the global batch)")
    # (the choices are checked by ded.training.hardware.Hardware, which the parser must not import)
    place.add_argument("--accelerator", default="auto", help="auto (a CUDA GPU if there is one), cpu, gpu or cuda")
    place.add_argument("--devices", type=positive_int, default=1, help="processes per machine (GPUs on a GPU machine)")
    place.add_argument("--num-nodes", type=positive_int, default=1, help="machines (torchrun or SLURM sets the ranks)")
    place.add_argument("--strategy", default="auto",
                       help="auto or ddp (a process per device, gradients all-reduced; the default with more than one)")
    place.add_argument("--precision", default="32-true",
                       help="32-true, bf16-mixed (mixed precision), 16-mixed (CUDA only) or 64-true")
    train.set_defaults(run=run_train)


def run_train(args: argparse.Namespace) -> int:
    from ded.training.config import TrainBudget
    from ded.training.hardware import Hardware
    from ded.training.train import plan_run, train

    # the budget flags travel typed, applied over --set's key=value strings (as they were given last)
    budget = TrainBudget(max_epochs=args.max_epochs, max_minutes=args.max_minutes, max_steps=args.max_steps)
    hardware = Hardware(accelerator=args.accelerator, devices=args.devices, num_nodes=args.num_nodes,
                        strategy=args.strategy, precision=args.precision)
    plan = plan_run(args.data, args.out, model=args.model, preset=args.config, train_block=args.train_block,
                    overrides=list(args.set), resume=args.resume, init_from=args.init_from, budget=budget)
    summary = train(plan, progress=not args.no_progress and sys.stderr.isatty(), hardware=hardware)
    if "best_checkpoint" not in summary:  # a process of rank > 0: rank 0 reports
        return 0
    if summary.get("fitted"):  # trees, a fitted rollout: no parameters, epochs or steps to count
        trees = summary["fit"].get("trees")
        what = f" ({sum(trees.values()):,} trees)" if trees else ""
        print(f"fitted {plan.architecture}{what} in {summary['train_seconds']:.0f} s; val RMSE at 5 s "
              f"{summary['best_val_rmse_5s_m']:.2f} m -> {summary['best_checkpoint']}")
        return 0
    print(
        f"trained {summary['parameters']:,}-parameter {plan.architecture} for {summary['epochs_run']} epochs in "
        f"{summary['train_seconds']:.0f} s; best val RMSE at 5 s {summary['best_val_rmse_5s_m']:.2f} m "
        f"-> {summary['best_checkpoint']}"
    )
    return 0
