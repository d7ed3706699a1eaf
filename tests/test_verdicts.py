"""The verdict of a paired comparison (issue 31, docs/verdicts.md): a sign-flip test that keeps its
error rate with few, heavy-tailed vehicles, a minimum of vehicles, time blocks, Holm; and `ded compare`
refusing rows of different data (issue 30)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import beta

from conftest import synthetic_highway
from ded.cli import main
from ded.errors import DedError
from ded.evaluation.bootstrap import paired_rmse_difference
from ded.evaluation.paired import (
    VehicleErrors,
    VerdictRule,
    paired_difference,
    parse_cluster,
    verdict_matrix,
)
from ded.evaluation.signflip import FlipSettings, holm, sign_flip_pvalues, units_by_label

SQUARES = np.arange(1, 6, dtype=np.float64) ** 2


def _rows(rng, replicates, vehicles, ratio=1.0, row_sigma=0.3):
    """Per-vehicle sums (R, V, 5) of two rows and counts (R, V): log-normal (sigma 1) vehicle difficulty
    shared by both rows, an independent log-normal factor per row and vehicle; ``ratio`` scales the
    second row's squared errors (1: the rows are exchangeable)."""
    counts = rng.integers(100, 1501, size=(replicates, vehicles)).astype(np.float64)
    difficulty = rng.lognormal(0.0, 1.0, size=(replicates, vehicles, 1)) * counts[..., None] * SQUARES
    a = difficulty * rng.lognormal(0.0, row_sigma, size=(replicates, vehicles, 1))
    b = difficulty * rng.lognormal(0.0, row_sigma, size=(replicates, vehicles, 1)) * ratio
    return a, b, counts


def _upper(hits: int, n: int) -> float:
    """95 % Clopper-Pearson upper bound of a rate."""
    return 1.0 if hits == n else float(beta.ppf(0.975, hits + 1, n - hits))


@pytest.mark.parametrize("vehicles", [5, 15, 41])
def test_false_positive_rate_under_a_heavy_tailed_null(vehicles):
    """2,000 replicates: the observed rate is at most 6 % and its 95 % upper bound below 10 %, so a
    test at 10 % (the old bootstrap's at 15 vehicles) would fail here."""
    rng = np.random.default_rng(100 + vehicles)
    replicates = 2000
    a, b, counts = _rows(rng, replicates, vehicles)
    p = sign_flip_pvalues(a[..., -1:], b[..., -1:], counts, FlipSettings(10_000, seed=vehicles))[:, 0]
    hits = int((p < 0.05).sum())
    assert hits / replicates <= 0.06 and _upper(hits, replicates) < 0.10
    assert p.min() >= FlipSettings().smallest_p(vehicles) - 1e-12


def test_the_old_bootstrap_fails_the_same_check():
    """The check can fail: the percentile bootstrap's interval excludes zero far more often than 5 % at
    5 vehicles (the issue measured 25 %)."""
    rng = np.random.default_rng(5)
    a, b, counts = _rows(rng, 300, 5)
    hits = 0
    for r in range(300):
        _, interval = paired_rmse_difference(a[r, :, -1:], b[r, :, -1:], counts[r], n_boot=500, seed=r)
        hits += bool(interval[0, 1] < 0 or interval[0, 0] > 0)
    assert hits / 300 > 0.12


def test_a_real_ten_percent_difference_is_found_at_41_vehicles():
    rng = np.random.default_rng(41)
    a, b, counts = _rows(rng, 300, 41, ratio=1.1**2, row_sigma=0.1)
    p = sign_flip_pvalues(a, b, counts)  # (R, 5)
    adjusted = np.stack([holm(row) for row in p])
    assert (adjusted[:, -1] < 0.05).mean() > 0.9
    keys = np.arange(41, dtype=np.int64)
    rows = [VehicleErrors(keys, sums[0], counts[0].astype(np.int64)) for sums in (a, b)]
    d = paired_difference(*rows)
    assert d.words[-1] == "first lower" and d.verdict[-1] == -1 and d.n_vehicles == 41
    assert d.reversed().words[-1] == "second lower"
    record = d.to_json()
    assert record["verdict"] == d.words and record["test"]["name"] == "paired sign-flip permutation"
    assert record["test"]["p_adjusted"] == holm(np.array(record["test"]["p_value"])).tolist()
    assert record["test"]["flips"] == 10_000 and not record["test"]["exact"]


