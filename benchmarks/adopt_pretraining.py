"""Adopt a finished `ded train` / bench run as a pretrained bench's pretraining, when it is the same run.

A bench with ``--pretrain-data SIMCACHE`` first trains each learned entry on the simulated cache, then
fine-tunes it on ``--data``; that pretraining is kept under ``OUT/pretrain/ENTRY`` by its own key. A run
of the same entry on the same simulated cache, with the same config, budget and seed (for example the
entry's row of a simulated bench) is that pretraining already. This script checks that it is: the
planned pretraining's config, as the bench keys it, equals the finished run's; its cache key is the
run's; the run finished (``best.pt`` and ``train-summary.json``). Then it copies those files (and
``run.json``) into the bench's pretraining folder and writes the key, so the bench keeps the run
instead of training it again. A difference is printed and nothing is written.

    python benchmarks/adopt_pretraining.py --data HEADCACHE --out BENCH --pretrain-data SIMCACHE \
        --steps-per-model 400 --max-minutes-per-model 70 --entry ded-joint-gbt-apart \
        --run SIMBENCH/runs/ded-joint-gbt-apart [--folds 5]

The bench settings must be the ones the bench is then run with (``--max-minutes-per-model`` and the
pretraining's steps are part of the key); ``--folds`` puts it where the folds' shared pretraining goes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

from ded.bench.entries import BenchSettings, entry_named
from ded.bench.plans import Job, _keyed, plan_job
from ded.bench.runner import _pretrain_key
from ded.config import to_dict
from ded.data.cache import TrajectoryCache
from ded.io import atomic_path

KEPT = ("best.pt", "train-summary.json", "run.json")


def differences(planned, done, path: str = "") -> list[str]:
    """Where two configs (nested dicts) differ, as ``path: planned != done`` lines."""
    if isinstance(planned, dict) and isinstance(done, dict):
        return [line for key in sorted(set(planned) | set(done))
                for line in differences(planned.get(key, "<absent>"), done.get(key, "<absent>"), f"{path}.{key}")]
    return [] if planned == done else [f"{path[1:]}: planned {planned!r} != the run's {done!r}"]


def adopt(settings: BenchSettings, entry: str, run: Path, folds: int | None = None) -> tuple[Path, list[str]]:
    """Copy ``run`` into the bench's pretraining folder of ``entry`` when it is the planned pretraining;
    returns that folder and the differences found (nothing is written when there are any)."""
    if folds:  # the folds share their parent's pretraining folder (``ded.bench.folds.run_folds``)
        settings = replace(settings, pretrain_out=settings.out / "pretrain")
    planned = plan_job(Job(entry_named(entry), settings.seed, entry), settings,
                       TrajectoryCache.open(settings.data).meta["key"], _pretrain_key(settings))
    if planned.pretrain is None:
        return Path(), [f"{entry}: the bench does not pretrain it (a fitted or derived entry, or no --pretrain-data)"]
    missing = [name for name in KEPT if not (run / name).is_file()]
    if missing:
        return planned.pretrain.out, [f"{run}: not a finished run (no {', '.join(missing)})"]
    summary = json.loads((run / "train-summary.json").read_text())
    done = json.loads((run / "run.json").read_text())
    found = differences(_keyed(json.loads(json.dumps(to_dict(planned.pretrain.config), default=str))),
                        _keyed(done.get("config", {})))
    if done.get("architecture") != entry_named(entry).arch:
        found.append(f"architecture: planned {entry_named(entry).arch!r} != the run's {done.get('architecture')!r}")
    if summary.get("cache_key") != planned.inputs["pretrain"]["cache_key"]:
        found.append(f"cache key: the pretraining cache's {planned.inputs['pretrain']['cache_key']} != the run's "
                     f"{summary.get('cache_key')}")
    if summary.get("init_from"):
        found.append(f"the run started from {summary['init_from']}, the pretraining starts from scratch")
    if found:
        return planned.pretrain.out, found
    target = planned.pretrain.out
    target.mkdir(parents=True, exist_ok=True)
    for name in KEPT:
        with atomic_path(target / name) as temporary:
            shutil.copyfile(run / name, temporary)
    (target / "bench-key.txt").write_text(planned.pretrain_key + "\n")
    (target / "adopted-from.txt").write_text(f"{run.resolve()}\n")
    return target, []


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--pretrain-data", type=Path, required=True)
    parser.add_argument("--pretrain-steps", type=int, default=3000)
    parser.add_argument("--steps-per-model", type=int, default=3000)
    parser.add_argument("--max-minutes-per-model", type=float, default=25.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--entry", required=True)
    parser.add_argument("--run", type=Path, required=True, help="the finished run's folder")
    parser.add_argument("--folds", type=int, default=None)
    parser.add_argument("--quick", action="store_true", help="the bench runs with --quick")
    args = parser.parse_args(argv)
    settings = BenchSettings(data=args.data, out=args.out, name="adopt", steps_per_model=args.steps_per_model,
                             max_minutes_per_model=args.max_minutes_per_model, seed=args.seed,
                             pretrain_data=args.pretrain_data, pretrain_steps=args.pretrain_steps, quick=args.quick)
    target, found = adopt(settings, args.entry, args.run, args.folds)
    if found:
        print(f"not adopted: {args.run} is not the bench's pretraining of {args.entry}:", file=sys.stderr)
        for line in found:
            print(f"  {line}", file=sys.stderr)
        return 1
    print(f"adopted {args.run} as the pretraining of {args.entry}: {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
