"""`ded compare`: the paired verdict between two rows scored on the same targets.

Each side is a result JSON (of ``ded evaluate --json``, ``ded score --json`` or a bench entry's
``results/ENTRY.json``) that holds its per-vehicle errors, or a predictions file in the export format,
scored here on a cache's partition first.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ded.errors import DedError
from ded.evaluation.paired import HORIZONS_S, VehicleErrors, paired_difference
from ded.provenance import provenance

PREDICTION_SUFFIXES = (".csv", ".parquet")


def read_json(path: Path, required: tuple[str, ...] = ()) -> dict[str, Any]:
    """A JSON object with the ``required`` keys; a DedError naming the file where it is not one."""
    try:
        payload = json.loads(Path(path).read_text())
    except OSError as error:
        raise DedError(f"{path}: cannot be read ({error.strerror or error}).") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DedError(f"{path}: is not JSON ({error}).") from None
    missing = [key for key in required if not isinstance(payload, dict) or key not in payload]
    if missing:
        raise DedError(f"{path}: expected a JSON object with {', '.join(required)}; it lacks {', '.join(missing)}.")
    return payload


def read_result_json(path: Path) -> dict[str, Any]:
    """A result JSON (a bench record's ``result`` is taken from inside it); a DedError naming the file
    where it is not one."""
    payload = read_json(path)
    if isinstance(payload, dict) and isinstance(payload.get("result"), dict):  # a bench entry's record
        payload = {**payload["result"], "model": payload.get("label", payload["result"].get("model"))}
    if not isinstance(payload, dict) or "rmse_m" not in payload:
        raise DedError(f"{path}: is not a result JSON (no `rmse_m`); give the output of ded evaluate --json, "
                       "ded score --json or a bench entry's results/ENTRY.json.")
    return payload


def load_side(path: Path, cache=None, partition: str = "test", stride: int = 1, n_boot: int = 1000,
              seed: int = 0) -> dict[str, Any]:
    """One side of a comparison as a result dict with ``per_vehicle``: a JSON as it is, a predictions file
    scored on ``cache`` (which it then needs)."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        return read_result_json(path)
    if path.suffix.lower() not in PREDICTION_SUFFIXES:
        raise DedError(f"{path}: expected a result .json or a predictions .csv / .parquet file.")
    if cache is None:
        raise DedError(f"{path}: a predictions file is scored on a cache first: give --data CACHE.")
    from ded.evaluation.score import score_predictions

    return score_predictions(path, cache, partition=partition, stride=stride, n_boot=n_boot, seed=seed)


def compare_results(a: dict[str, Any], b: dict[str, Any], name_a: str, name_b: str, n_boot: int = 1000,
                    seed: int = 0) -> dict[str, Any]:
    """The paired difference RMSE(a) - RMSE(b) at 1..5 s of two results scored on the same targets."""
    errors_a = VehicleErrors.from_json(a.get("per_vehicle"), name_a)
    errors_b = VehicleErrors.from_json(b.get("per_vehicle"), name_b)
    difference = paired_difference(errors_a, errors_b, name_a, name_b, n_boot=n_boot, seed=seed)

    def side(result: dict, name: str, errors: VehicleErrors) -> dict[str, Any]:
        return {"source": name, "model": result.get("model"), "rmse_m": errors.rmse.tolist(),
                "rmse_ci95_m": result.get("rmse_ci95_m"), "git_commit": result.get("git_commit")}

    return {
        "first": side(a, name_a, errors_a), "second": side(b, name_b, errors_b),
        "partition": a.get("partition"), "anchor_stride": a.get("anchor_stride"),
        "recordings": a.get("recordings"), "split_rule": a.get("split_rule"),
        "n_targets": int(errors_a.counts.sum()), "n_vehicles": len(errors_a.keys),
        **difference.to_json(), **provenance(),
    }


def format_comparison(comparison: dict[str, Any]) -> str:
    first, second = comparison["first"], comparison["second"]
    lines = [
        f"first:  {first['source']} ({first['model']})",
        f"second: {second['source']} ({second['model']})",
        f"the same {comparison['n_targets']:,} targets from {comparison['n_vehicles']} vehicles | paired bootstrap "
        f"over vehicles, {comparison['bootstrap']['n_boot']} resamples, seed {comparison['bootstrap']['seed']}",
        "",
        f"{'horizon':<18}" + "".join(f"{f'{h} s':>18}" for h in HORIZONS_S),
        f"{'RMSE first (m)':<18}" + "".join(f"{v:>18.3f}" for v in first["rmse_m"]),
        f"{'RMSE second (m)':<18}" + "".join(f"{v:>18.3f}" for v in second["rmse_m"]),
        f"{'first - second':<18}" + "".join(f"{v:>+18.3f}" for v in comparison["difference_m"]),
        f"{'95% CI (paired)':<18}" + "".join(f"[{lo:+.3f}, {hi:+.3f}]".rjust(18)
                                              for lo, hi in comparison["difference_ci95_m"]),
        f"{'verdict':<18}" + "".join(f"{v:>18}" for v in comparison["verdict"]),
    ]
    return "\n".join(lines)
