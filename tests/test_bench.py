"""`ded bench --quick`: every table of the paper from one command, resumable, keyed by its inputs."""

from __future__ import annotations

import filecmp
import json
import shutil

import pandas as pd
import pytest

from ded.bench import ENTRY_NAMES, write_section
from ded.bench.entries import entry_named
from ded.cli import main
from ded.evaluation.export import EXPORT_SCHEMA
from ded.models.checkpoint import load_model
from ded.units import FUTURE_POINTS


@pytest.fixture(scope="module")
def quick_bench(tiny_cache, tmp_path_factory):
    folder = tmp_path_factory.mktemp("bench")
    results = folder / "results.md"
    results.write_text("# Results\n\nhand-written text that must stay\n")
    argv = ["bench", "--data", str(tiny_cache.root), "--out", str(folder / "bench"), "--name", "tiny",
            "--quick", "--test-stride", "4", "--ddpm-stride", "16", "--results", str(results)]
    assert main(argv) == 0
    return folder, argv, results


def test_quick_bench_writes_every_table(quick_bench):
    folder, _, results = quick_bench
    text = results.read_text()
    assert text.startswith("# Results\n\nhand-written text that must stay\n")
    assert text.count("<!-- bench:tiny:begin -->") == 1 and text.count("<!-- bench:tiny:end -->") == 1
    for heading in ("Table I", "Table II", "Table III", "Sampling cost: DDIM at S vs DDPM"):
        assert heading in text
    for label in ("CV", "CV-Kalman", "V-LSTM", "CS-LSTM", "CS-LSTM(M)", "PECNet-style", "MID-style", "GBT (trees, ours)", "DED (ours)",
                  "DED (calibration tuned on val)", "variant 1 (without EP)", "variant 2 (without ED)", "variant 3 (without both)"):
        assert f"| {label} |" in text
    assert "0.32 / 0.83 / 1.59 / 2.46 / 3.52" in text  # the paper's DED row, labelled as the paper's
    assert "paper rel. FLOPs" in text and "`--quick`" in text
    assert "ded bench --data" in text
    assert "GBT (trees, ours): its size is its" in text  # trees, not parameters, said beside Table II
    assert "| IDM rollout (fitted, ours) |" in text and "#### Scene consistency" in text
    gbt = json.loads((folder / "bench" / "results" / "gbt.json").read_text())
    assert gbt["result"]["nll"] is not None and gbt["train"]["optimiser_steps"] == 0
    for name in ENTRY_NAMES:
        record = json.loads((folder / "bench" / "results" / f"{name}.json").read_text())
        assert record["result"]["n_targets"] > 0 and len(record["result"]["rmse_m"]) == 5
    ded = json.loads((folder / "bench" / "results" / "ded.json").read_text())
    assert [row["sampler"] for row in ded["sampling"]] == ["ddim", "ddpm"]
    assert ded["result"]["sampler"]["M"] == ded["inputs"]["config"]["model"]["diffusion"]["num_samples"]  # not null
    assert ded["sampling"][1]["steps"] == ded["inputs"]["config"]["model"]["diffusion"]["diffusion_steps"]
    complexity = ded["complexity"]
    assert complexity["parameters"] > 0 and complexity["flops_per_scene_ddpm"] > complexity["flops_per_scene"]
    assert all(v > 0 for k, v in complexity["flops_by_submodule"].items() if k != "(outside submodules)")
    # every test row is scored on the same targets
    counts = {json.loads((folder / "bench" / "results" / f"{n}.json").read_text())["result"]["n_targets"]
              for n in ENTRY_NAMES}
    assert len(counts) == 1


