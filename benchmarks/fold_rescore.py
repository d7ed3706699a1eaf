"""Score the checkpoints of a cross-fitted bench (`ded bench --folds K`) again, fold by fold, and pool them:
with this code, on the fold caches as they are prepared now, optionally with the scene's overlaps resolved.

Usage:
  python benchmarks/fold_rescore.py --bench BENCH --data CACHE --out DIR --entries gbt ded-ahead ...
      [--resolve-overlaps ded-ahead ...] [--name NAME] [--bootstrap 1000] [--seed 0]

For each entry and fold k: ``BENCH/fold-k/checkpoints/ENTRY.pt`` (CV and CV-Kalman: built, they learn
nothing) scored on the test partition of fold k's cache (``ded bench --folds`` prepares it again into
``DIR/folds/cache-k`` from CACHE's files when it is missing or stale, as the bench would), at anchor
stride 1; an entry named in ``--resolve-overlaps`` is scored a second time as ``ENTRY-resolved`` with
``joint.resolve_overlaps`` on (the same weights; docs/joint.md). The K rows of each are pooled as the
bench pools them (``ded.bench.folds.pooled_record``) into ``DIR/pooled/ENTRY.json``, and the table with
its paired verdicts and scene metrics goes to ``DIR/tables.md``. Each scoring is a test look, counted.

Why: a bench keys its rows by the cache, whose key digests the data file's modification time; a copy of
the data with a new time gets new fold keys, so the bench would train every row again. The trained
checkpoints are still the method's; this scores them on the same vehicles under the new keys, so that
rows added now (a setting that changes no weights) are compared with rows scored by the same code on
the same data set.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from ded.bench.entries import BenchSettings, entry_named
from ded.bench.folds import fold_caches, pooled_record, render_pooled
from ded.data.cache import TrajectoryCache
from ded.errors import DedError
from ded.evaluation.evaluate import evaluate
from ded.evaluation.untrained import build_untrained
from ded.io import write_result_json
from ded.models.checkpoint import load_model


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", required=True, type=Path, help="the cross-fitted bench's --out")
    parser.add_argument("--data", required=True, type=Path, help="the cache the bench was given (its files)")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--entries", nargs="+", required=True)
    parser.add_argument("--resolve-overlaps", nargs="*", default=[], metavar="ENTRY")
    parser.add_argument("--name", default="folds-rescored")
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        unknown = sorted(set(args.resolve_overlaps) - set(args.entries))
        if unknown:
            raise DedError(f"--resolve-overlaps {' '.join(unknown)}: not among --entries.")
        untrained = [name for name in args.resolve_overlaps if entry_named(name).arch is None]
        if untrained:
            raise DedError(f"--resolve-overlaps {' '.join(untrained)}: a setting of a trained DED, which these are not.")
        settings = BenchSettings(data=args.data, out=args.out, name=args.name, bootstrap=args.bootstrap, seed=args.seed,
                                 test_stride=1, command="python benchmarks/fold_rescore.py " + " ".join(sys.argv[1:]))
        caches = fold_caches(settings, args.folds)
        base = TrajectoryCache.open(args.data)
        rows: dict[str, list[dict]] = {}
        for k, cache_path in enumerate(caches):
            cache = TrajectoryCache.open(cache_path)
            for name in args.entries:
                entry = entry_named(name)
                checkpoint = args.bench / f"fold-{k}" / "checkpoints" / f"{name}.pt"
                for resolve in (False, True) if name in args.resolve_overlaps else (False,):
                    if entry.arch is None:
                        model = build_untrained(name, cache)
                    else:
                        model, _ = load_model(checkpoint, resolve_overlaps=True if resolve else None)
                    label = entry.label + (" (overlaps resolved)" if resolve else "")
                    result = evaluate(model, cache, "test", stride=1, n_boot=args.bootstrap, seed=args.seed,
                                      checkpoint=str(checkpoint) if entry.arch is not None else None,
                                      command="fold_rescore")
                    key = f"{name}-resolved" if resolve else name
                    rows.setdefault(key, []).append({"entry": key, "label": label, "table": "I", "result": result})
                    print(f"[fold {k + 1}/{args.folds}] {label}: RMSE at 5 s {result['rmse_m'][-1]:.3f} m", flush=True)
        pooled = {name: pooled_record(records, base.meta, args.folds, settings) for name, records in rows.items()}
        for name, record in pooled.items():
            write_result_json(record, args.out / "pooled" / f"{name}.json")
        text = render_pooled(pooled, replace(settings, out=args.out), base.meta, args.folds)
        (args.out / "tables.md").write_text(text)
        print(text)
    except DedError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
