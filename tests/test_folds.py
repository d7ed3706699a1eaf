"""`ded bench --folds K` (issue 31 item 2): every vehicle a test vehicle once, predicted by models that
never trained on it, the folds pooled into one table."""

from __future__ import annotations

import json

import numpy as np

from conftest import synthetic_highway
from ded.cli import main
from ded.data.cache import TrajectoryCache, prepare
from ded.data.splits import fold_rule, parse_fold_rule, split_vehicles


def test_the_fold_rule_cuts_ids_in_order():
    ids = np.array([5, 1, 9, 3, 7, 2, 8, 4, 6, 10, 1])  # vehicle ids of one recording's rows (1 twice)
    codes = [split_vehicles(ids, fold_rule(3, k)) for k in range(3)]
    test = [set(ids[c == 2].tolist()) for c in codes]
    assert test == [{1, 2, 3, 4}, {5, 6, 7}, {8, 9, 10}]  # contiguous in id order, nearly equal
    # of the other vehicles, the last 2/9 in id order are val
    assert set(ids[codes[0] == 1].tolist()) == {10} and set(ids[codes[2] == 1].tolist()) == {6, 7}
    assert parse_fold_rule("folds3-2") == (3, 2) and parse_fold_rule("folds3-3") is None
    assert parse_fold_rule("paper") is None


def test_bench_folds_pools_every_vehicle_once(tmp_path, capsys):
    source = tmp_path / "highway.txt"
    source.write_text("\n".join(synthetic_highway(n_vehicles=24, frames=320, seed=3)) + "\n")
    prepare([source], tmp_path / "cache")
    results = tmp_path / "results.md"
    argv = ["bench", "--data", str(tmp_path / "cache"), "--out", str(tmp_path / "bench"), "--name", "folded",
            "--quick", "--test-stride", "4", "--models", "cv", "gbt", "--folds", "3", "--min-vehicles", "5",
            "--results", str(results)]
    assert main(argv) == 0
    pooled = {name: json.loads((tmp_path / "bench" / "pooled" / f"{name}.json").read_text())["result"]
              for name in ("cv", "gbt")}
    # each fold's test vehicles were never training targets there; the folds' test vehicles cover every vehicle once
    tested = []
    for fold in range(3):
        cache = TrajectoryCache.open(tmp_path / "bench" / "folds" / f"cache-{fold}")
        assert cache.meta["split_rule"] == f"folds3-{fold}"
        counts = cache.meta["counts"]["partitions"]
        assert counts["test"]["vehicles"] > 0 and counts["train"]["vehicles"] > 0
        record = json.loads((tmp_path / "bench" / f"fold-{fold}" / "results" / "gbt.json").read_text())
        tested.append(set(record["result"]["per_vehicle"]["keys"]))
    assert not (tested[0] & tested[1] or tested[0] & tested[2] or tested[1] & tested[2])
    assert set(pooled["cv"]["per_vehicle"]["keys"]) == set().union(*tested)
    # CV learns nothing: its pooled rows are exactly CV on every vehicle of the data at the same stride
    assert main(["evaluate", "--model", "cv", "--data", str(tmp_path / "cache"), "--split", "all", "--stride", "4",
                 "--bootstrap", "20", "--json", str(tmp_path / "cv-all.json")]) == 0
    everything = json.loads((tmp_path / "cv-all.json").read_text())
    assert pooled["cv"]["n_vehicles"] == everything["n_vehicles"] and pooled["cv"]["n_targets"] == everything["n_targets"]
    np.testing.assert_allclose(pooled["cv"]["rmse_m"], everything["rmse_m"], rtol=1e-9)
    assert pooled["gbt"]["per_vehicle"]["targets_sha256"] == pooled["cv"]["per_vehicle"]["targets_sha256"]
    # the folds' scene metrics pooled: counts summed, shares weighted by the agents they are shares of
    folds = [json.loads((tmp_path / "bench" / f"fold-{k}" / "results" / "gbt.json").read_text())["result"]["scene"]
             for k in range(3)]
    scene = pooled["gbt"]["scene"]
    assert scene["agents"] == sum(f["agents"] for f in folds) > 0
    np.testing.assert_allclose(scene["overlap_agents"] * scene["agents"],
                               sum(f["overlap_agents"] * f["agents"] for f in folds))
    text = results.read_text()
    assert "3-fold cross-fitted" in text and "| GBT (trees, ours) |" in text and "veh.)" in text
    assert "Ranking at 5 s, here (paired sign-flip test over the" in text and "#### Scene consistency" in text
    # the pooled rows are result JSONs that ded compare takes
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "bench" / "pooled" / "cv.json"), str(tmp_path / "bench" / "pooled" / "gbt.json"),
                 "--min-vehicles", "5", "--bootstrap", "50"]) == 0
    assert f"from {pooled['cv']['n_vehicles']} vehicles" in capsys.readouterr().out
    # a second run reuses every fold's cache and rows
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("reused") == 3 and "finished earlier" in out


