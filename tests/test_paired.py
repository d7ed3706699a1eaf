"""Paired verdicts (PROTOCOL section 4): one resample of the test vehicles applied to both rows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ded.bench.tables import PairedVerdicts
from ded.cli import main
from ded.errors import DedError
from ded.evaluation.bootstrap import bootstrap_rmse_ci, paired_rmse_difference, vehicle_sums
from ded.evaluation.paired import VehicleErrors, paired_difference, paired_ranks, verdict_matrix


def _targets(rng, vehicles=40, per_vehicle=30):
    """Squared errors (T, 5) of vehicles whose difficulty differs a lot: most of the spread of one row's
    RMSE comes from which vehicles a resample draws."""
    keys = np.repeat(np.arange(vehicles), per_vehicle)
    difficulty = rng.lognormal(0.0, 0.8, size=vehicles)[keys]  # (T,)
    noise = rng.gamma(2.0, 0.5, size=(len(keys), 5))
    return keys, np.arange(len(keys)), difficulty[:, None] * noise * np.arange(1, 6)


def _overlap(a, b) -> bool:
    return a[0] <= b[1] and b[0] <= a[1]


def test_overlapping_intervals_but_a_clear_paired_difference():
    rng = np.random.default_rng(0)
    keys, frames, se_a = _targets(rng)
    se_b = se_a * 1.08**2  # every target 8 % worse: the same vehicles are hard for both
    ci_a, ci_b = bootstrap_rmse_ci(se_a, keys), bootstrap_rmse_ci(se_b, keys)
    assert _overlap(ci_a[-1], ci_b[-1])  # the separate intervals cannot tell them apart
    a, b = VehicleErrors.from_targets(se_a, keys, frames), VehicleErrors.from_targets(se_b, keys, frames)
    d = paired_difference(a, b)
    assert (d.interval[:, 1] < 0).all() and list(d.verdict) == [-1] * 5  # the pairing can
    np.testing.assert_allclose(d.difference, a.rmse - b.rmse)
    np.testing.assert_allclose(d.difference, -0.08 * a.rmse, rtol=1e-9)


def test_different_point_estimates_that_the_pairing_does_not_separate():
    """The reverse: B is lower on half of the vehicles and higher on the others; its RMSE differs from A's
    by as much as above, but vehicle by vehicle they disagree, and the paired interval holds zero."""
    rng = np.random.default_rng(1)
    keys, frames, se_a = _targets(rng)
    vehicles = np.unique(keys)
    factor = np.where(rng.permutation(len(vehicles)) % 2 == 0, 0.4, 1.9)[keys][:, None]
    se_b = se_a * factor
    a, b = VehicleErrors.from_targets(se_a, keys, frames), VehicleErrors.from_targets(se_b, keys, frames)
    gap = abs(b.rmse[-1] / a.rmse[-1] - 1)
    assert gap > 0.05
    d = paired_difference(a, b)
    assert d.interval[-1, 0] < 0 < d.interval[-1, 1] and d.verdict[-1] == 0


def test_the_same_draws_as_the_unpaired_interval():
    """The paired resamples are those of each row's own interval (the same seed, the same vehicles)."""
    rng = np.random.default_rng(2)
    keys, _, se = _targets(rng, vehicles=12, per_vehicle=5)
    _, sums, counts = vehicle_sums(se, keys)
    point, interval = paired_rmse_difference(sums, np.zeros_like(sums), counts, n_boot=500, seed=7)
    np.testing.assert_allclose(interval, bootstrap_rmse_ci(se, keys, n_boot=500, seed=7))
    np.testing.assert_allclose(point, np.sqrt(se.mean(axis=0)))


def test_ties_are_not_chained():
    """A is below C; B is between, tied with both: ranks 1, 1, 2 (the chain of intervals said A = B = C)."""
    rng = np.random.default_rng(4)
    keys, frames, se = _targets(rng, vehicles=60)
    jitter = np.clip(rng.normal(1.0, 0.4, size=(60, 1)), 0.2, None)[keys]  # B disagrees vehicle by vehicle
    rows = {"A": VehicleErrors.from_targets(se, keys, frames),
            "B": VehicleErrors.from_targets(se * 1.03**2 * jitter, keys, frames),
            "C": VehicleErrors.from_targets(se * 1.06**2, keys, frames)}
    verdicts = verdict_matrix(rows, n_boot=1000, seed=0)
    assert verdicts["A", "C"].verdict[-1] == -1 and verdicts["C", "A"].verdict[-1] == 1
    assert verdicts["A", "B"].verdict[-1] == 0 and verdicts["B", "C"].verdict[-1] == 0
    np.testing.assert_allclose(verdicts["B", "A"].interval, -verdicts["A", "B"].interval[:, ::-1])
    assert paired_ranks(rows, verdicts) == {"A": 1, "B": 1, "C": 2}
    assert _overlap(bootstrap_rmse_ci(se, keys)[-1], bootstrap_rmse_ci(se * 1.06**2, keys)[-1])  # unpaired: A = C
    # the bench's ranking line and matrix, from records that carry the rows' per-vehicle errors
    records = [{"label": name, "entry": name.lower(), "result": {"per_vehicle": errors.to_json()}}
               for name, errors in rows.items()]
    table = PairedVerdicts(records, n_boot=1000)
    assert "A (1), B (1), C (2)" in table.ranking_line()
    matrix = "\n".join(table.matrix())
    assert "| A |   | = | < |" in matrix and "| C | > | = |   |" in matrix
    assert table.against("C", "A") == verdicts["C", "A"].cell() and table.against("A", "A") == "-"