def test_one_vehicle_is_too_few_whatever_the_difference():
    keys = np.array([7], dtype=np.int64)
    a = VehicleErrors(keys, np.ones((1, 5)), np.array([50]))
    b = VehicleErrors(keys, np.ones((1, 5)) * (1 + 1e-4), np.array([50]))
    d = paired_difference(a, b)
    assert d.words == ["too few vehicles"] * 5 and list(d.verdict) == [0] * 5
    assert d.interval[-1, 0] == d.interval[-1, 1]  # the bootstrap's interval has no width: it cannot tell
    assert "(too few vehicles)" in d.cell()
    # below the minimum, even a clear difference over 19 vehicles is not a verdict; at the minimum it is
    rng = np.random.default_rng(3)
    x, y, counts = _rows(rng, 1, 20, ratio=1.5**2, row_sigma=0.05)
    rows = [VehicleErrors(np.arange(20, dtype=np.int64), s[0], counts[0].astype(np.int64)) for s in (x, y)]
    assert paired_difference(*rows).words[-1] == "first lower"
    assert paired_difference(*rows, rule=VerdictRule(min_vehicles=21)).words[-1] == "too few vehicles"


def test_exact_enumeration_and_holm():
    """Three vehicles, the first row lower on each: of the 8 flips only the observed one and its mirror
    are as extreme, p = 2/8; Holm against a hand-computed family."""
    sums_a = np.array([[1.0], [2.0], [3.0]])
    p = sign_flip_pvalues(sums_a, sums_a * 2, np.array([10, 10, 10]))
    assert p.tolist() == [0.25] and FlipSettings().exact(13) and not FlipSettings().exact(14)
    assert FlipSettings().count(3) == 8 and FlipSettings().smallest_p(3) == 0.25
    np.testing.assert_allclose(holm(np.array([0.01, 0.04, 0.03, 0.005])), [0.03, 0.06, 0.06, 0.02])
    # identical rows: every flip is as extreme as the observed (zero) difference
    assert sign_flip_pvalues(sums_a, sums_a.copy(), np.array([10, 10, 10])).tolist() == [1.0]


def test_table_verdicts_are_holm_adjusted_over_the_pairs():
    rng = np.random.default_rng(9)
    x, _, counts = _rows(rng, 1, 30)
    keys = np.arange(30, dtype=np.int64)
    rows = {name: VehicleErrors(keys, x[0] * factor * rng.lognormal(0, 0.1, size=(30, 1)), counts[0].astype(np.int64))
            for name, factor in (("A", 1.0), ("B", 1.05), ("C", 1.3), ("D", 1.31))}
    table = verdict_matrix(rows, n_boot=200)
    raw = np.stack([table[p].p_value for p in [("A", "B"), ("A", "C"), ("A", "D"), ("B", "C"), ("B", "D"), ("C", "D")]])
    for i, pair in enumerate([("A", "B"), ("A", "C"), ("A", "D"), ("B", "C"), ("B", "D"), ("C", "D")]):
        np.testing.assert_allclose(table[pair].p_adjusted, [holm(raw[:, h])[i] for h in range(5)])
        assert "6 pair(s)" in table[pair].correction and table[pair[::-1]].p_value.tolist() == table[pair].p_value.tolist()
    assert table["A", "C"].words[-1] == "first lower" and table["C", "D"].words[-1] == "tied"


