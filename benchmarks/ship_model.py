"""Ship a trained DED inside the package: copy its checkpoint to ``src/ded/weights/`` and write its card.

Usage:
  python benchmarks/ship_model.py --checkpoint BENCH/checkpoints/ded.pt --real CACHE --sim CACHE \
      --made-by "the command that trained it" [--name ded-us101] [--note TEXT]

The card (``src/ded/weights/NAME.json``) holds the checkpoint's training record (commit, data, steps,
the kept step) and what the model scores now, with this commit's code: RMSE at 1..5 s with
intervals, NLL and coverage on the real val and test partitions (anchor stride 1) and on a simulated
cache's test partition (anchor stride 10), each beside constant velocity's on the same targets.
The checkpoint must be at most 5 MB.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from ded.data.cache import TrajectoryCache
from ded.evaluation.baselines import build_untrained
from ded.evaluation.evaluate import evaluate
from ded.io import atomic_path
from ded.models.checkpoint import load_model
from ded.provenance import provenance

MAX_BYTES = 5 * 1024 * 1024
WEIGHTS = Path(__file__).resolve().parents[1] / "src" / "ded" / "weights"


def _scores(model, cache: TrajectoryCache, partition: str, stride: int) -> dict:
    out = {}
    for name, scored in (("model", model), ("cv", build_untrained("cv", cache))):
        result = evaluate(scored, cache, partition=partition, stride=stride, n_boot=1000, seed=0)
        out[name] = {key: result[key] for key in ("rmse_m", "rmse_ci95_m", "nll", "coverage95", "ade_m", "min_fde_m")}
        out["n_targets"], out["n_vehicles"] = result["n_targets"], result["n_vehicles"]
    out.update({"data": cache.recording_names, "partition": partition, "anchor_stride": stride,
                "ratio_to_cv_5s": round(out["model"]["rmse_m"][-1] / out["cv"]["rmse_m"][-1], 3)})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, type=Path)
    parser.add_argument("--real", required=True, type=Path, help="the real cache it was trained on")
    parser.add_argument("--sim", required=True, type=Path, help="a simulated cache (its test partition is scored)")
    parser.add_argument("--made-by", required=True, help="the command that trained it")
    parser.add_argument("--name", default="ded-us101")
    parser.add_argument("--note", default="")
    args = parser.parse_args()
    if args.checkpoint.stat().st_size > MAX_BYTES:
        raise SystemExit(f"{args.checkpoint}: {args.checkpoint.stat().st_size:,} bytes; the shipped model is at most 5 MB")
    model, payload = load_model(args.checkpoint)
    card = {
        "name": args.name,
        "architecture": payload["architecture"],
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "bytes": args.checkpoint.stat().st_size,
        "made_by": args.made_by,
        "trained_at_commit": payload.get("git_commit"),
        "trained": payload.get("train"),
        "model_details": model.describe(),
        "note": args.note,
        "scores": {
            "real_val": _scores(model, TrajectoryCache.open(args.real), "val", 1),
            "real_test": _scores(model, TrajectoryCache.open(args.real), "test", 1),
            "sim_test": _scores(model, TrajectoryCache.open(args.sim), "test", 10),
        },
        "scored_with": provenance(),
    }
    WEIGHTS.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.checkpoint, WEIGHTS / f"{args.name}.pt")
    with atomic_path(WEIGHTS / f"{args.name}.json") as temporary:
        temporary.write_text(json.dumps(card, indent=2) + "\n")
    for split, scores in card["scores"].items():
        print(f"{split}: {scores['n_targets']:,} targets, RMSE at 5 s {scores['model']['rmse_m'][-1]:.2f} m "
              f"(CV {scores['cv']['rmse_m'][-1]:.2f} m, {scores['ratio_to_cv_5s']:.2f} x), NLL {scores['model']['nll']}")
    print(f"shipped: {WEIGHTS / (args.name + '.pt')} and its card")


if __name__ == "__main__":
    main()