def _assert_rescorable(bench, name: str) -> None:
    """``name``'s predictions hold one row per test target x mode x step; a trained entry's checkpoint loads."""
    result = json.loads((bench / "results" / f"{name}.json").read_text())["result"]
    predictions = pd.read_parquet(bench / "predictions" / f"{name}.parquet")
    assert list(predictions.columns) == EXPORT_SCHEMA.names
    assert len(predictions) == result["n_targets"] * result["k"] * FUTURE_POINTS
    assert result["anchor_stride"] == 4 and result["export"]["rows"] == len(predictions)
    checkpoint = bench / "checkpoints" / f"{name}.pt"
    if entry_named(name).arch is None:
        assert not checkpoint.exists()
    else:
        model, payload = load_model(checkpoint)
        assert payload["architecture"] == entry_named(name).arch
        if entry_named(name).derived_from is None:
            assert filecmp.cmp(checkpoint, bench / "runs" / name / "best.pt", shallow=False)
        else:  # the parent's weights with the calibration chosen on val (or the overlaps resolved) in its config
            parent, _ = load_model(bench / "checkpoints" / f"{entry_named(name).derived_from}.pt")
            if entry_named(name).resolve_overlaps:
                assert model.config.joint.resolve_overlaps and not parent.config.joint.resolve_overlaps
                assert model.config.calibration == parent.config.calibration
            else:
                tuned = json.loads((bench / "results" / f"{name}.json").read_text())["calibration_tuning"]["best"]
                assert model.config.calibration.logit_weight == tuned["logit_weight"]
                assert model.config.calibration.temperature == tuned["temperature"]
            for key, value in parent.state_dict().items():
                assert (model.state_dict()[key] == value).all(), key


def test_every_row_can_be_scored_again(quick_bench):
    folder, _, results = quick_bench
    for name in ENTRY_NAMES:
        _assert_rescorable(folder / "bench", name)
    text = results.read_text()
    assert f"`{folder / 'bench'}/predictions/ENTRY.parquet`" in text and "checkpoints/ENTRY.pt" in text


def test_lost_predictions_or_checkpoint_come_back_without_training(quick_bench, capsys):
    folder, argv, results = quick_bench
    bench = folder / "bench"
    (bench / "predictions" / "ded-variant1.parquet").unlink()
    (bench / "checkpoints" / "ded-variant2.pt").unlink()
    capsys.readouterr()
    assert main(argv + ["--models", "ded-variant1", "ded-variant2"]) == 0
    out = capsys.readouterr().out
    assert "training" not in out and out.count("finished earlier, but without") == 2
    for name in ("ded-variant1", "ded-variant2"):
        _assert_rescorable(bench, name)
    assert "Not finished yet" not in results.read_text()