def test_different_targets_are_refused():
    rng = np.random.default_rng(4)
    keys, frames, se = _targets(rng, vehicles=10, per_vehicle=4)
    a = VehicleErrors.from_targets(se, keys, frames)
    with pytest.raises(DedError, match="1 vehicle.s. only in the first"):
        paired_difference(a, VehicleErrors.from_targets(se[4:], keys[4:], frames[4:]), "a.json", "b.json")
    with pytest.raises(DedError, match="different number of targets"):
        paired_difference(a, VehicleErrors.from_targets(se[1:], keys[1:], frames[1:]))
    with pytest.raises(DedError, match="other anchor frames"):
        paired_difference(a, VehicleErrors.from_targets(se, keys, frames + 1))
    # a JSON without per-vehicle errors, or with broken ones, is named
    with pytest.raises(DedError, match="old.json: has no per-vehicle errors"):
        VehicleErrors.from_json(None, "old.json")
    broken = a.to_json() | {"squared_error_sums": [[1.0, 2.0]]}
    with pytest.raises(DedError, match="bad.json: `per_vehicle` holds 10 keys"):
        VehicleErrors.from_json(broken, "bad.json")
    shuffled = a.to_json() | {"keys": a.to_json()["keys"][::-1]}
    with pytest.raises(DedError, match="keys must be sorted and unique"):
        VehicleErrors.from_json(shuffled, "shuffled.json")
    round_trip = VehicleErrors.from_json(json.loads(json.dumps(a.to_json())), "a.json")
    np.testing.assert_array_equal(round_trip.sums, a.sums)
    assert round_trip.targets_sha256 == a.targets_sha256


def test_compare_cli_on_json_and_predictions(tiny_cache, tmp_path, capsys):
    base = ["--data", str(tiny_cache.root), "--split", "all", "--stride", "2", "--bootstrap", "200"]
    for model in ("cv", "cv-kalman"):
        assert main(["evaluate", "--model", model, *base, "--json", str(tmp_path / f"{model}.json"),
                     "--export", str(tmp_path / f"{model}.parquet")]) == 0
    capsys.readouterr()
    out = tmp_path / "compare.json"
    assert main(["compare", str(tmp_path / "cv.json"), str(tmp_path / "cv-kalman.json"), "--bootstrap", "200",
                 "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "95% CI (paired)" in printed and "verdict" in printed
    comparison = json.loads(out.read_text())
    cv, kalman = (json.loads((tmp_path / f"{m}.json").read_text()) for m in ("cv", "cv-kalman"))
    np.testing.assert_allclose(comparison["difference_m"], np.subtract(cv["rmse_m"], kalman["rmse_m"]), atol=1e-9)
    assert comparison["n_targets"] == cv["n_targets"] and len(comparison["verdict"]) == 5
    # a predictions file is scored on the cache first: the same verdict
    assert main(["compare", str(tmp_path / "cv.parquet"), str(tmp_path / "cv-kalman.json"), *base]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == printed.splitlines()[-2]
    # other targets (another stride) and a predictions file without a cache are clear errors
    assert main(["compare", str(tmp_path / "cv.parquet"), str(tmp_path / "cv-kalman.json"),
                 *base[:-4], "--stride", "4"]) == 2
    assert "not scored on the same targets" in capsys.readouterr().err
    assert main(["compare", str(tmp_path / "cv.parquet"), str(tmp_path / "cv-kalman.json")]) == 2
    assert "give --data CACHE" in capsys.readouterr().err
    (tmp_path / "notes.json").write_text('{"a": 1}')
    assert main(["compare", str(tmp_path / "notes.json"), str(tmp_path / "cv.json")]) == 2
    assert "is not a result JSON" in capsys.readouterr().err
