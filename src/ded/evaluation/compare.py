"""`ded compare`: the paired verdict between two rows scored on the same targets.

Each side is a result JSON (of ``ded evaluate --json``, ``ded score --json`` or a bench entry's
``results/ENTRY.json``) that holds its per-vehicle errors, or a predictions file in the export format,
scored here on a cache's partition first. Both sides must come from one data set: the same cache key
and the same data files (a JSON of another cache is refused, naming both). The verdict is the paired
sign-flip test's (``ded.evaluation.paired``; docs/verdicts.md).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ded.errors import DedError
from ded.evaluation.paired import (
    DEFAULT_RULE,
    HORIZONS_S,
    VehicleErrors,
    VerdictRule,
    paired_difference,
)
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
        payload = {**payload["result"], "model": payload.get("label", payload["result"].get("model")),
                   "registry_name": payload["result"].get("model")}  # the label shown; the registry's name kept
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

    return score_predictions(path, cache, partition=partition, stride=stride, n_boot=n_boot, seed=seed, command="compare")


def check_same_data(a: dict[str, Any], b: dict[str, Any], name_a: str, name_b: str) -> None:
    """A DedError naming both sides unless both were scored on one cache key and the same data files."""
    for result, name in ((a, name_a), (b, name_b)):
        if not result.get("cache_key") or not isinstance(result.get("data_files"), list):
            raise DedError(f"{name}: holds no `cache_key` and `data_files`, so its data cannot be checked against the "
                           "other side's; score the row again (ded evaluate / ded score --json).")

    def files(result: dict[str, Any]) -> list[str]:
        return sorted(str(f.get("path") if isinstance(f, dict) else f) for f in result["data_files"])

    if a["cache_key"] != b["cache_key"] or files(a) != files(b):
        raise DedError(
            f"{name_a} and {name_b} were scored on different data: cache key {a['cache_key']} of "
            f"{', '.join(files(a))} against cache key {b['cache_key']} of {', '.join(files(b))}; a paired comparison "
            "needs both rows scored on one cache (score a predictions file on the other's cache with --data).")


def compare_results(a: dict[str, Any], b: dict[str, Any], name_a: str, name_b: str, n_boot: int = 1000,
                    seed: int = 0, rule: VerdictRule = DEFAULT_RULE) -> dict[str, Any]:
    """The paired difference RMSE(a) - RMSE(b) at 1..5 s of two results scored on the same targets of
    one data set, with the verdict of the paired sign-flip test under ``rule``."""
    check_same_data(a, b, name_a, name_b)
    errors_a = VehicleErrors.from_json(a.get("per_vehicle"), name_a)
    errors_b = VehicleErrors.from_json(b.get("per_vehicle"), name_b)
    difference = paired_difference(errors_a, errors_b, name_a, name_b, n_boot=n_boot, seed=seed, rule=rule)

    def side(result: dict, name: str, errors: VehicleErrors) -> dict[str, Any]:
        return {"source": name, "model": result.get("model"), "rmse_m": errors.rmse.tolist(),
                "rmse_ci95_m": result.get("rmse_ci95_m"), "git_commit": result.get("git_commit"),
                "test_looks": result.get("test_looks")}

    return {
        "first": side(a, name_a, errors_a), "second": side(b, name_b, errors_b),
        "cache_key": a.get("cache_key"), "data_files": a.get("data_files"),
        "partition": a.get("partition"), "anchor_stride": a.get("anchor_stride"),
        "recordings": a.get("recordings"), "split_rule": a.get("split_rule"),
        "n_targets": int(errors_a.counts.sum()), "n_vehicles": len(errors_a.keys),
        **difference.to_json(), **provenance(),
    }


def format_comparison(comparison: dict[str, Any]) -> str:
    first, second = comparison["first"], comparison["second"]
    test = comparison["test"]
    units = "vehicles" if test["cluster"] == "vehicle" else f"{test['unit']}s"
    lines = [
        f"first:  {first['source']} ({first['model']})",
        f"second: {second['source']} ({second['model']})",
        f"the same {comparison['n_targets']:,} targets from {comparison['n_vehicles']} vehicles | paired bootstrap "
        f"over {units}, {comparison['bootstrap']['n_boot']} resamples, seed {comparison['bootstrap']['seed']}",
        f"verdict: paired sign-flip test over {units} ({test['units']} units, "
        f"{'all ' if test['exact'] else ''}{test['flips']:,} flips{'' if test['exact'] else ', seed ' + str(test['seed'])}), "
        f"level {test['alpha']:g}, p adjusted by {test['correction']}; \"too few vehicles\" below {test['min_vehicles']}",
        "",
        f"{'horizon':<18}" + "".join(f"{f'{h} s':>18}" for h in HORIZONS_S),
        f"{'RMSE first (m)':<18}" + "".join(f"{v:>18.3f}" for v in first["rmse_m"]),
        f"{'RMSE second (m)':<18}" + "".join(f"{v:>18.3f}" for v in second["rmse_m"]),
        f"{'first - second':<18}" + "".join(f"{v:>+18.3f}" for v in comparison["difference_m"]),
        f"{'95% CI (paired)':<18}" + "".join(f"[{lo:+.3f}, {hi:+.3f}]".rjust(18)
                                              for lo, hi in comparison["difference_ci95_m"]),
        f"{'p (sign-flip)':<18}" + "".join(f"{v:>18.4f}" for v in test["p_value"]),
        f"{'p adjusted':<18}" + "".join(f"{v:>18.4f}" for v in test["p_adjusted"]),
        f"{'verdict':<18}" + "".join(f"{v:>18}" for v in comparison["verdict"]),
    ]
    looks = [side.get("test_looks") for side in (first, second)]
    if comparison.get("partition") == "test" and any(looks):
        lines.append(f"test looks at this data set so far: {format_looks(looks)}")
    return "\n".join(lines)


def format_looks(looks: list[dict | None]) -> str:
    """The largest data-set count of test looks the sides report (each side's count when it was scored)."""
    counts = [look["data_set"] for look in looks if isinstance(look, dict) and "data_set" in look]
    return f"{max(counts)} (the most either side counted when it was scored)" if counts else "not counted"