def test_rerun_skips_finished_entries_and_a_changed_input_reruns(quick_bench, capsys):
    folder, argv, results = quick_bench
    capsys.readouterr()
    assert main(argv + ["--models", "cv", "vlstm"]) == 0
    out = capsys.readouterr().out
    assert out.count("finished earlier") == 2 and "training" not in out
    text = results.read_text()  # the section still holds every entry finished with these settings
    assert "| DED (ours) |" in text and "| MID-style |" in text and "Not finished yet" not in text
    assert "--models" not in text
    # another seed changes the key: the entry is trained and scored again
    assert main(argv + ["--models", "vlstm", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "finished earlier" not in out and "training vlstm" in out
    assert "Not finished yet: CV, CV-Kalman, CS-LSTM" in results.read_text()
    assert results.read_text().count("<!-- bench:tiny:begin -->") == 1


def test_paired_columns_and_ranking(quick_bench):
    """Every row carries its per-vehicle errors; the ranking line and the `vs` columns are paired."""
    from ded.evaluation.paired import VehicleErrors, VerdictRule, paired_difference

    folder, argv, results = quick_bench
    assert main(argv + ["--models", "cv"]) == 0  # the tables of these settings again (an earlier test changed them)
    text = results.read_text()
    n_vehicles = json.loads((folder / "bench" / "results" / "cv.json").read_text())["result"]["n_vehicles"]
    assert n_vehicles < 20  # the tiny fixture's test partition: below the default minimum, nothing is ranked
    assert "Ranking at 5 s, here: none, too few vehicles" in text and "Paired verdicts at 5 s" not in text
    assert "(too few vehicles) |" in next(line for line in text.splitlines() if line.startswith("| PECNet-style |"))
    # with the minimum lowered, so few vehicles still cannot give a p-value that passes Holm over the table's pairs
    assert main(argv + ["--models", "cv", "--min-vehicles", "1"]) == 0
    text = results.read_text()
    assert "--min-vehicles 1" in text  # the command that made the tables says so
    assert f"Ranking at 5 s, here: none, too few vehicles ({n_vehicles} test vehicles" in text
    assert "intervals do not overlap" not in text
    errors = {name: VehicleErrors.from_json(json.loads((folder / "bench" / "results" / f"{name}.json").read_text())
                                            ["result"]["per_vehicle"], name) for name in ("cv", "pecnet")}
    cell = paired_difference(errors["pecnet"], errors["cv"], n_boot=100, rule=VerdictRule(min_vehicles=1)).cell()
    printed = next(line for line in text.splitlines() if line.startswith("| PECNet-style |")).split(" | ")[7]
    assert printed.split(" (")[0] == cell.split(" (")[0]  # the same paired interval


def test_rows_from_before_are_rescored_and_other_folders_merge(quick_bench, tiny_cache, tmp_path, capsys):
    """A kept row without per-vehicle errors gets them from its predictions (without counting a test
    evaluation); --merge takes the finished entries of another output folder of the same bench."""
    folder, argv, _ = quick_bench
    path = folder / "bench" / "results" / "cv.json"
    record = json.loads(path.read_text())
    kept = record["result"].pop("per_vehicle")
    path.write_text(json.dumps(record))
    log = tiny_cache.root / "test-evaluations.json"
    before = log.read_text() if log.is_file() else None
    capsys.readouterr()
    assert main(argv + ["--models", "cv"]) == 0
    assert "[CV] per-vehicle errors re-scored from cv.parquet" in capsys.readouterr().out
    rescored = json.loads(path.read_text())["result"]["per_vehicle"]
    assert rescored["keys"] == kept["keys"] and rescored["targets"] == kept["targets"]
    assert rescored["targets_sha256"] == kept["targets_sha256"]
    assert (log.read_text() if log.is_file() else None) == before
    # a second folder with only CV, merged with the first: every row, and the line that says where
    results = tmp_path / "merged.md"
    other = argv[:argv.index("--out") + 1] + [str(tmp_path / "other")] + argv[argv.index("--out") + 2:]
    other[other.index("--results") + 1] = str(results)
    assert main(other + ["--models", "cv"]) == 0
    assert "Not finished yet" in results.read_text()
    assert main(other + ["--models", "cv", "--merge", str(folder / "bench")]) == 0
    text = results.read_text()
    assert "| DED (ours) |" in text and "| MID-style |" in text and "| CV-Kalman |" in text  # from the merge
    assert f"in `{folder / 'bench'}`" in text and "--merge" in text
    # an entry asked for here that the --merge folder finished is its row, not trained a second time
    capsys.readouterr()
    assert main(other + ["--models", "cv", "ded", "--merge", str(folder / "bench")]) == 0
    out = capsys.readouterr().out
    assert f"[ded] finished in the --merge folder {folder / 'bench'} with the same key: taken from there" in out
    assert "training ded" not in out and not (tmp_path / "other" / "checkpoints" / "ded.pt").exists()
    assert "| DED (ours) |" in results.read_text()
    # a derived entry: taken from the --merge folder where it re-used the same parent run ...
    assert main(other + ["--models", "ded", "ded-tuned", "--merge", str(folder / "bench")]) == 0
    assert "[ded-tuned] finished in the --merge folder" in capsys.readouterr().out
    # ... and tuned here from the merged parent's checkpoint, in its folder, where that folder lacks it
    shutil.copytree(folder / "bench", tmp_path / "copy")
    (tmp_path / "copy" / "results" / "ded-tuned.json").unlink()
    third = [*other[:other.index("--out") + 1], str(tmp_path / "third"), *other[other.index("--out") + 2:]]
    assert main(third + ["--models", "ded", "ded-tuned", "--merge", str(tmp_path / "copy")]) == 0
    out = capsys.readouterr().out
    assert "tuning the calibration on val" in out and "training ded" not in out
    assert (tmp_path / "third" / "checkpoints" / "ded-tuned.pt").is_file()


def test_interrupted_training_starts_again(quick_bench, capsys):
    folder, argv, _ = quick_bench
    run = folder / "bench" / "runs" / "cslstm"
    (folder / "bench" / "results" / "cslstm.json").unlink()
    (run / "bench-key.txt").unlink()  # as if the run had been cut off before it finished
    capsys.readouterr()
    assert main(argv + ["--models", "cslstm"]) == 0
    assert "training cslstm" in capsys.readouterr().out
    assert (run / "bench-key.txt").is_file()


def test_bad_bench_input(tiny_cache, tmp_path, capsys):
    assert main(["bench", "--data", str(tiny_cache.root), "--out", str(tmp_path), "--name", "x",
                 "--models", "nope", "--quick", "--results", str(tmp_path / "r.md")]) == 2
    assert "unknown bench model" in capsys.readouterr().err
    assert main(["bench", "--data", str(tmp_path / "missing"), "--out", str(tmp_path), "--name", "x",
                 "--quick", "--results", str(tmp_path / "r.md")]) == 2


def test_pretraining_on_a_seed_kept_for_evaluation_is_refused(tiny_cache, tmp_path, capsys):
    from conftest import synthetic_highway
    from ded.data.cache import prepare
    from ded.data.seeds import EVALUATION_SEED_START

    recording = tmp_path / f"us101-like-v2-seed{EVALUATION_SEED_START}-rec0.txt"
    recording.write_text("\n".join(synthetic_highway(n_vehicles=6, frames=200)) + "\n")
    prepare([recording], tmp_path / "sim")
    assert main(["bench", "--data", str(tiny_cache.root), "--out", str(tmp_path / "out"), "--name", "x", "--quick",
                 "--pretrain-data", str(tmp_path / "sim"), "--results", str(tmp_path / "r.md")]) == 2
    assert "kept for evaluation" in capsys.readouterr().err
    assert not (tmp_path / "out" / "pretrain").exists()


def test_write_section_replaces_only_its_block(tmp_path):
    path = tmp_path / "r.md"
    write_section(path, "a", "first")
    write_section(path, "b", "other")
    write_section(path, "a", "second")
    text = path.read_text()
    assert "second" in text and "first" not in text and "other" in text
    assert text.index("bench:a:begin") < text.index("bench:b:begin")


def test_pretrained_bench_with_extra_seeds(tiny_cache, tmp_path, capsys):
    """--pretrain-data trains every learned model there first and fine-tunes from it; --extra-seeds
    runs the seed models again, each seed its own row; the tables say both."""
    results = tmp_path / "results.md"
    argv = ["bench", "--data", str(tiny_cache.root), "--out", str(tmp_path / "b"), "--name", "pre", "--quick",
            "--test-stride", "8", "--ddpm-stride", "16", "--results", str(results), "--models", "cv", "vlstm",
            "--pretrain-data", str(tiny_cache.root), "--extra-seeds", "1", "--seed-models", "vlstm"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "training vlstm (pretraining on" in out and "training vlstm-seed1 (pretraining on" in out
    for name in ("vlstm", "vlstm-seed1"):
        summary = json.loads((tmp_path / "b" / "runs" / name / "train-summary.json").read_text())
        assert summary["init_from"] == str(tmp_path / "b" / "pretrain" / name / "best.pt")
        assert summary["trained_steps"] > summary["optimiser_steps"]  # the count goes on from the pretraining
        record = json.loads((tmp_path / "b" / "results" / f"{name}.json").read_text())
        assert record["pretrain"]["optimiser_steps"] > 0 and record["seed"] == (1 if name.endswith("1") else 0)
    text = results.read_text()
    assert "pretrained on simulated traffic" in text and "#### Seeds: vlstm with seeds 0, 1" in text
    assert "| V-LSTM, seed 1 |" in text and "mean of 2 seeds" in text
    capsys.readouterr()
    assert main(argv) == 0  # all kept
    assert "training" not in capsys.readouterr().out


def test_a_bench_killed_mid_entry_resumes_without_a_corrupted_entry(tiny_cache, tmp_path):
    """A real `ded bench` process SIGKILLed while an entry runs: afterwards every kept result is whole JSON
    beside its predictions; the re-run keeps the finished entries and completes the rest."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "bench"
    command = [sys.executable, "-m", "ded.cli", "bench", "--data", str(tiny_cache.root), "--out", str(out),
               "--name", "killed", "--quick", "--test-stride", "4", "--ddpm-stride", "16",
               "--results", str(tmp_path / "results.md"), "--models", "cv", "cv-kalman", "vlstm", "ded"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 240
    while not (out / "results" / "cv.json").is_file() and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    for record in (out / "results").glob("*.json"):
        data = json.loads(record.read_text())  # whole JSON, never half of one
        assert (out / "predictions" / f"{record.stem}.parquet").is_file()
        assert data["key"]
    finished_before = {p.stem for p in (out / "results").glob("*.json")}
    assert "cv" in finished_before and "ded" not in finished_before
    again = subprocess.run(command, env=env, capture_output=True, text=True)
    assert again.returncode == 0, again.stdout + again.stderr
    for name in finished_before:
        assert f"[{name}] finished earlier with the same data, config, budget and seed: kept" in again.stdout
    assert {p.stem for p in (out / "results").glob("*.json")} == {"cv", "cv-kalman", "vlstm", "ded"}
    leftovers = [p for p in out.rglob(".*") if p.name.endswith(".tmp")]
    assert leftovers == []