def test_time_blocks_flip_and_resample_whole_blocks():
    rng = np.random.default_rng(11)
    keys = np.arange(24, dtype=np.int64) + (1 << 40) * np.repeat([0, 1], 12)  # two recordings
    start = np.tile(np.arange(12) * 20.0, 2)  # a vehicle every 20 s in each recording
    span = np.stack([start, start + 8.0], axis=1)
    x, y, counts = _rows(rng, 1, 24)
    a = VehicleErrors(keys, x[0], counts[0].astype(np.int64), None, span)
    b = VehicleErrors(keys, y[0], counts[0].astype(np.int64), None, span)
    labels = a.time_blocks(30.0, "a")
    assert len(np.unique(labels)) == 16  # 8 blocks of 30 s in each recording (midpoints 4, 24, ..., 224 s)
    d = paired_difference(a, b, rule=VerdictRule(cluster="time:30"))
    assert d.n_units == 16 and d.n_vehicles == 24 and d.to_json()["test"]["unit"] == "time block of 30 s"
    ua, ub, uc = units_by_label(labels, a.sums, b.sums, a.counts)
    np.testing.assert_allclose(d.p_value, sign_flip_pvalues(ua, ub, uc, FlipSettings(10_000, 0)))
    np.testing.assert_allclose(d.difference, a.rmse - b.rmse)
    # too few blocks for any verdict: 6 blocks give p >= 2/64, above Holm's first step over 5 horizons (0.01)
    wide = paired_difference(a, b, rule=VerdictRule(cluster="time:80", min_vehicles=1))
    assert wide.n_units == 6 and wide.words == ["too few blocks"] * 5 and wide.p_value.min() >= 2 / 64
    assert d.undecided is None  # 16 blocks: 2 / 2^16 could pass
    with pytest.raises(DedError, match="no anchor times"):
        paired_difference(VehicleErrors(keys, x[0], counts[0].astype(np.int64)), b, rule=VerdictRule(cluster="time:30"))
    for text in ("time:0", "blocks", "time:x"):
        with pytest.raises(DedError, match="--cluster"):
            parse_cluster(text)
    round_trip = VehicleErrors.from_json(json.loads(json.dumps(a.to_json())), "a.json")
    np.testing.assert_allclose(round_trip.anchor_s, span)
    with pytest.raises(DedError, match="anchor_s"):
        VehicleErrors.from_json(a.to_json() | {"anchor_s": [[1.0, 0.0]] * 24}, "bad.json")