def test_the_folds_share_one_pretraining(tiny_cache, tmp_path, capsys):
    """--folds with --pretrain-data: a pretraining depends on the simulated cache, the config, the steps and
    the seed, not on the fold, so it runs once in OUT/pretrain and every fold fine-tunes from those weights."""
    source = tmp_path / "highway.txt"
    source.write_text("\n".join(synthetic_highway(n_vehicles=24, frames=320, seed=3)) + "\n")
    prepare([source], tmp_path / "cache")
    argv = ["bench", "--data", str(tmp_path / "cache"), "--out", str(tmp_path / "bench"), "--name", "folded-pre",
            "--quick", "--test-stride", "8", "--models", "cv", "vlstm", "--folds", "2", "--min-vehicles", "5",
            "--pretrain-data", str(tiny_cache.root), "--results", str(tmp_path / "results.md")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("training vlstm (pretraining on") == 1
    assert out.count("vlstm (pretraining on cache): its run with this key finished earlier, kept") == 1
    shared = tmp_path / "bench" / "pretrain" / "vlstm" / "best.pt"
    for fold in range(2):
        summary = json.loads((tmp_path / "bench" / f"fold-{fold}" / "runs" / "vlstm" / "train-summary.json").read_text())
        assert summary["init_from"] == str(shared)
        record = json.loads((tmp_path / "bench" / f"fold-{fold}" / "results" / "vlstm.json").read_text())
        assert record["pretrain"]["optimiser_steps"] > 0
        assert not (tmp_path / "bench" / f"fold-{fold}" / "pretrain").exists()
    pooled = json.loads((tmp_path / "bench" / "pooled" / "vlstm.json").read_text())
    assert pooled["result"]["n_vehicles"] > 0


def test_fold_rescore_scores_a_cross_fitted_bench_again_to_the_same_rows(tmp_path, capsys):
    """benchmarks/fold_rescore.py: each fold's checkpoints scored again on freshly prepared fold caches and
    pooled as the bench pools them give the bench's own pooled rows; a setting of DED's only is refused."""
    from helpers import benchmark_module

    source = tmp_path / "highway.txt"
    source.write_text("\n".join(synthetic_highway(n_vehicles=24, frames=320, seed=3)) + "\n")
    prepare([source], tmp_path / "cache")
    assert main(["bench", "--data", str(tmp_path / "cache"), "--out", str(tmp_path / "bench"), "--name", "f",
                 "--quick", "--test-stride", "1", "--models", "cv", "gbt", "--folds", "2", "--min-vehicles", "5"]) == 0
    rescore = benchmark_module("fold_rescore")
    argv = ["--bench", str(tmp_path / "bench"), "--data", str(tmp_path / "cache"), "--out", str(tmp_path / "again"),
            "--entries", "cv", "gbt", "--folds", "2", "--bootstrap", "50"]
    assert rescore.main(argv) == 0
    for name in ("cv", "gbt"):
        bench = json.loads((tmp_path / "bench" / "pooled" / f"{name}.json").read_text())["result"]
        again = json.loads((tmp_path / "again" / "pooled" / f"{name}.json").read_text())["result"]
        np.testing.assert_allclose(again["rmse_m"], bench["rmse_m"], rtol=1e-6)
        assert again["n_targets"] == bench["n_targets"] and again["scene"]["agents"] == bench["scene"]["agents"]
    assert "#### Scene consistency" in (tmp_path / "again" / "tables.md").read_text()
    capsys.readouterr()
    assert rescore.main(argv + ["--resolve-overlaps", "gbt"]) == 2
    assert "cannot resolve its overlaps" in capsys.readouterr().err
