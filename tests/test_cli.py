"""The command line: the documented commands, and every bad input as a one-paragraph error, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import straight_vehicle
from ded.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ded.cli", *args], capture_output=True, text=True, timeout=300)


def test_prepare_then_evaluate_real_csv(tmp_path, partial_csv, capsys):
    assert main(["prepare", str(partial_csv), "--out", str(tmp_path / "cache")]) == 0
    out = capsys.readouterr().out
    assert "test" in out and "28,994" in out and "290" in out
    code = main(["evaluate", "--data", str(tmp_path / "cache"), "--model", "cv", "--split", "test",
                 "--export", str(tmp_path / "preds.csv"), "--json", str(tmp_path / "cv.json"),
                 "--bootstrap", "100"])
    assert code == 0
    out = capsys.readouterr().out
    assert "28,994" in out and "7.66" in out
    result = json.loads((tmp_path / "cv.json").read_text())
    for key in ("rmse_m", "rmse_ci95_m", "ade_m", "fde_m", "min_ade_m", "min_fde_m", "k", "mr_2m", "nll",
                "n_targets", "n_vehicles", "data_files", "recordings", "split_rule", "partition",
                "anchor_stride", "model", "checkpoint", "sampler", "seed", "git_commit", "test_evaluations"):
        assert key in result, key
    assert len(result["rmse_m"]) == 5 and len(result["rmse_ci95_m"]) == 5
    assert result["nll"] is None and result["k"] == 1
    assert (tmp_path / "preds.csv").is_file()


def test_evaluate_cv_kalman(tmp_path, head_txt, capsys):
    assert main(["prepare", str(head_txt), "--out", str(tmp_path / "cache")]) == 0
    assert main(["evaluate", "--data", str(tmp_path / "cache"), "--model", "cv-kalman", "--split", "val",
                 "--json", str(tmp_path / "k.json"), "--bootstrap", "50"]) == 0
    result = json.loads((tmp_path / "k.json").read_text())
    assert result["model"] == "cv-kalman" and result["nll"] is not None
    assert result["model_details"]  # the fitted noise parameters are stated
    assert "test_evaluations" not in result  # val is not the test partition


BAD_INPUTS = {
    "missing column": ("bad.csv", "Vehicle_ID,Frame_ID,Local_Y\n1,1,2.0\n", "no Local_X column"),
    "unparsable row": ("bad.txt", None, "line 3: column Local_X holds 'oops'"),
    "non-finite": ("bad.txt", "nan", "expected a finite number"),
    "duplicated": ("bad.txt", "dup", "appears twice"),
    "empty": ("bad.txt", "", "empty"),
    "binary": ("bad.bin", b"\x00\x01\x02\xff" * 64, "binary"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_inputs_exit_2_without_traceback_or_cache(tmp_path, case):
    name, content, message = BAD_INPUTS[case]
    path = tmp_path / name
    lines = straight_vehicle(1, 10, 5, 30.0)
    if content is None:
        fields = lines[2].split()
        fields[4] = "oops"
        lines[2] = " ".join(fields)
        content = "\n".join(lines) + "\n"
    elif content == "nan":
        content = "\n".join(lines[:1] + [lines[1].replace(lines[1].split()[5], "inf", 1)]) + "\n"
    elif content == "dup":
        content = "\n".join(lines + lines[:1]) + "\n"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    completed = run_cli("prepare", str(path), "--out", str(tmp_path / "cache"))
    assert completed.returncode == 2, completed.stderr
    assert "Traceback" not in completed.stderr
    assert message in completed.stderr.replace("\n", " ")
    assert str(path) in completed.stderr.replace("\n", " ")
    assert not (tmp_path / "cache").exists()


def test_missing_path_and_bad_flags(tmp_path):
    completed = run_cli("prepare", str(tmp_path / "nope.txt"), "--out", str(tmp_path / "cache"))
    assert completed.returncode == 2 and "no such file" in completed.stderr and "Traceback" not in completed.stderr
    completed = run_cli("evaluate", "--data", str(tmp_path), "--model", "cv")
    assert completed.returncode == 2 and "not a ded cache" in completed.stderr
    completed = run_cli("evaluate", "--data", str(tmp_path), "--model", "cv", "--stride", "0")
    assert completed.returncode == 2 and "positive integer" in completed.stderr


def test_output_paths_are_checked_before_the_work(tmp_path, head_txt):
    assert main(["prepare", str(head_txt), "--out", str(tmp_path / "cache")]) == 0
    folder = tmp_path / "a-folder.json"
    folder.mkdir()
    completed = run_cli("evaluate", "--data", str(tmp_path / "cache"), "--model", "cv", "--json", str(folder))
    assert completed.returncode == 2 and "names a folder" in completed.stderr
    completed = run_cli("evaluate", "--data", str(tmp_path / "cache"), "--model", "cv", "--export", "p.txt")
    assert completed.returncode == 2 and "must end in .csv or .parquet" in completed.stderr
    assert "Traceback" not in completed.stderr


def test_non_finite_metrics_are_written_as_null(tmp_path):
    from ded.io import write_result_json

    write_result_json({"nll": float("inf"), "rmse_m": [1.0, float("nan")]}, tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text()) == {"nll": None, "rmse_m": [1.0, None]}


def test_demo_runs_end_to_end(tmp_path, capsys):
    """The README's main job: simulate, prepare, the shipped model beside CV and CV-Kalman, the table, the figures."""
    pytest.importorskip("sumo")
    assert main(["demo", "--out", str(tmp_path / "demo"), "--minutes", "2", "--stride", "25"]) == 0
    out = capsys.readouterr().out
    for row in ("cv ", "cv-kalman", "ded-ahead "):  # the shipped default reads the road context
        assert f"\n{row}" in out
    assert "the shipped model" in out
    assert "pretrained on simulated US-101-like traffic, then fine-tuned on real NGSIM" in out
    assert "seed 1000: kept for evaluation" in out and "never saw" not in out  # the default seed, not pretrained on
    for name in ("cv", "cv-kalman", "ded-ahead"):
        result = json.loads((tmp_path / "demo" / f"results-{name}.json").read_text())
        assert len(result["rmse_m"]) == 5 and result["partition"] == "all" and result["anchor_stride"] == 25
    assert (tmp_path / "demo" / "scene.png").stat().st_size > 10_000
    assert (tmp_path / "demo" / "replay.gif").stat().st_size > 10_000


def test_demo_trains_from_scratch_with_train(tmp_path, capsys):
    pytest.importorskip("sumo")
    assert main(["demo", "--out", str(tmp_path / "demo"), "--train", "--minutes", "3", "--train-minutes", "0.2",
                 "--stride", "25", "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "training DED (preset ded-demo)" in out and "\nded " in out
    result = json.loads((tmp_path / "demo" / "results-ded.json").read_text())
    assert result["partition"] == "test" and result["checkpoint"].endswith("best.pt")