def test_compare_cli_states_the_test_and_its_flags(tiny_cache, tmp_path, capsys):
    base = ["--data", str(tiny_cache.root), "--split", "all", "--stride", "2", "--bootstrap", "200"]
    for model in ("cv", "cv-kalman"):
        assert main(["evaluate", "--model", model, *base, "--json", str(tmp_path / f"{model}.json")]) == 0
    cv = json.loads((tmp_path / "cv.json").read_text())
    assert len(cv["per_vehicle"]["anchor_s"]) == cv["n_vehicles"]  # each vehicle's anchor times, for time blocks
    capsys.readouterr()
    out = tmp_path / "compare.json"
    pair = [str(tmp_path / "cv.json"), str(tmp_path / "cv-kalman.json")]
    assert main(["compare", *pair, "--bootstrap", "200", "--json", str(out), "--min-vehicles", "5"]) == 0
    printed = capsys.readouterr().out
    assert "paired sign-flip test over vehicles" in printed and "p adjusted" in printed
    comparison = json.loads(out.read_text())
    assert comparison["test"]["min_vehicles"] == 5 and comparison["cache_key"] == cv["cache_key"]
    assert set(comparison["verdict"]) <= {"first lower", "second lower", "tied"}
    assert main(["compare", *pair, "--min-vehicles", str(cv["n_vehicles"] + 1)]) == 0
    assert capsys.readouterr().out.splitlines()[-1].split()[-1] == "vehicles"  # `too few vehicles`
    assert main(["compare", *pair, "--cluster", "time:10", "--min-vehicles", "1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["test"]["unit"] == "time block of 10 s"
    assert main(["compare", *pair, "--cluster", "lanes"]) == 2
    assert "--cluster 'lanes'" in capsys.readouterr().err


def test_compare_refuses_rows_of_different_data(tmp_path, capsys):
    """Two caches with the same targets, one vehicle's positions moved by 1 cm in the second: the target
    digests agree, the data does not, and compare names both (issue 30 item 5)."""
    from ded.data.cache import prepare

    lines = synthetic_highway(n_vehicles=20, frames=320)
    moved = []
    for line in lines:
        cells = line.split()
        if cells[0] == "5":
            cells[5] = f"{float(cells[5]) + 0.01 / 0.3048:.4f}"  # Local_Y, feet
        moved.append(" ".join(cells))
    for name, rows in (("a", lines), ("b", moved)):  # one recording name (the file's stem) in both
        (tmp_path / name).mkdir()
        (tmp_path / name / "highway.txt").write_text("\n".join(rows) + "\n")
        prepare([tmp_path / name / "highway.txt"], tmp_path / f"cache-{name}")
    for name in ("a", "b"):
        assert main(["evaluate", "--model", "cv", "--data", str(tmp_path / f"cache-{name}"), "--split", "all",
                     "--bootstrap", "50", "--json", str(tmp_path / f"cv-{name}.json"),
                     "--export", str(tmp_path / f"cv-{name}.parquet")]) == 0
    first, second = (json.loads((tmp_path / f"cv-{n}.json").read_text()) for n in ("a", "b"))
    assert first["per_vehicle"]["targets_sha256"] == second["per_vehicle"]["targets_sha256"]
    assert first["rmse_m"] != second["rmse_m"]
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "cv-a.json"), str(tmp_path / "cv-b.json"), "--bootstrap", "50"]) == 2
    error = capsys.readouterr().err
    assert "scored on different data" in error and first["cache_key"] in error and second["cache_key"] in error
    assert str(tmp_path / "a" / "highway.txt") in error and str(tmp_path / "b" / "highway.txt") in error
    # a predictions file is scored on the cache it is given: on b's, it is b's data, not a's JSON's
    assert main(["compare", str(tmp_path / "cv-a.parquet"), str(tmp_path / "cv-a.json"), "--data",
                 str(tmp_path / "cache-b"), "--split", "all", "--bootstrap", "50"]) == 2
    assert "scored on different data" in capsys.readouterr().err
    assert main(["compare", str(tmp_path / "cv-a.parquet"), str(tmp_path / "cv-a.json"), "--data",
                 str(tmp_path / "cache-a"), "--split", "all", "--bootstrap", "50", "--min-vehicles", "1"]) == 0
    # a JSON without its data's key cannot be checked: refused, named
    bare = {k: v for k, v in first.items() if k != "cache_key"}
    (tmp_path / "bare.json").write_text(json.dumps(bare))
    assert main(["compare", str(tmp_path / "bare.json"), str(tmp_path / "cv-a.json")]) == 2
    assert "bare.json: holds no `cache_key`" in capsys.readouterr().err


def test_the_calibration_benchmark_short_form():
    """benchmarks/verdict_calibration.py in a few replicates: it runs and reports what it says."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "verdict_calibration.py"
    spec = importlib.util.spec_from_file_location("verdict_calibration", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.run(replicates=20, n_boot=100, vehicles=(1, 5))
    one, five = result["null"]
    assert one["bootstrap_5s"]["rate"] == 1.0 and one["verdict_now_5s"]["rate"] == 0.0  # zero-width intervals
    assert five["sign_flip_5s"]["rate"] == 0.0 and five["exact_test"]  # 2 / 32 > 0.05: never "lower"
    assert {p["row_sigma"] for p in result["power_10_percent"]} == {0.1, 0.2, 0.3}
    assert result["time_blocked_null"]["blocks"] == 8 and result["settings"]["replicates"] == 20
